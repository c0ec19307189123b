"""Meta-World v3 tasks as fast pixel Gymnasium environments.

Differences from ``gym.make("Meta-World/MT1", ...)``, each on purpose:

* one env object is reused across episodes and ``reset(seed=s)`` reproduces the same start state
  every time (Meta-World's MT1 picks one of 50 frozen goals at random; we draw the goal and object
  positions from the task's reset space with a seeded generator);
* rendering is ~5x faster: the 4096 shadow map and 4x MSAA are switched off before the first frame
  (``fast_render=False`` restores Meta-World's look);
* frames are upright (Meta-World's come out upside down);
* the observation-space bug (goal dimensions declared ``0..0`` although the goal is observed) is
  fixed, and ``info["success"]`` is a bool (``numpy.bool_``, which torchrl's info reader needs).
"""
from __future__ import annotations

import atexit
import weakref
from typing import Any

import gymnasium as gym
import numpy as np

from moto_rl.envs.gl import render_error
from moto_rl.envs.registry import TaskSpec

CAMERAS = ("corner", "corner2", "corner3", "corner4", "topview", "behindGripper", "gripperPOV")
OBS_MODES = ("pixels+state", "pixels", "state")

# Renderers freed after EGL itself is terminated print tracebacks at interpreter exit. MuJoCo
# registers eglTerminate with atexit when it makes its first context, so we register our own
# cleanup right after that first context exists: atexit runs it first (last in, first out).
# dm_control registers its own terminate when it makes a context, so every new renderer moves our
# cleanup to the front of the queue again.
_LIVE_ENVS: "weakref.WeakSet[gym.Env]" = weakref.WeakSet()


def _close_live_envs() -> None:
    for env in list(_LIVE_ENVS):
        env.close()


def register_gl_cleanup() -> None:
    atexit.unregister(_close_live_envs)
    atexit.register(_close_live_envs)


def _obs_space(obs_mode: str, image_size: int, state_dim: int, state_low, state_high) -> gym.Space:
    pixels = gym.spaces.Box(0, 255, (image_size, image_size, 3), np.uint8)
    state = gym.spaces.Box(state_low.astype(np.float32), state_high.astype(np.float32), (state_dim,),
                           np.float32)
    if obs_mode == "pixels":
        return gym.spaces.Dict({"pixels": pixels})
    if obs_mode == "state":
        return state
    return gym.spaces.Dict({"pixels": pixels, "state": state})


def check_render_args(image_size: int, obs_mode: str) -> None:
    if not isinstance(image_size, int) or not 16 <= image_size <= 1024:
        raise ValueError(f"image_size must be an int in [16, 1024], got {image_size!r}")
    if obs_mode not in OBS_MODES:
        raise ValueError(f"unknown obs_mode {obs_mode!r}; allowed: {list(OBS_MODES)}")


class MetaWorldEnv(gym.Env):
    """A Meta-World v3 task with pixels (uint8 HxWx3) and the 39-d simulator state."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 80}

    def __init__(self, spec: TaskSpec, image_size: int = 64, camera: str = "corner",
                 obs_mode: str = "pixels+state", max_episode_steps: int = 200,
                 terminate_on_success: bool = False, fast_render: bool = True,
                 render_mode: str | None = "rgb_array"):
        import metaworld

        check_render_args(image_size, obs_mode)
        if camera not in CAMERAS:
            raise ValueError(f"unknown Meta-World camera {camera!r}; allowed: {list(CAMERAS)}")
        if not 1 <= max_episode_steps <= 500:
            raise ValueError(f"max_episode_steps must be in [1, 500] (Meta-World's limit), "
                             f"got {max_episode_steps}")
        self.task = spec
        self.image_size, self.camera, self.obs_mode = image_size, camera, obs_mode
        self.max_episode_steps = max_episode_steps
        self.terminate_on_success = terminate_on_success
        self.render_mode = render_mode
        self._fast_render = fast_render
        self._render_ready = False
        self._render_registered = False

        cls = metaworld.ALL_V3_ENVIRONMENTS[spec.env_id]
        self._mw = cls(render_mode="rgb_array", camera_name=camera, width=image_size, height=image_size)
        # set_task once (Meta-World requires it), then unfreeze the reset vector so that the seeded
        # generator draws object and goal positions: a full, reproducible distribution of starts.
        self._mw.set_task(metaworld.MT1(spec.env_id, seed=0).train_tasks[0])
        self._mw._freeze_rand_vec = False
        self._mw.seeded_rand_vec = True
        self._mw.max_path_length = max_episode_steps

        space = self._mw.sawyer_observation_space
        low, high = space.low.copy(), space.high.copy()
        # The goal (last 3 dims) is observed but declared low == high == 0: widen it.
        low[-3:], high[-3:] = -np.inf, np.inf
        self.state_dim = low.shape[0]
        self.observation_space = _obs_space(obs_mode, image_size, self.state_dim, low, high)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
        self._steps = 0
        self._last_state: np.ndarray | None = None
        _LIVE_ENVS.add(self)

    # ------------------------------------------------------------------ rendering
    def _prepare_renderer(self) -> None:
        if self._fast_render:
            self._mw.model.vis.quality.shadowsize = 0
            self._mw.model.vis.quality.offsamples = 0
        self._render_ready = True

    def render(self) -> np.ndarray:
        """The current frame, uint8 (H, W, 3), upright."""
        if not self._render_ready:
            self._prepare_renderer()
        try:
            # Another env's close() (or render) may have left a different GL context current; this
            # env's frames would then come back black. Make ours current first.
            viewer = getattr(getattr(self._mw, "mujoco_renderer", None), "viewer", None)
            if viewer is not None:
                viewer.make_context_current()
            img = self._mw.render()
        except Exception as exc:  # GL failures come from several libraries
            raise render_error(exc) from exc
        if not self._render_registered:
            register_gl_cleanup()
            self._render_registered = True
        return np.ascontiguousarray(img[::-1])

    # ------------------------------------------------------------------ gym API
    def _obs(self, state: np.ndarray) -> Any:
        state = state.astype(np.float32)
        self._last_state = state
        if self.obs_mode == "state":
            return state
        out = {"pixels": self.render()}
        if self.obs_mode == "pixels+state":
            out["state"] = state
        return out

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        # One integer per episode seeds Meta-World's generator, so reset(seed=s) always gives the
        # same start state, and unseeded resets follow deterministically from the last seed.
        episode_seed = seed if seed is not None else int(self.np_random.integers(2**31 - 1))
        self._mw.seed(episode_seed)
        state, _ = self._mw.reset()
        self._steps = 0
        return self._obs(state), {"success": np.bool_(False), "episode_seed": episode_seed}

    def step(self, action):
        action = np.asarray(action, dtype=np.float32)
        if action.shape != (4,):
            raise ValueError(f"Meta-World actions have shape (4,), got {action.shape}")
        if not np.all(np.isfinite(action)):
            raise ValueError(f"action contains NaN or inf: {action}")
        state, reward, _, truncated, info = self._mw.step(np.clip(action, -1.0, 1.0))
        self._steps += 1
        info = dict(info)
        # np.bool_ rather than a Python bool: torchrl's info reader needs a dtype.
        info["success"] = np.bool_(info["success"] > 0.5)
        terminated = self.terminate_on_success and info["success"]
        truncated = bool(truncated or self._steps >= self.max_episode_steps)
        return self._obs(state), float(reward), bool(terminated), truncated, info

    @property
    def state(self) -> np.ndarray:
        """Low-dimensional simulator state of the last observation (for critics and experts)."""
        if self._last_state is None:
            raise RuntimeError("call reset() first")
        return self._last_state

    def close(self) -> None:
        renderer = getattr(self._mw, "mujoco_renderer", None)
        try:
            if renderer is not None:
                renderer.close()
                renderer._viewers = {}
                renderer.viewer = None
        except Exception:  # renderer teardown can fail at interpreter exit; nothing to save then
            pass
