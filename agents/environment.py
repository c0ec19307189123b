"""The training env: pixels + state, the chosen reward, resets seeded by the frame counter.

Reset seeds come from the number of env frames taken so far (``seed * stride + frames // max_steps``):
episodes have a fixed length, so the i-th training episode always starts from the same state,
in an unbroken run and in one resumed from a checkpoint (which restores the frame counter).
With ``repeat`` = k, k consecutive episodes share a seed (``seed * stride + frames // max_steps // k``):
self-imitation's groups, several tries from one start state. ``stride`` (``--reset-seed-stride``,
``RESET_SEED_STRIDE`` by default) keeps the runs of different seeds on disjoint start states; with
``stride`` 1 (every run recorded before it existed) run seeds s and s + 1 shared all but one of
their start states, one episode (or group) apart, and differed mostly in their action noise.

With ``time_left`` the state the critics read (never the policy, which sees pixels) ends in the
fraction of the episode still to come, 1 at reset and 0 at the last step: with fixed-length
episodes the return-to-go depends on it (Pardo et al. 2018, "Time Limits in Reinforcement
Learning"), and a critic that cannot see it leaves the advantages full of that dependence.
"""
from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from moto_rl.agents.config import RESET_SEED_STRIDE
from moto_rl.envs import MotoReward, make, to_torchrl


class FrameSeededResets(gym.Wrapper):
    def __init__(self, env: gym.Env, seed: int, max_steps: int, frames: int = 0, repeat: int = 1,
                 stride: int = RESET_SEED_STRIDE):
        super().__init__(env)
        if repeat < 1:
            raise ValueError(f"repeat must be >= 1 episodes per reset seed, got {repeat}")
        if stride < 1:
            raise ValueError(f"stride must be >= 1 reset seeds between run seeds, got {stride}")
        self.base_seed, self.max_steps, self.frames, self.repeat = seed * stride, max_steps, frames, repeat

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        # The caller's seed is ignored on purpose: the frame counter decides (see module docstring).
        return self.env.reset(seed=self.base_seed + self.frames // self.max_steps // self.repeat, options=options)

    def step(self, action):
        self.frames += 1
        return self.env.step(action)


class TimeLeft(gym.Wrapper):
    """Appends ``1 - t / max_steps`` to ``obs["state"]`` (see the module docstring)."""

    def __init__(self, env: gym.Env, max_steps: int):
        super().__init__(env)
        self.max_steps, self.t = max_steps, 0
        space = env.observation_space
        if not isinstance(space, gym.spaces.Dict) or "state" not in space.spaces:
            raise ValueError(f"time_left needs observations with a 'state' entry, got {space}")
        state = space["state"]
        low = np.append(state.low, np.float32(0)).astype(state.dtype)
        high = np.append(state.high, np.float32(1)).astype(state.dtype)
        self.observation_space = gym.spaces.Dict({**space.spaces, "state": gym.spaces.Box(low, high, dtype=state.dtype)})

    def _obs(self, obs: dict) -> dict:
        left = max(0.0, 1.0 - self.t / self.max_steps)
        return {**obs, "state": np.append(obs["state"], np.float32(left)).astype(obs["state"].dtype)}

    def reset(self, **kwargs):
        self.t = 0
        obs, info = self.env.reset(**kwargs)
        return self._obs(obs), info

    def step(self, action):
        self.t += 1
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._obs(obs), reward, terminated, truncated, info


class TrainEnv:
    """Holds the gymnasium chain (to read and restore its state) and the torchrl env on top."""

    def __init__(self, task: str, reward: str, prior, max_steps: int, seed: int, success_bonus: float = 1.0,
                 context: str = "chunked", cap_reference=None, time_left: bool = False, span: str = "all",
                 repeat: int = 1, stride: int = RESET_SEED_STRIDE):
        base = make(task, image_size=prior.info.image_size, camera=prior.info.camera,
                    max_episode_steps=max_steps)
        self.moto: MotoReward | None = None
        env: gym.Env = base
        if reward == "none":  # the no-signal control: PPO's updates with every reward 0
            env = gym.wrappers.TransformReward(base, lambda r: 0.0)
        elif reward != "env":
            self.moto = MotoReward(base, model=prior, task=task, context=context,
                                   success_bonus=success_bonus if reward == "moto+success" else 0.0)
            if cap_reference is not None:  # demos: no pair pays more than the demos earned there
                self.moto.set_cap(self.moto.reference_scores(cap_reference))
            if span == "last":  # from the first pair of the episode's last chunked window on
                self.moto.set_pay_from(self.moto.scorer.last_window_start(max_steps // self.moto.dt))
            env = self.moto
        self.seeded = FrameSeededResets(env, seed, max_steps, repeat=repeat, stride=stride)
        self.torchrl = to_torchrl(TimeLeft(self.seeded, max_steps) if time_left else self.seeded)

    def state_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"frames": self.seeded.frames}
        if self.moto is not None:
            s = self.moto.stats
            out["moto_stats"] = [float(s.count), float(s.mean), float(s.m2)]
            out["moto_nonfinite"] = int(self.moto.nonfinite_count)
        return out

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.seeded.frames = int(state["frames"])
        if self.moto is not None and "moto_stats" in state:
            self.moto.stats.count, self.moto.stats.mean, self.moto.stats.m2 = state["moto_stats"]
            self.moto.nonfinite_count = int(state["moto_nonfinite"])

    def close(self) -> None:
        self.torchrl.close()
