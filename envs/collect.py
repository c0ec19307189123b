"""``moto-rl collect``: record episodes of registered tasks into the episode format.

Resumable: episode ``i`` of (task, policy) always uses env seed ``seed + i`` and is written to
``DIR/<task>/<policy>/<seed + i>.npz``; a rerun skips the files that exist and load, and re-records
a corrupt one. A crash loses at most the episode in flight (files are written atomically).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from moto_rl.data.format import Episode, episode_path, is_valid_episode, iter_episode_paths, read_meta, write_episode
from moto_rl.envs.factory import make
from moto_rl.envs.policies import POLICIES, make_policy
from moto_rl.envs.registry import TaskSpec, resolve_tasks

logger = logging.getLogger(__name__)


@dataclass
class CollectConfig:
    task: str = field(default="drawer-open", metadata={"help": "task name(s), comma-separated, or 'all' (Meta-World) / 'dmc'"})
    episodes: int = field(default=10, metadata={"help": "episodes per task and policy"})
    policy: str = field(default="expert", metadata={
        "help": "comma-separated; Meta-World: expert|noisy|perturbed|random, dm_control: noisy-random|random"})
    out: str = field(default="data/episodes", metadata={"help": "dataset folder"})
    seed: int = field(default=0, metadata={"help": "episode i uses env seed seed+i"})
    frame_step: int = field(default=2, metadata={"help": "store a frame every k env steps"})
    image_size: int = 64
    camera: str = field(default="", metadata={"help": "camera name/id; empty = the env default"})
    max_steps: int = field(default=200, metadata={"help": "episode step limit"})
    stop_after_success: int = field(default=16, metadata={"help": "steps kept after the first success; -1 = never stop"})
    noise: float = field(default=0.6, metadata={"help": "std of the noisy expert's Gaussian action noise"})
    repeat_prob: float = field(default=0.3, metadata={"help": "noisy expert: probability of repeating the last action"})
    progress: bool = True

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise ValueError(f"episodes must be >= 1, got {self.episodes}")
        if self.frame_step < 1:
            raise ValueError(f"frame_step must be >= 1, got {self.frame_step}")
        if self.max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {self.max_steps}")
        for p in self.policies:
            if p not in POLICIES:
                raise ValueError(f"unknown policy {p!r}; allowed: {list(POLICIES)}")

    @property
    def policies(self) -> list[str]:
        return [p.strip() for p in self.policy.split(",") if p.strip()]


def record_episode(env, policy, spec: TaskSpec, seed: int, cfg: CollectConfig, policy_name: str) -> Episode:
    """Run one episode from ``reset(seed=seed)`` and return it (frames every ``frame_step`` steps)."""
    policy.reset(seed)
    obs, _ = env.reset(seed=seed)
    frames, frame_index = [obs["pixels"]], [0]
    states, actions, rewards, successes = [obs["state"]], [], [], []
    first_success = None
    for t in range(cfg.max_steps):
        action = policy(obs["state"])
        obs, reward, terminated, truncated, info = env.step(action)
        actions.append(action)
        rewards.append(reward)
        success = bool(info.get("success", False))
        successes.append(success)
        states.append(obs["state"])
        if (t + 1) % cfg.frame_step == 0:
            frames.append(obs["pixels"])
            frame_index.append(t + 1)
        if success and first_success is None:
            first_success = t
        done_after_success = (first_success is not None and cfg.stop_after_success >= 0
                              and t - first_success >= cfg.stop_after_success)
        if terminated or truncated or done_after_success:
            break
    meta = {"task": spec.name, "suite": spec.suite, "instruction": spec.instruction,
            "policy": policy_name, "seed": seed, "frame_step": cfg.frame_step,
            "image_size": cfg.image_size, "camera": cfg.camera or str(env.camera),
            "first_success_step": first_success,
            "noise": cfg.noise if policy_name == "noisy" else None,
            "repeat_prob": cfg.repeat_prob if policy_name == "noisy" else None}
    return Episode(frames=np.stack(frames), frame_index=np.asarray(frame_index, np.int32),
                   actions=np.stack(actions).astype(np.float32), rewards=np.asarray(rewards, np.float32),
                   successes=np.asarray(successes, bool), states=np.stack(states).astype(np.float32),
                   meta=meta)


def run(cfg: CollectConfig) -> dict[str, int]:
    """Collect; returns counts ``{"written": n, "skipped": m}``."""
    specs = resolve_tasks(cfg.task)
    plan = []
    for spec in specs:
        for pol in cfg.policies:
            make_policy(pol, spec, np.zeros(1), np.zeros(1))  # reject bad (task, policy) pairs up front
            for i in range(cfg.episodes):
                plan.append((spec, pol, cfg.seed + i))
    todo = []
    for spec, pol, seed in plan:
        path = episode_path(cfg.out, spec.name, pol, seed)
        if path.exists():
            if is_valid_episode(path):
                continue
            logger.warning("re-recording corrupt episode %s", path)
        todo.append((spec, pol, seed, path))
    counts = {"written": 0, "skipped": len(plan) - len(todo)}
    bar = tqdm(total=len(todo), desc="collect", unit="ep", disable=not cfg.progress, dynamic_ncols=True)
    env, env_task, policies, n_success = None, None, {}, 0
    try:
        for spec, pol, seed, path in todo:
            if env_task != spec.name:  # reuse one env per task: construction costs ~0.2-1 s
                if env is not None:
                    env.close()
                camera = cfg.camera or None
                if camera is not None and spec.suite == "dmc":
                    camera = int(camera)
                env = make(spec.name, image_size=cfg.image_size, camera=camera,
                           max_episode_steps=cfg.max_steps)
                env_task, policies = spec.name, {}
            if pol not in policies:
                policies[pol] = make_policy(pol, spec, env.action_space.low, env.action_space.high,
                                            noise=cfg.noise, repeat_prob=cfg.repeat_prob)
            ep = record_episode(env, policies[pol], spec, seed, cfg, pol)
            write_episode(path, ep)
            counts["written"] += 1
            n_success += ep.success
            bar.update(1)
            bar.set_postfix(task=spec.name, policy=pol, success=f"{n_success / counts['written']:.2f}")
    finally:
        bar.close()
        if env is not None:
            env.close()
    logger.info("collect: %s into %s", counts, Path(cfg.out))
    return counts


def _successful(data: str, task: str, policy: str) -> int:
    try:
        return sum(bool(read_meta(p).get("success")) for p in iter_episode_paths(data, [task], [policy]))
    except FileNotFoundError:
        return 0


def ensure_demos(data: str, task: str, policy: str, needed: int, image_size: int, camera: str,
                 dt: int, max_steps: int) -> None:
    """Record ``policy`` episodes of ``task`` into ``data`` until ``needed`` of them succeeded.

    Frames are stored every 2 env steps when that divides the prior's ``dt``, else every step.
    """
    frame_step = 2 if dt % 2 == 0 else 1
    episodes = needed
    have = _successful(data, task, policy)
    while have < needed:
        if episodes > 4 * needed + 10:
            raise RuntimeError(f"the {policy} policy of {task} succeeded in only {have} of {episodes} "
                               f"episodes; need {needed}")
        run(CollectConfig(task=task, episodes=episodes, policy=policy, out=data, image_size=image_size,
                          camera=camera, frame_step=frame_step, max_steps=max_steps, progress=True))
        have = _successful(data, task, policy)
        episodes += needed - have + 1
