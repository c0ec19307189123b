"""The RL loop PPO and SAC share: collect whole episodes, update, evaluate, log, checkpoint, resume.

Per batch: a torchrl ``Collector`` gathers ``frames_per_batch`` frames (whole episodes, fresh
resets) with the stochastic Moto actor; the algorithm updates; every ``eval_every`` frames the
deterministic policy (the Gaussian's mean, one action per step) is evaluated on fresh seeds;
every ``ckpt_every`` frames everything needed to continue is written atomically: the policy,
critics and target nets, optimizers, replay buffer, MotoReward's running statistics, the demo
sampler, the frame counter and all RNG states.
"""
from __future__ import annotations

import itertools
import json
import logging
import random
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from moto_rl.agents.config import TrainConfig, check_run_config
from moto_rl.agents.environment import TrainEnv
from moto_rl.agents.imitation import ImitationTerm
from moto_rl.agents.imitation_only import FilteredImitation, ImitationOnly
from moto_rl.agents.modules import make_actor
from moto_rl.agents.ppo import PPO
from moto_rl.agents.report import eval_row, write_report
from moto_rl.agents.sac import SAC
from moto_rl.agents.self_imitation import SelfImitation
from moto_rl.envs.evaluate import evaluate_policy, policy_instruction
from moto_rl.envs.registry import get_task
from moto_rl.policy import DemoClips, MotoPolicy
from moto_rl.training.checkpoint import (latest_checkpoint, load_model_weights, load_state, refuse_to_overwrite,
                                         rng_state, save_checkpoint, set_rng_state)
from moto_rl.training.run_log import RunLogger

logger = logging.getLogger(__name__)
ALGORITHMS = {"ppo": PPO, "sac": SAC, "bc": ImitationOnly, "sil": FilteredImitation}


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def rollout_stats(batch, max_steps: int) -> dict[str, float]:
    """Whole-episode statistics of a collected batch (frames_per_batch = k * max_steps)."""
    nxt = batch["next"]
    reward = nxt["reward"].reshape(-1, max_steps)
    out = {"reward_mean": float(reward.mean()), "reward_std": float(reward.std()),
           "episode_return": float(reward.sum(-1).mean())}
    if "success" in nxt.keys():
        out["success_rate"] = float(nxt["success"].reshape(-1, max_steps).any(-1).float().mean())
    return out


def make_self_imitation(cfg: TrainConfig, clips: DemoClips, prior, task: str,
                        instruction: str) -> SelfImitation | None:
    """The self-imitation buffer when ``--self-imitation-top`` is on (stored like the demos; motion
    ids from the prior's tokenizer when the demos carry them), else None."""
    if not cfg.self_imitation_top:
        return None  # on, the config has checked that the imitation term (and so ``clips``) is active
    from moto_rl.training.gpt_train import tokenize_episode

    tokenize = (None if clips.ids is None else
                (lambda eps: [tokenize_episode(prior.tokenizer, ep, prior.dt) for ep in eps]))
    frame_step = int(clips.episodes[0].meta.get("frame_step", 1))
    return SelfImitation(clips, cfg.self_imitation_top, cfg.self_imitation_keep, frame_step,
                         {"task": task, "instruction": instruction}, tokenize, start=cfg.self_imitation_start,
                         demo_share=cfg.self_imitation_demo_share, group=cfg.self_imitation_group,
                         floor=cfg.self_imitation_floor)


class RLRun:
    def __init__(self, cfg: TrainConfig, policy: MotoPolicy, prior, clips: DemoClips | None):
        self.cfg, self.policy = cfg, policy
        self.run_dir = Path(cfg.out)
        seed_everything(cfg.seed)  # critics are initialised below; a resume overwrites them
        spec = get_task(cfg.task)
        self.instruction = policy_instruction(policy, spec.name)
        cap_reference = None
        if cfg.reward_cap == "demos":
            from moto_rl.training.policy_train import select_demos

            cap_reference = clips.episodes if clips is not None else select_demos(cfg.demo_data, spec.name,
                                                                                  "expert", cfg.demos)
        self.env = TrainEnv(spec.name, cfg.reward, prior, cfg.max_steps, cfg.seed, cfg.success_bonus,
                            cfg.reward_context, cap_reference, cfg.critic_time, cfg.reward_span,
                            repeat=cfg.self_imitation_group, stride=cfg.reset_seed_stride)
        if self.env.moto is not None and self.env.moto.cap is not None:
            logger.info("MotoReward capped at the demos' per-pair values: %s", np.round(self.env.moto.cap, 3).tolist())
        if self.env.moto is not None and self.env.moto.pay_from > 1:
            moto = self.env.moto
            logger.info("MotoReward pays pairs %d-%d only (env steps %d-%d of each episode)", moto.pay_from,
                        cfg.max_steps // moto.dt, (moto.pay_from - 1) * moto.dt, cfg.max_steps // moto.dt * moto.dt)
        tenv = self.env.torchrl
        state_dim = tenv.observation_spec["observation"].shape[-1]
        if cfg.action_std and cfg.explores:
            policy.set_std(cfg.action_std)  # a resume loads the checkpoint's std over it
        self.actor = make_actor(policy, self.instruction, tenv.action_spec, cfg.precision)
        self.imitation = ImitationTerm(cfg.imitation, clips, cfg.seed, cfg.precision)
        self.self_imitation = make_self_imitation(cfg, clips, prior, spec.name, self.instruction)
        self.algo = ALGORITHMS[cfg.algo](cfg.optim, self.actor, policy, state_dim, policy.config.act_dim,
                                         tenv.action_spec, self.imitation)
        if cfg.compares_groups:
            self.algo.use_groups(cfg.max_steps, cfg.self_imitation_group)
        self.frames = 0
        self.evals: list[dict[str, Any]] = []
        self.log_rows: list[dict[str, Any]] = []
        self._logger: RunLogger | None = None

    # ------------------------------------------------------------------ state
    def _state(self) -> dict[str, Any]:
        return {"frames": self.frames, "rng": rng_state(), "env": self.env.state_dict(),
                "imitation": self.imitation.state_dict(),
                "self_imitation": self.self_imitation.state_dict() if self.self_imitation else {},
                "modules": {k: {n: t for n, t in m.state_dict().items() if "text_encoder" not in n}
                            for k, m in self.algo.modules.items()},
                "optimizers": {k: o.state_dict() for k, o in self.algo.optimizers.items()},
                "evals": json.dumps(self.evals), "log": json.dumps(self.log_rows)}

    def save(self) -> Path:
        return save_checkpoint(self.run_dir, self.frames, self.policy, self._state(),
                               keep=self.cfg.keep_checkpoints, extra=self.algo.extra_save)

    def resume(self) -> bool:
        ckpt = latest_checkpoint(self.run_dir)
        if ckpt is None:
            logger.info("no checkpoint in %s: starting from scratch", self.run_dir)
            return False
        state = load_state(ckpt)
        load_model_weights(self.policy, ckpt)
        for k, m in self.algo.modules.items():
            m.load_state_dict(state["modules"][k], strict=False)
        for k, o in self.algo.optimizers.items():
            o.load_state_dict(state["optimizers"][k])
        self.algo.extra_load(ckpt)
        self.env.load_state_dict(state["env"])
        self.imitation.load_state_dict(state["imitation"])
        if self.self_imitation is not None:
            self.self_imitation.load_state_dict(state["self_imitation"])
            self.imitation.clips = self.self_imitation.clips()
        self.frames = int(state["frames"])
        self.evals, self.log_rows = json.loads(state["evals"]), json.loads(state["log"])
        self._rng = state["rng"]
        logger.info("resumed from %s at %d frames", ckpt, self.frames)
        return True

    # ------------------------------------------------------------------ logging
    def log(self, metrics: dict[str, float]) -> None:
        self._logger.log(metrics, self.frames)

    def evaluate(self) -> dict[str, Any]:
        cfg = self.cfg
        res = evaluate_policy(self.policy, cfg.task, cfg.eval_episodes, seed=cfg.eval_seed,
                              max_steps=cfg.max_steps, execute_steps=1, mode="readout",
                              instruction=self.instruction)
        row = eval_row(self.frames, res)
        self.evals.append(row)
        self.log({f"eval/{k}": v for k, v in row.items() if k != "frames"})
        logger.info("eval @ %d frames: success %.2f, length %.1f", self.frames, row["success_rate"],
                    row["mean_length"])
        return row

    # ------------------------------------------------------------------ loop
    def fit(self) -> dict[str, Any]:
        from torchrl.collectors import Collector

        cfg = self.cfg
        if cfg.threads:
            torch.set_num_threads(cfg.threads)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self._rng = None
        if not cfg.resume:
            refuse_to_overwrite(self.run_dir)
        check_run_config(cfg, self.run_dir)
        if cfg.resume:
            self.resume()
        if self._rng is None:
            seed_everything(cfg.seed)
        self._logger = RunLogger(self.run_dir, cfg.wandb, asdict(cfg))
        self.policy.eval()  # no dropout: the log-probs of collection and update must agree
        if not self.evals and cfg.eval_episodes:
            self.evaluate()  # the pre-RL policy
        collector = None
        if getattr(self.algo, "collects", True):
            collector = Collector(self.env.torchrl, self.actor, frames_per_batch=cfg.frames_per_batch,
                                  total_frames=-1, reset_at_each_iter=True, auto_register_policy_transforms=False)
        if self._rng is not None:
            set_rng_state(self._rng)  # after the collector's construction, as in the unbroken run
        bar = tqdm(total=cfg.frames, initial=self.frames, desc=f"{cfg.algo} {cfg.task}", unit="frame",
                   disable=not cfg.progress, dynamic_ncols=True)
        t0, done = time.time(), self.frames >= cfg.frames
        try:
            batches = collector if collector is not None else itertools.repeat(None)  # bc: virtual frames
            for batch in ([] if done else batches):
                n = cfg.frames_per_batch if batch is None else batch.numel()
                self.frames += n
                stats = {} if batch is None else rollout_stats(batch, cfg.max_steps)
                if self.self_imitation is not None:
                    space = self.env.seeded.action_space
                    stats.update(self.self_imitation.add(batch, cfg.max_steps, space.low, space.high))
                    self.imitation.clips = self.self_imitation.clips()
                metrics = self.algo.update(batch, self.frames)
                row = {"frames": self.frames, **stats, **metrics}
                self.log_rows.append(row)
                self.log({**{f"reward/{k}": v for k, v in stats.items()},
                          **{f"losses/{k}": v for k, v in metrics.items()},
                          "charts/fps": self.frames / max(1e-9, time.time() - t0)})
                bar.update(n)
                bar.set_postfix(success=f"{stats.get('success_rate', 0):.2f}",
                                eval=f"{self.evals[-1]['success_rate']:.2f}" if self.evals else "-")
                done = self.frames >= cfg.frames
                if cfg.eval_episodes and (self.frames % cfg.eval_every == 0 or done):
                    self.evaluate()
                if self.frames % cfg.ckpt_every == 0 or done:
                    self.save()
                if done:
                    break
        finally:
            bar.close()
            if collector is not None:
                collector.shutdown()
            self._logger.close()
        return self.report()

    def report(self) -> dict[str, Any]:
        final = self.run_dir / "final"
        self.policy.save_pretrained(final)
        return write_report(self.cfg, self.frames, self.evals, self.log_rows, self.cfg.bc_weight)
