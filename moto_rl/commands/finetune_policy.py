"""``moto-rl finetune-policy --task drawer-open --demos 10``: co-fine-tune, then evaluate.

Missing demos are recorded first (scripted expert, seeds 0, 1, ...; unsuccessful ones are skipped
and replaced), so the command works on a fresh machine. The policy lands in ``OUT/final`` (a
folder ``MotoPolicy.from_pretrained`` and ``moto-rl eval --policy`` read); the evaluation goes
to ``OUT/eval.json`` and ``OUT/eval_<task>.gif``.
"""
from __future__ import annotations

import json
from pathlib import Path

from moto_rl.commands.eval_policy import save_eval
from moto_rl.envs.collect import ensure_demos
from moto_rl.envs.evaluate import evaluate_policy
from moto_rl.envs.registry import get_task
from moto_rl.training.policy_train import FinetuneConfig, train_policy

__all__ = ["FinetuneConfig", "run"]


def run(cfg: FinetuneConfig) -> dict:
    from moto_rl.prior import MotoPrior

    for task in cfg.tasks:
        get_task(task)  # unknown task: clear error before anything runs
    prior = MotoPrior.from_pretrained(cfg.prior)
    for task in cfg.tasks:
        ensure_demos(cfg.data, task, cfg.demo_policy, cfg.demos + cfg.val_demos, prior.info.image_size,
                     prior.info.camera, prior.dt, cfg.max_steps)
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
