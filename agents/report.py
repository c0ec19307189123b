"""What a training run reports: evaluation rows, ``report.json`` and the success plot."""
from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

from moto_rl.agents.config import TrainConfig
from moto_rl.utils.io import atomic_write_text

FRESH_EVAL_SEED = 100_000  # the training-time evaluations use --eval-seed (1000) on


def eval_row(frames: int, result) -> dict[str, Any]:
    """One evaluation (an :class:`~moto_rl.envs.evaluate.EvalResult`) at ``frames`` env frames."""
    return {"frames": frames, "success_rate": result.success_rate, "mean_length": result.mean_length,
            "env_return": result.mean_return}


def write_report(cfg: TrainConfig, frames: int, evals: list[dict[str, Any]], train: list[dict[str, Any]],
                 bc_weight: float) -> dict[str, Any]:
    """Write ``OUT/report.json`` and ``OUT/success.png``; returns the report."""
    run_dir = Path(cfg.out)
    report = {"task": cfg.task, "algo": cfg.algo, "reward": cfg.reward, "frames": frames,
              "bc_weight": bc_weight, "evals": evals, "train": train,
              "pre_rl_success": evals[0]["success_rate"] if evals else None,
              "final_success": evals[-1]["success_rate"] if evals else None}
    atomic_write_text(run_dir / "report.json", json.dumps(report, indent=2))
    plot_success(report, run_dir / "success.png")
    return report


def weights_digest(policy_dir: Path) -> str:
    """SHA-256 over the tensors (name, dtype, shape, bytes) of the policy folder's ``*.safetensors``
    files: what a cached evaluation of that folder was computed on. The tensors, not the files'
    bytes: the header's metadata is written in no fixed order, so one model saved twice differs."""
    import torch
    from safetensors import safe_open

    h = hashlib.sha256()
    for f in sorted(Path(policy_dir).glob("*.safetensors")):
        with safe_open(str(f), framework="pt") as st:
            for name in sorted(st.keys()):
                t = st.get_tensor(name)
                h.update(f"{f.name}/{name}:{t.dtype}:{tuple(t.shape)}".encode())
                h.update(t.contiguous().reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def fresh_eval(policy_dir: Path, task: str, episodes: int, max_steps: int, cache: Path,
               frames: int | None = None) -> float:
    """Success rate of the Moto policy in ``policy_dir`` (deterministic, as the training-time
    evaluations) on ``episodes`` episodes from seed ``FRESH_EVAL_SEED`` on, seeds no evaluation during
    training sees. Cached in ``cache`` (JSON), recomputed when the folder, its weights, the task, the
    settings or ``frames`` (the run's length, which tells a later policy in the same folder apart)
    change; the folder is compared as an absolute path, so a relative and an absolute name of it
    share the cache."""
    return fresh_eval_record(policy_dir, task, episodes, max_steps, cache, frames)["success_rate"]


def fresh_eval_record(policy_dir: Path, task: str, episodes: int, max_steps: int, cache: Path,
                      frames: int | None = None, key: dict[str, Any] | None = None) -> dict[str, Any]:
    """:func:`fresh_eval`'s cached record: its key, ``success_rate`` and ``successes`` (one per
    episode, in seed order). A cache written before ``successes`` were recorded is evaluated again.
    ``key``: :func:`fresh_eval_key` of these arguments where the caller has it already (hashing the
    weights takes a while); it must match them."""
    key = key or fresh_eval_key(policy_dir, task, episodes, max_steps, frames)
    if (old := cached_fresh_eval(cache, key)) is not None:
        return old
    from moto_rl.envs.evaluate import evaluate_policy
    from moto_rl.policy import MotoPolicy

    res = evaluate_policy(MotoPolicy.from_pretrained(policy_dir).eval(), task, episodes, seed=FRESH_EVAL_SEED,
                          max_steps=max_steps, execute_steps=1, mode="readout")
    record = {**key, "success_rate": res.success_rate, "successes": [bool(s) for s in res.successes]}
    atomic_write_text(cache, json.dumps(record))
    return record


def fresh_eval_key(policy_dir: Path, task: str, episodes: int, max_steps: int,
                   frames: int | None = None) -> dict[str, Any]:
    return {"policy": str(Path(policy_dir).resolve()), "weights": weights_digest(policy_dir), "task": task,
            "episodes": episodes, "max_steps": max_steps, "seed": FRESH_EVAL_SEED, "frames": frames}


def eval_tag(episodes: int, max_steps: int) -> str:
    """The part of a cached evaluation's file name that says how it was evaluated."""
    return f"{episodes}ep_{max_steps}steps"


def cached_fresh_eval(cache: Path, key: dict[str, Any]) -> dict[str, Any] | None:
    """The record in ``cache`` if it was computed under ``key`` (:func:`fresh_eval_key`) and holds
    per-episode ``successes``; None otherwise (nothing is evaluated)."""
    if not cache.is_file():
        return None
    old = json.loads(cache.read_text())
    return old if {k: old.get(k) for k in key} == key and "successes" in old else None


def start_eval_cache(start_policy: Path, task: str, episodes: int, max_steps: int, out: Path) -> Path:
    """Where the start policy's fresh evaluation on ``task`` is cached: in the policy's own folder, so
    that every run from one start (each seed's OUT, each benchmark folder) evaluates it once; in
    ``out`` when that folder cannot be written (a policy installed read-only, for instance)."""
    folder, tag = Path(start_policy), f"{task}_{eval_tag(episodes, max_steps)}"
    return folder / f"fresh_eval_{tag}.json" if os.access(folder, os.W_OK) else Path(out) / f"pre_rl_eval_{tag}.json"


def final_eval_cache(run_dir: Path, episodes: int, max_steps: int) -> Path:
    """Where a run's final policy (``run_dir/final``) caches its fresh evaluation, shared by
    ``moto-rl train --final-episodes``, ``benchmarks/train.py`` and the benchmarks that read it."""
    return Path(run_dir) / f"final_eval_{eval_tag(episodes, max_steps)}.json"


def add_fresh_eval(cfg: TrainConfig, start_policy: Path, report: dict[str, Any]) -> dict[str, Any]:
    """The start and the final policy on ``cfg.final_episodes`` fresh episodes, added to the report
    (``report["fresh_eval"]``) and to ``OUT/report.json``. Ten evaluation episodes on the same seeds
    every time resolve a success rate to 0.1 and flatter every policy; these decide."""
    n, run_dir = cfg.final_episodes, Path(cfg.out)
    pre = fresh_eval(start_policy, cfg.task, n, cfg.max_steps,
                     start_eval_cache(start_policy, cfg.task, n, cfg.max_steps, run_dir))
    final = fresh_eval(run_dir / "final", cfg.task, n, cfg.max_steps, final_eval_cache(run_dir, n, cfg.max_steps),
                       report["frames"])
    report = {**report, "fresh_eval": {"episodes": n, "seed": FRESH_EVAL_SEED, "max_steps": cfg.max_steps,
                                       "pre_rl_success": pre, "final_success": final}}
    atomic_write_text(run_dir / "report.json", json.dumps(report, indent=2))
    return report


def plot_success(report: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.2))
    if report["evals"]:
        ax.plot([e["frames"] for e in report["evals"]], [e["success_rate"] for e in report["evals"]], "o-",
                label="eval (deterministic)")
    train = [r for r in report["train"] if "success_rate" in r]
    if train:
        ax.plot([r["frames"] for r in train], [r["success_rate"] for r in train], ".", alpha=0.5,
                label="rollouts (stochastic)")
    ax.set(xlabel="env frames", ylabel="success rate", ylim=(-0.05, 1.05),
           title=f"{report['algo']} {report['task']} ({report['reward']} reward)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
