"""``moto-rl rank DIR --task drawer-open``: score, sort and plot recorded trajectories.

DIR holds episode files (``moto-rl collect`` format, searched recursively) and/or ``.npy`` arrays
of uint8 frames (T, H, W, 3) recorded at the env's step rate. Prints a table sorted best first,
writes ``scores.json`` and ``likelihood_curves.png`` (per-step log-likelihood of every
trajectory, as in the paper's Figure 10) into ``--out`` (default: DIR).
"""
from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from moto_rl.data.format import EpisodeError, read_episode
from moto_rl.errors import InputError
from moto_rl.ranking import SCORES, score_trajectories
from moto_rl.utils.io import atomic_write_text

logger = logging.getLogger(__name__)


@dataclass
class RankConfig:
    dir: str = field(default="", metadata={"help": "folder of episodes (.npz) and/or frame arrays (.npy)"})
    task: str = field(default="", metadata={"help": "task name (gives the instruction)"})
    instruction: str = field(default="", metadata={"help": "instruction (overrides the task's)"})
    model: str = field(default="moto-metaworld", metadata={"help": "prior name or folder"})
    score: str = field(default="", metadata={"help": f"one of {list(SCORES)}; default: the prior's"})
    out: str = field(default="", metadata={"help": "where scores.json and the plot go (default: DIR)"})
    top: int = field(default=0, metadata={"help": "print only the best N (0 = all)"})

    def __post_init__(self) -> None:
        if self.score and self.score not in SCORES:
            raise ValueError(f"unknown score {self.score!r}; allowed: {list(SCORES)}")


def load_trajectories(root: Path) -> tuple[list[str], list]:
    if not root.exists():
        raise FileNotFoundError(f"{root} does not exist")
    files = [root] if root.is_file() else sorted(p for p in root.rglob("*") if p.suffix in (".npz", ".npy"))
    names, trajs = [], []
    for p in files:
        try:
            if p.suffix == ".npz":
                trajs.append(read_episode(p))
            else:
                trajs.append(np.load(p, allow_pickle=False))
        except (EpisodeError, ValueError, OSError) as exc:
            logger.warning("skipping %s: %s", p, exc)
            continue
        names.append(str(p.relative_to(root)) if p != root else p.name)
    if not trajs:
        raise InputError(f"no trajectories (.npz episodes or .npy frame arrays) under {root}")
    return names, trajs


def plot_curves(names, results, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, ax_pmi) = plt.subplots(1, 2, figsize=(12, 4.5))
    order = np.argsort([-r.score for r in results])
    for rank_i, i in enumerate(order[:12]):
        r = results[i]
        line, = ax.plot(r.steps, r.conditional, marker="o", ms=3, label=f"#{rank_i + 1} {names[i]} ({r.score:.2f})")
        ax_pmi.plot(r.steps, r.conditional - r.unconditional, marker="o", ms=3, color=line.get_color())
    ax.set_xlabel("env step")
    ax.set_ylabel("mean log-likelihood of the pair's motion tokens")
    ax.set_title(title)
    ax.legend(fontsize=7, loc="lower left", title="rank, trajectory (score)", title_fontsize=7)
    ax_pmi.axhline(0.0, color="0.5", lw=0.8)
    ax_pmi.set_xlabel("env step")
    ax_pmi.set_ylabel("with instruction - without (pmi), per pair")
    ax_pmi.set_title("how much the instruction explains each pair")
    for a in (ax, ax_pmi):
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run(cfg: RankConfig) -> list[dict]:
    if not cfg.dir:
        raise InputError("give the folder to rank: moto-rl rank DIR --task TASK")
    root = Path(cfg.dir)
    names, trajs = load_trajectories(root)
    task = cfg.task or None
    instruction = cfg.instruction or None
    results = score_trajectories(trajs, instruction=instruction, task=task, model=cfg.model,
                                 score=cfg.score or None)
    rows = sorted(({"name": n, "score": r.score, "mean_conditional": float(r.conditional.mean()),
                    "mean_unconditional": float(r.unconditional.mean()), "pairs": int(len(r.conditional)),
                    "success": bool(t.success) if hasattr(t, "success") else None,
                    "per_step_conditional": r.conditional.round(4).tolist(), "steps": r.steps.tolist()}
                   for n, r, t in zip(names, results, trajs)), key=lambda d: -d["score"])
    out = Path(cfg.out or (root if root.is_dir() else root.parent))
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "scores.json", json.dumps(rows, indent=2))
    plot_curves(names, results, out / "likelihood_curves.png", f"{task or instruction}: Moto log-likelihood per step")
    shown = rows[: cfg.top] if cfg.top else rows
    width = max(8, max(len(r["name"]) for r in shown))
    print(f"{'rank':>4}  {'trajectory':{width}s}  {'score':>8}  {'cond':>7}  {'uncond':>7}  pairs  success")
    for i, r in enumerate(shown):
        print(f"{i + 1:4d}  {r['name']:{width}s}  {r['score']:8.3f}  {r['mean_conditional']:7.3f}  "
              f"{r['mean_unconditional']:7.3f}  {r['pairs']:5d}  {r['success']}")
    print(f"wrote {out / 'scores.json'} and {out / 'likelihood_curves.png'}")
    return rows
