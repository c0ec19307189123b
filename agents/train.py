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

from moto_rl.agents.config import MOTO_REWARDS, TrainConfig
from moto_rl.agents.report import add_fresh_eval
from moto_rl.envs.collect import ensure_demos
from moto_rl.envs.registry import get_task
from moto_rl.errors import InputError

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


def horizon_warning(max_steps: int, reward: str, demo_lengths: list[int]) -> str | None:
    """A warning when the episode length does not fit the task's expert demos, else None.

    Shorter than the longest demo: the policy may not have time to succeed. With MotoReward, more
    than 1.5x the longest demo: the prior's training episodes end shortly after success, so it
    scores the motion after success as unexplained and the return stops telling successes from
    failures (``benchmarks/reward_alignment.py``: AUC 0.52 at 200 steps, 0.835 at 125 on drawer-open).
    """
    if not demo_lengths:
        return None
    longest = max(demo_lengths)
    if max_steps < longest:
        return (f"max_steps {max_steps} is shorter than the longest expert demo ({longest} env steps): "
                f"the policy may not have time to succeed")
    if reward in MOTO_REWARDS and max_steps > 1.5 * longest:
        return (f"max_steps {max_steps} is more than 1.5x the longest expert demo ({longest} env steps): "
                f"MotoReward scores the motion after success, which the prior never saw, and its return "
                f"then hardly tells successes from failures; about {round(1.15 * longest)} fits this task")
    return None


def recorded_demo_lengths(data: str | Path, task: str) -> list[int]:
    """Lengths of the successful expert demos of ``task`` under ``data``, read from their metadata
    only (no frames decompressed); empty when the folder holds none. For the horizon warning in
    runs that load no demos (pure RL)."""
    from moto_rl.data import EpisodeError, iter_episode_paths, read_meta

    if not Path(data).is_dir():
        return []
    lengths = []
    for path in iter_episode_paths(data, tasks=[task], policies=["expert"]):
        try:
            meta = read_meta(path)
        except EpisodeError:
            continue
        if meta.get("success") and "length" in meta:
            lengths.append(int(meta["length"]))
    return lengths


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
    from moto_rl.agents.modules import cpu_flags, precision_warning
    from moto_rl.policy import MotoPolicy
    from moto_rl.prior import MotoPrior

    get_task(cfg.task)  # unknown task: clear error first
    if cfg.algo == "sb3-sac":
        from moto_rl.agents.sb3_baseline import run_sb3_sac

        return run_sb3_sac(cfg)
    prior = MotoPrior.from_pretrained(cfg.prior)
    start = prepare_policy(cfg, prior)
    policy = MotoPolicy.from_pretrained(start).eval()
    if policy.config.image_size != prior.info.image_size or policy.config.dt != prior.dt:
        raise InputError(f"the policy reads {policy.config.image_size}px frames at dt={policy.config.dt} but the "
                         f"prior {cfg.prior} uses {prior.info.image_size}px at dt={prior.dt}")
    clips = demo_clips(cfg, policy, prior)
    lengths = ([e.length for e in clips.episodes] if clips is not None
               else recorded_demo_lengths(cfg.demo_data, get_task(cfg.task).name))
    if msg := horizon_warning(cfg.max_steps, cfg.reward, lengths):
        logger.warning(msg)
    if msg := precision_warning(cfg.precision, policy.device.type, cpu_flags()):
        logger.warning(msg)
    report = RLRun(cfg, policy, prior, clips).fit()
    where = f"({Path(cfg.out) / 'report.json'}, {Path(cfg.out) / 'success.png'})"
    print(f"{cfg.algo} {cfg.task}: success {report['pre_rl_success']} before RL -> {report['final_success']} "
          f"after {report['frames']} frames on {cfg.eval_episodes} evaluation episodes {where}")
    if cfg.final_episodes:
        report = add_fresh_eval(cfg, start, report)
        fresh = report["fresh_eval"]
        print(f"{cfg.algo} {cfg.task}: on {cfg.final_episodes} fresh episodes (seeds {fresh['seed']} on): "
              f"{fresh['pre_rl_success']:.2f} before RL -> {fresh['final_success']:.2f} after")
    return report
