"""``moto-rl train --task drawer-open``: RL fine-tuning of the co-fine-tuned Moto policy.

Without ``--policy`` the command first co-fine-tunes one from the prior (``OUT/policy``, reused
on a rerun), recording expert demos when the demo folder lacks them. The imitation term uses
``--demos`` demos of the task. ``--algo sb3-sac --reward env`` runs the stable-baselines3
SAC baseline on the simulator state instead (see :mod:`moto_rl.agents.sb3_baseline`).
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from moto_rl.agents.config import TrainConfig
from moto_rl.envs.collect import ensure_demos
from moto_rl.envs.registry import get_task

logger = logging.getLogger(__name__)
__all__ = ["TrainConfig", "prepare_policy", "run"]


def prepare_policy(cfg: TrainConfig, prior) -> Path:
    """Record the demos the run needs, and co-fine-tune a starting policy when ``cfg.policy`` is
    empty (into ``OUT/policy``, reused on a rerun). Returns the policy folder."""
    if cfg.imitation.active or not cfg.policy:
        ensure_demos(cfg.demo_data, get_task(cfg.task).name, "expert", cfg.demos, prior.info.image_size,
                     prior.info.camera, prior.dt, cfg.max_steps)
    if cfg.policy:
        return Path(cfg.policy)
    from moto_rl.training.policy_train import FinetuneConfig, train_policy
    from moto_rl.training.trainer import TrainerConfig

    out = Path(cfg.out) / "policy"
    if (out / "final" / "model.safetensors").is_file():
        logger.info("reusing the co-fine-tuned policy in %s", out / "final")
        return out / "final"
    ft = FinetuneConfig(task=cfg.task, demos=cfg.demos, val_demos=0, data=cfg.demo_data, prior=cfg.prior,
                        eval_episodes=0, max_steps=cfg.max_steps,
                        train=TrainerConfig(out=str(out), steps=cfg.finetune_steps, eval_every=cfg.finetune_steps,
                                            seed=cfg.seed, resume=True, threads=cfg.threads,
                                            progress=cfg.progress))
    logger.info("no --policy given: co-fine-tuning one first (%d steps) into %s", cfg.finetune_steps, out)
    train_policy(ft, prior)
    return out / "final"


def demo_clips(cfg: TrainConfig, policy, prior):
    from moto_rl.policy import DemoClips
    from moto_rl.training.gpt_train import tokenize_episodes
    from moto_rl.training.policy_train import select_demos

    if not cfg.imitation.active:
        return None
    eps = select_demos(cfg.demo_data, cfg.task, "expert", cfg.demos)
    ids = tokenize_episodes(prior.tokenizer, eps, prior.dt) if policy.config.gpt.latent_motion_pred else None
    return DemoClips(eps, ids, policy.config.dt, 2 if policy.config.gpt.sequence_length >= 2 else 1,
                     policy.config.chunk_size)


def run(cfg: TrainConfig) -> dict[str, Any]:
    from moto_rl.agents.loop import RLRun
    from moto_rl.policy import MotoPolicy
    from moto_rl.prior import MotoPrior

    get_task(cfg.task)  # unknown task: clear error first
    if cfg.algo == "sb3-sac":
        from moto_rl.agents.sb3_baseline import run_sb3_sac

        return run_sb3_sac(cfg)
    prior = MotoPrior.from_pretrained(cfg.prior)
    policy = MotoPolicy.from_pretrained(prepare_policy(cfg, prior)).eval()
    if policy.config.image_size != prior.info.image_size or policy.config.dt != prior.dt:
        raise ValueError(f"the policy reads {policy.config.image_size}px frames at dt={policy.config.dt} but the "
                         f"prior {cfg.prior} uses {prior.info.image_size}px at dt={prior.dt}")
    report = RLRun(cfg, policy, prior, demo_clips(cfg, policy, prior)).fit()
    print(f"{cfg.algo} {cfg.task}: success {report['pre_rl_success']} before RL -> {report['final_success']} "
          f"after {report['frames']} frames ({Path(cfg.out) / 'report.json'}, {Path(cfg.out) / 'success.png'})")
    return report
