"""Data-collection policies: Meta-World's scripted experts, noisy experts and random actions.

* ``expert``: ``metaworld.policies`` scripted policy of the task (reads the simulator state).
* ``noisy``: the expert plus Gaussian noise of std ``noise`` on every action, and with probability
  ``repeat_prob`` the previous action repeated: motion that looks purposeful but often fails.
* ``random``: uniform actions.
* ``noisy-random`` (dm_control): random actions smoothed by an AR(1) filter, so they move.
* ``perturbed``: the expert aimed at the wrong place: it sees the object and goal positions shifted
  by a random offset (``offset`` metres in x and y, drawn once per episode), so its motion is as
  smooth and deliberate as the expert's but usually misses: the paper's "failed" class.
* ``stopped``: the expert for its first ``stop_at`` steps, then holding still (no hand motion, its
  last gripper command kept): deliberate motion that stops short, the "failed" class's other form.
"""
from __future__ import annotations

from typing import Protocol

import numpy as np

from moto_rl.envs.registry import TaskSpec

POLICIES = ("expert", "noisy", "random", "noisy-random", "perturbed", "stopped")
DMC_POLICIES = ("random", "noisy-random")


class Policy(Protocol):
    def reset(self, seed: int) -> None: ...

    def __call__(self, state: np.ndarray) -> np.ndarray: ...


class RandomPolicy:
    def __init__(self, low: np.ndarray, high: np.ndarray):
        self.low, self.high = low, high
        self.rng = np.random.default_rng(0)

    def reset(self, seed: int) -> None:
        self.rng = np.random.default_rng([seed, 11])

    def __call__(self, state: np.ndarray) -> np.ndarray:
        return self.rng.uniform(self.low, self.high).astype(np.float32)


class SmoothRandomPolicy(RandomPolicy):
    """AR(1)-filtered uniform noise: ``a_t = rho * a_{t-1} + (1 - rho) * u_t``."""

    def __init__(self, low: np.ndarray, high: np.ndarray, rho: float = 0.8):
        super().__init__(low, high)
        self.rho = rho
        self.prev = np.zeros_like(low)

    def reset(self, seed: int) -> None:
        super().reset(seed)
        self.prev = np.zeros_like(self.low)

    def __call__(self, state: np.ndarray) -> np.ndarray:
        u = self.rng.uniform(self.low, self.high)
        self.prev = self.rho * self.prev + (1 - self.rho) * u
        return np.clip(self.prev / (1 - self.rho) ** 0.5, self.low, self.high).astype(np.float32)


class ExpertPolicy:
    """Meta-World's scripted policy for one task."""

    def __init__(self, spec: TaskSpec):
        from metaworld.policies import ENV_POLICY_MAP

        self._policy = ENV_POLICY_MAP[spec.env_id]()

    def reset(self, seed: int) -> None:
        pass

    def __call__(self, state: np.ndarray) -> np.ndarray:
        return np.clip(self._policy.get_action(state.astype(np.float64)), -1, 1).astype(np.float32)


class NoisyExpertPolicy(ExpertPolicy):
    def __init__(self, spec: TaskSpec, noise: float = 0.6, repeat_prob: float = 0.3):
        super().__init__(spec)
        if noise < 0 or not 0 <= repeat_prob < 1:
            raise ValueError(f"noise must be >= 0 and repeat_prob in [0, 1), got {noise}, {repeat_prob}")
        self.noise, self.repeat_prob = noise, repeat_prob
        self.rng = np.random.default_rng(0)
        self.prev: np.ndarray | None = None

    def reset(self, seed: int) -> None:
        self.rng = np.random.default_rng([seed, 7])
        self.prev = None

    def __call__(self, state: np.ndarray) -> np.ndarray:
        if self.prev is not None and self.rng.random() < self.repeat_prob:
            return self.prev
        a = super().__call__(state) + self.rng.normal(0.0, self.noise, size=4)
        self.prev = np.clip(a, -1, 1).astype(np.float32)
        return self.prev


class PerturbedExpertPolicy(ExpertPolicy):
    """The expert reading object (obs[4:7]) and goal (obs[36:39]) positions shifted in x-y."""

    def __init__(self, spec: TaskSpec, offset: float = 0.12):
        super().__init__(spec)
        self.offset = offset
        self.shift = np.zeros(3)

    def reset(self, seed: int) -> None:
        rng = np.random.default_rng([seed, 13])
        angle = rng.uniform(0, 2 * np.pi)
        self.shift = np.array([np.cos(angle), np.sin(angle), 0.0]) * self.offset

    def __call__(self, state: np.ndarray) -> np.ndarray:
        seen = state.astype(np.float64).copy()
        seen[4:7] += self.shift
        seen[36:39] += self.shift
        return np.clip(self._policy.get_action(seen), -1, 1).astype(np.float32)


class StoppedExpertPolicy(ExpertPolicy):
    """The expert for ``stop_at`` steps after each reset, then a still hand with its last grip."""

    def __init__(self, spec: TaskSpec, stop_at: int):
        super().__init__(spec)
        if stop_at < 0:
            raise ValueError(f"stop_at must be >= 0 steps, got {stop_at}")
        self.stop_at = stop_at
        self.t, self.grip = 0, 0.0

    def reset(self, seed: int) -> None:
        self.t, self.grip = 0, 0.0

    def __call__(self, state: np.ndarray) -> np.ndarray:
        self.t += 1
        if self.t <= self.stop_at:
            a = super().__call__(state)
            self.grip = float(a[3])
            return a
        return np.array([0.0, 0.0, 0.0, self.grip], dtype=np.float32)


def make_policy(name: str, spec: TaskSpec, action_low: np.ndarray, action_high: np.ndarray,
                noise: float = 0.6, repeat_prob: float = 0.3, stop_at: int = 50) -> Policy:
    allowed = POLICIES if spec.suite == "metaworld" else DMC_POLICIES
    if name not in allowed:
        raise ValueError(f"policy {name!r} is not available for {spec.name} ({spec.suite}); "
                         f"allowed: {list(allowed)}")
    if name == "expert":
        return ExpertPolicy(spec)
    if name == "noisy":
        return NoisyExpertPolicy(spec, noise=noise, repeat_prob=repeat_prob)
    if name == "perturbed":
        return PerturbedExpertPolicy(spec)
    if name == "stopped":
        return StoppedExpertPolicy(spec, stop_at)
    if name == "noisy-random":
        return SmoothRandomPolicy(action_low, action_high)
    return RandomPolicy(action_low, action_high)
