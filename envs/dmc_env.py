"""dm_control suite tasks as pixel Gymnasium environments.

Pixels are rendered with shadows and multisampling off (about 3.5x faster than dm_control's
default). The state is the task's observation dict flattened in key order. dm_control tasks have no
success signal: ``info["success"]`` is absent (see the README, "Supported tasks").
"""
from __future__ import annotations

import gymnasium as gym
import numpy as np

from moto_rl.envs.gl import render_error
from moto_rl.envs.metaworld_env import _LIVE_ENVS, _obs_space, check_render_args, register_gl_cleanup
from moto_rl.envs.registry import TaskSpec


def _flatten(observation: dict) -> np.ndarray:
    return np.concatenate([np.asarray(v, dtype=np.float32).ravel() for v in observation.values()])


class DMCEnv(gym.Env):
    """A dm_control task with pixels (uint8 HxWx3) and the flattened state."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(self, spec: TaskSpec, image_size: int = 64, camera: int = 0,
                 obs_mode: str = "pixels+state", max_episode_steps: int = 1000,
                 fast_render: bool = True, render_mode: str | None = "rgb_array"):
        from dm_control import suite

        check_render_args(image_size, obs_mode)
        self.task = spec
        self.image_size, self.camera, self.obs_mode = image_size, int(camera), obs_mode
        self.max_episode_steps = max_episode_steps
        self.render_mode = render_mode
        self._env = suite.load(spec.domain, spec.dmc_task, task_kwargs={"random": 0})
        if fast_render:
            self._env.physics.model.vis.quality.shadowsize = 0
            self._env.physics.model.vis.quality.offsamples = 0
        ncam = self._env.physics.model.ncam
        if not 0 <= self.camera < max(ncam, 1):
            raise ValueError(f"camera {camera} out of range for {spec.name}: it has {ncam} cameras")
        aspec = self._env.action_spec()
        self.action_space = gym.spaces.Box(aspec.minimum.astype(np.float32),
                                           aspec.maximum.astype(np.float32), aspec.shape, np.float32)
        self.state_dim = int(sum(int(np.prod(s.shape)) for s in self._env.observation_spec().values()))
        inf = np.full(self.state_dim, np.inf)
        self.observation_space = _obs_space(obs_mode, image_size, self.state_dim, -inf, inf)
        self._steps = 0
        self._last_state: np.ndarray | None = None
        self._render_registered = False
        self._closed = False
        _LIVE_ENVS.add(self)

    def render(self) -> np.ndarray:
        try:
            img = self._env.physics.render(self.image_size, self.image_size, camera_id=self.camera)
        except Exception as exc:
            raise render_error(exc) from exc
        if not self._render_registered:
            register_gl_cleanup()
            self._render_registered = True
        return np.ascontiguousarray(img)

    def _obs(self, observation: dict):
        state = _flatten(observation)
        self._last_state = state
        if self.obs_mode == "state":
            return state
        out = {"pixels": self.render()}
        if self.obs_mode == "pixels+state":
            out["state"] = state
        return out

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        episode_seed = seed if seed is not None else int(self.np_random.integers(2**31 - 1))
        self._env.task._random = np.random.RandomState(episode_seed)
        ts = self._env.reset()
        self._steps = 0
        return self._obs(ts.observation), {"episode_seed": episode_seed}

    def step(self, action):
        action = np.asarray(action, dtype=np.float32)
        if action.shape != self.action_space.shape:
            raise ValueError(f"{self.task.name} actions have shape {self.action_space.shape}, "
                             f"got {action.shape}")
        if not np.all(np.isfinite(action)):
            raise ValueError(f"action contains NaN or inf: {action}")
        ts = self._env.step(np.clip(action, self.action_space.low, self.action_space.high))
        self._steps += 1
        terminated = bool(ts.last() and ts.discount == 0.0)
        truncated = bool((ts.last() and not terminated) or self._steps >= self.max_episode_steps)
        return self._obs(ts.observation), float(ts.reward or 0.0), terminated, truncated, {}

    @property
    def state(self) -> np.ndarray:
        if self._last_state is None:
            raise RuntimeError("call reset() first")
        return self._last_state

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:  # free the GL context now, before EGL is terminated at interpreter exit
            self._env.physics.free()
        except Exception:
            pass
