"""``moto-rl finetune-policy --task drawer-open --demos 10``: co-fine-tune, then evaluate.

Missing demos are recorded first (scripted expert, seeds 0, 1, ...; unsuccessful ones are skipped
and replaced), so the command works on a fresh machine. The policy lands in ``OUT/final`` (a
folder ``MotoPolicy.from_pretrained`` and ``moto-rl eval --policy`` read); the evaluation goes
to ``OUT/eval.json`` and ``OUT/eval_<task>.gif``.
"""
from __future__ import annotations

import json
import logging
from pathlib import Path

from moto_rl.commands.eval_policy import save_eval
from moto_rl.data.format import iter_episode_paths, read_meta
from moto_rl.envs.collect import CollectConfig
from moto_rl.envs.collect import run as collect
from moto_rl.envs.evaluate import evaluate_policy
from moto_rl.envs.registry import get_task
from moto_rl.training.policy_train import FinetuneConfig, train_policy

logger = logging.getLogger(__name__)
__all__ = ["FinetuneConfig", "run", "ensure_demos"]


def _successful(data: str, task: str, policy: str) -> int:
    try:
        return sum(bool(read_meta(p).get("success")) for p in iter_episode_paths(data, [task], [policy]))
    except FileNotFoundError:
        return 0


def ensure_demos(data: str, task: str, policy: str, needed: int, image_size: int, camera: str,
                 frame_step: int, max_steps: int) -> None:
    """Record ``policy`` episodes of ``task`` into ``data`` until ``needed`` of them succeeded."""
    episodes = needed
    while _successful(data, task, policy) < needed:
        if episodes > 4 * needed + 10:
            raise RuntimeError(f"the {policy} policy of {task} succeeded in only "
                               f"{_successful(data, task, policy)} of {episodes} episodes; need {needed}")
        collect(CollectConfig(task=task, episodes=episodes, policy=policy, out=data, image_size=image_size,
                              camera=camera, frame_step=frame_step, max_steps=max_steps, progress=True))
        episodes += needed - _successful(data, task, policy) + 1


def run(cfg: FinetuneConfig) -> dict:
    from moto_rl.prior import MotoPrior

    for task in cfg.tasks:
        get_task(task)  # unknown task: clear error before anything runs
    prior = MotoPrior.from_pretrained(cfg.prior)
    frame_step = 2 if prior.dt % 2 == 0 else 1
    for task in cfg.tasks:
        ensure_demos(cfg.data, task, cfg.demo_policy, cfg.demos + cfg.val_demos, prior.info.image_size,
                     prior.info.camera, frame_step, cfg.max_steps)
    policy = train_policy(cfg, prior)
    out = Path(cfg.train.out)
    results = {}
    if cfg.eval_episodes:
        policy.eval()
        for task in cfg.tasks:
            res = evaluate_policy(policy, task, cfg.eval_episodes, seed=cfg.eval_seed, max_steps=cfg.max_steps,
                                  record=3, progress=True)
            results[task] = save_eval(res, out, scale=3)
    (out / "eval.json").write_text(json.dumps(results, indent=2))
    return results
