"""``moto-rl eval --task drawer-open --policy DIR --episodes 50``: success rate, length, GIF."""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from moto_rl.commands.imagine import write_gif
from moto_rl.utils.io import atomic_write_text


@dataclass
class EvalConfig:
    task: str = field(default="drawer-open", metadata={"help": "task to evaluate on"})
    policy: str = field(default="runs/policy", metadata={"help": "policy folder (moto-rl finetune-policy OUT or OUT/final)"})
    episodes: int = 50
    seed: int = field(default=1000, metadata={"help": "env seed of the first episode"})
    max_steps: int = 200
    mode: str = field(default="", metadata={"help": "readout | generate; empty = the policy's own"})
    execute_steps: int = field(default=0, metadata={"help": "actions per chunk executed; 0 = the policy's own"})
    sample: bool = field(default=False, metadata={"help": "draw each action from the policy's Gaussian (its "
                                                          "learned std) instead of its mean, as RL rollouts do "
                                                          "(then mode and execute_steps default to readout and "
                                                          "1); written to eval_<task>_sampled.json"})
    gif_episodes: int = field(default=3, metadata={"help": "episodes written to the GIF"})
    out: str = field(default="", metadata={"help": "folder for eval_<task>.json/.gif; empty = the policy folder"})

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise ValueError(f"episodes must be >= 1, got {self.episodes}")
        if self.mode not in ("", "readout", "generate"):
            raise ValueError(f"unknown mode {self.mode!r}; allowed: ['readout', 'generate']")
        if self.gif_episodes < 0:
            raise ValueError(f"gif_episodes must be >= 0, got {self.gif_episodes}")


def save_eval(result, out: Path, scale: int = 3, name: str = "", settings: dict | None = None) -> dict:
    """Print and write ``eval_<task><name>.json`` (the summary and the evaluation's ``settings``) and
    a ``.gif`` of the recorded episodes under ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    summary = {**result.summary(), **(settings or {})}
    stem = f"eval_{result.task}{name}"
    atomic_write_text(out / f"{stem}.json", json.dumps(summary, indent=2))
    if result.videos:
        write_gif(out / f"{stem}.gif", np.concatenate(result.videos), scale, fps=20)
    print(f"{result.task}: success rate {result.success_rate:.2f} over {len(result.successes)} episodes, "
          f"mean episode length {result.mean_length:.1f} steps -> {out / f'{stem}.json'}")
    return summary


def run(cfg: EvalConfig) -> dict:
    from moto_rl.envs.evaluate import evaluate_policy
    from moto_rl.policy import MotoPolicy

    policy = MotoPolicy.from_pretrained(cfg.policy).eval()
    # sampled: the actor RL collects with (one read-out action per step), unless told otherwise
    execute_steps = cfg.execute_steps or (1 if cfg.sample else policy.config.execute_steps)
    mode = cfg.mode or ("readout" if cfg.sample else policy.config.mode)
    res = evaluate_policy(policy, cfg.task, cfg.episodes, seed=cfg.seed, max_steps=cfg.max_steps,
                          execute_steps=execute_steps, mode=mode, record=cfg.gif_episodes, progress=True,
                          sample=cfg.sample)
    out = Path(cfg.out) if cfg.out else Path(cfg.policy)
    settings = {"seed": cfg.seed, "max_steps": cfg.max_steps, "mode": mode, "execute_steps": execute_steps,
                "sample": cfg.sample}
    return save_eval(res, out, name="_sampled" if cfg.sample else "", settings=settings)
