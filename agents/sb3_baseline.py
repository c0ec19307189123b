"""The ``--algo sb3-sac --reward env`` baseline: stable-baselines3 SAC on the simulator state with
the env's ground-truth dense reward, under the same budget, episode length, evaluation and
checkpoint cadence as the Moto runs.

Checkpoints hold the SAC networks and optimizers (safetensors / ``torch.load(weights_only=True)``,
no SB3 zip, which is cloudpickled), the replay buffer arrays (``.npz``), the step counter and the
RNG states; ``--resume`` continues from them. Chunks of training end on episode boundaries, so
the env is simply reset on resume.
"""
from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from moto_rl.agents.config import TrainConfig, check_run_config
from moto_rl.agents.environment import FrameSeededResets
from moto_rl.agents.report import eval_row, write_report
from moto_rl.envs import make
from moto_rl.envs.evaluate import evaluate_policy
from moto_rl.training.checkpoint import (latest_checkpoint, load_state, refuse_to_overwrite, rng_state,
                                         save_checkpoint, set_rng_state)

logger = logging.getLogger(__name__)
BUFFER_ARRAYS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")


@dataclass
class _AdapterConfig:
    chunk_size: int = 1
    execute_steps: int = 1
    image_size: int = 64
    camera: str = "corner"
    tasks: dict = field(default_factory=dict)


class SB3Actor:
    """Lets :func:`~moto_rl.envs.evaluate.evaluate_policy` run an SB3 model on the state."""

    def __init__(self, model, image_size: int, camera: str):
        self.model = model
        self.config = _AdapterConfig(image_size=image_size, camera=camera)

    def act_chunk(self, state: np.ndarray, instructions, mode=None) -> np.ndarray:
        action, _ = self.model.predict(state, deterministic=True)
        return np.asarray(action, np.float32)[:, None]


class _Checkpointable:
    """save_pretrained-like wrapper so the shared atomic checkpoint writer can store SB3 weights."""

    def __init__(self, model):
        self.model = model

    def save_pretrained(self, folder: Path) -> None:
        from safetensors.torch import save_file

        folder.mkdir(parents=True, exist_ok=True)
        save_file({k: v.contiguous() for k, v in self.model.policy.state_dict().items()},
                  str(folder / "model.safetensors"))


def _state(model, frames: int, evals: list) -> dict[str, Any]:
    return {"frames": frames, "num_timesteps": int(model.num_timesteps), "n_updates": int(model._n_updates),
            "rng": rng_state(), "log_ent_coef": model.log_ent_coef.detach().clone(),
            "optimizers": {"actor": model.actor.optimizer.state_dict(), "critic": model.critic.optimizer.state_dict(),
                           "ent_coef": model.ent_coef_optimizer.state_dict()},
            "buffer_pos": int(model.replay_buffer.pos), "buffer_full": bool(model.replay_buffer.full),
            "evals": json.dumps(evals)}


def _save_buffer(model, folder: Path) -> None:
    rb = model.replay_buffer
    np.savez(folder / "replay.npz", **{k: getattr(rb, k) for k in BUFFER_ARRAYS})


def _load_buffer(rb, arrays, pos: int, full: bool) -> None:
    """Restore a saved replay buffer into ``rb``, oldest transition first when the sizes differ
    (runs saved before the buffer size stopped depending on ``--frames``)."""
    saved = len(arrays[BUFFER_ARRAYS[0]])
    if saved == rb.buffer_size:
        for k in BUFFER_ARRAYS:
            getattr(rb, k)[...] = arrays[k]
        rb.pos, rb.full = pos, full
        return
    if saved > rb.buffer_size:
        raise ValueError(f"the checkpoint's replay buffer holds {saved} transitions, more than this run's "
                         f"buffer_size {rb.buffer_size}: resume with --sac.buffer_size {saved} or more")
    n = saved if full else pos
    for k in BUFFER_ARRAYS:
        a = arrays[k]
        getattr(rb, k)[:n] = np.roll(a, -pos, axis=0)[:n] if full else a[:n]
    rb.pos, rb.full = n, False


def run_sb3_sac(cfg: TrainConfig) -> dict[str, Any]:
    from safetensors.torch import load_file
    from stable_baselines3 import SAC

    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    run_dir = Path(cfg.out)
    run_dir.mkdir(parents=True, exist_ok=True)
    seeded = FrameSeededResets(make(cfg.task, obs_mode="state", max_episode_steps=cfg.max_steps),
                               cfg.seed, cfg.max_steps, stride=cfg.reset_seed_stride)
    sc = cfg.sac
    model = SAC("MlpPolicy", seeded, learning_rate=sc.critic_lr, buffer_size=sc.buffer_size,
                learning_starts=sc.warmup_frames, batch_size=max(sc.batch_size, 256), tau=sc.tau, gamma=sc.gamma,
                train_freq=1, gradient_steps=1, seed=cfg.seed, verbose=0,
                tensorboard_log=str(run_dir / "tb"))
    frames, evals = 0, []
    ckpt = latest_checkpoint(run_dir)
    if not cfg.resume:
        refuse_to_overwrite(run_dir)
    check_run_config(cfg, run_dir)
    if cfg.resume and ckpt is not None:
        st = load_state(ckpt)
        model.policy.load_state_dict(load_file(str(ckpt / "model" / "model.safetensors")))
        model.actor.optimizer.load_state_dict(st["optimizers"]["actor"])
        model.critic.optimizer.load_state_dict(st["optimizers"]["critic"])
        model.ent_coef_optimizer.load_state_dict(st["optimizers"]["ent_coef"])
        with torch.no_grad():
            model.log_ent_coef.copy_(st["log_ent_coef"])
        _load_buffer(model.replay_buffer, np.load(ckpt / "replay.npz", allow_pickle=False), st["buffer_pos"], st["buffer_full"])
        model.num_timesteps, model._n_updates = st["num_timesteps"], st["n_updates"]
        frames, evals = int(st["frames"]), json.loads(st["evals"])
        seeded.frames = frames
        set_rng_state(st["rng"])
        logger.info("resumed the sb3-sac baseline from %s at %d frames", ckpt, frames)

    def evaluate() -> None:
        if not cfg.eval_episodes:
            return
        res = evaluate_policy(SB3Actor(model, 64, "corner"), cfg.task, cfg.eval_episodes, seed=cfg.eval_seed,
                              max_steps=cfg.max_steps, obs_key="state")
        evals.append(eval_row(frames, res))
        logger.info("sb3-sac eval @ %d frames: success %.2f", frames, res.success_rate)

    if not evals:
        evaluate()
    chunk = math.gcd(cfg.ckpt_every, cfg.eval_every)  # learn() stops at every eval and checkpoint frame
    while frames < cfg.frames:
        n = min(chunk, cfg.frames - frames)
        model.learn(total_timesteps=n, reset_num_timesteps=frames == 0, progress_bar=cfg.progress,
                    tb_log_name="sb3_sac")
        frames += n
        if frames % cfg.eval_every == 0 or frames >= cfg.frames:
            evaluate()
        if frames % cfg.ckpt_every == 0 or frames >= cfg.frames:
            save_checkpoint(run_dir, frames, _Checkpointable(model), _state(model, frames, evals),
                            keep=cfg.keep_checkpoints, extra=lambda folder: _save_buffer(model, folder))
    seeded.close()
    report = write_report(cfg, frames, evals, [], bc_weight=0.0)
    print(f"sb3-sac {cfg.task}: success {report['pre_rl_success']} at start -> {report['final_success']} after "
          f"{frames} frames ({run_dir / 'report.json'})")
    return report
