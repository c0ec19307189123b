"""Run a chunked-action policy in a task and measure it: success rate, episode length, frames.

The policy is anything with ``act_chunk(frames (1, H, W, 3) uint8, [instruction]) -> (1, chunk, A)``
(a :class:`moto_rl.policy.MotoPolicy`, for instance). ``execute_steps`` actions of each chunk are
run before the policy looks again. An episode ends at its first success (its length is the number
of env steps taken to succeed) or after ``max_steps`` (length ``max_steps``).

``sample=True`` evaluates the stochastic actor instead of its mean: each executed action is drawn
from a Normal around the policy's unclipped chunk action with the policy's learned std (what RL
rollouts run, with ``execute_steps=1`` and mode ``readout``), from a generator seeded by the
episode's seed, so a sampled evaluation is as repeatable as a deterministic one.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from tqdm import tqdm

from moto_rl.envs.factory import make
from moto_rl.envs.registry import get_task


@dataclass
class EvalResult:
    task: str
    successes: list[bool] = field(default_factory=list)
    lengths: list[int] = field(default_factory=list)
    returns: list[float] = field(default_factory=list)
    videos: list[np.ndarray] = field(default_factory=list)  # (T, H, W, 3) of the recorded episodes

    @property
    def success_rate(self) -> float:
        return float(np.mean(self.successes)) if self.successes else 0.0

    @property
    def mean_length(self) -> float:
        return float(np.mean(self.lengths)) if self.lengths else 0.0

    @property
    def mean_return(self) -> float:
        return float(np.mean(self.returns)) if self.returns else 0.0

    def summary(self) -> dict:
        return {"task": self.task, "episodes": len(self.successes), "success_rate": self.success_rate,
                "mean_length": self.mean_length, "mean_return": self.mean_return,
                "successes": self.successes, "lengths": self.lengths}


def policy_instruction(policy, task: str) -> str:
    """The instruction ``policy`` is given for ``task``: the one it was fine-tuned with, else the
    task's own from the registry."""
    spec = get_task(task)
    return policy.config.tasks.get(spec.name) or spec.instruction


def evaluate_policy(policy, task: str, episodes: int, seed: int = 1000, max_steps: int = 200,
                    execute_steps: int | None = None, mode: str | None = None, record: int = 0,
                    instruction: str | None = None, progress: bool = False,
                    obs_key: str = "pixels", sample: bool = False) -> EvalResult:
    """Run ``episodes`` episodes from seeds ``seed, seed + 1, ...``; keep frames of the first ``record``.

    ``obs_key="state"`` feeds the policy the simulator state instead of the frames (baselines).
    ``sample=True`` draws the actions from the policy's Gaussian (module docstring); it needs a
    :class:`~moto_rl.policy.MotoPolicy` (``chunk_mean`` and ``std``).
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    spec = get_task(task)
    cfg = policy.config
    k = execute_steps or cfg.execute_steps
    if not 1 <= k <= cfg.chunk_size:
        raise ValueError(f"execute_steps must be in [1, {cfg.chunk_size}], got {k}")
    if sample and not (hasattr(policy, "chunk_mean") and hasattr(policy, "std")):
        raise ValueError(f"sample=True needs a policy with a Gaussian actor (chunk_mean and std), "
                         f"got {type(policy).__name__}")
    text = instruction or policy_instruction(policy, spec.name)
    env = make(task, image_size=cfg.image_size, camera=cfg.camera, max_episode_steps=max_steps)
    result = EvalResult(task=spec.name)
    try:
        for e in tqdm(range(episodes), desc=f"eval {spec.name}", disable=not progress, unit="ep"):
            obs, _ = env.reset(seed=seed + e)
            frames = [obs["pixels"]] if e < record else None
            total, success, t, done = 0.0, False, 0, False
            noise = np.random.default_rng(seed + e) if sample else None
            while not done:
                if noise is None:
                    chunk = np.asarray(policy.act_chunk(obs[obs_key][None], [text], mode))[0]
                else:
                    chunk = sampled_chunk(policy, obs[obs_key][None], text, mode, noise)
                for a in chunk[:k]:
                    obs, reward, terminated, truncated, info = env.step(a)
                    t += 1
                    total += reward
                    if frames is not None:
                        frames.append(obs["pixels"])
                    success = bool(info.get("success", False))
                    done = success or terminated or truncated
                    if done:
                        break
            result.successes.append(success)
            result.lengths.append(t)
            result.returns.append(total)
            if frames is not None:
                result.videos.append(np.stack(frames))
    finally:
        env.close()
    return result


def sampled_chunk(policy, frames: np.ndarray, text: str, mode: str | None, noise: np.random.Generator) -> np.ndarray:
    """One chunk (chunk, A) of actions drawn from ``Normal(chunk_mean, std)``, clipped to the action
    bounds afterwards (as the env clips a rollout's unclipped sample)."""
    import torch

    with torch.no_grad():
        mean = policy.chunk_mean(frames, [text], mode)[0].float().cpu().numpy()
        std = policy.std().float().cpu().numpy()
    c = policy.config
    return np.clip(mean + std * noise.standard_normal(mean.shape), c.action_low, c.action_high)
