"""``make`` and ``make_vec``: build any registered task as a Gymnasium env."""
from __future__ import annotations

from typing import Any, Callable

import gymnasium as gym

from moto_rl.envs.registry import get_task


def make(task: str, image_size: int = 64, camera: str | int | None = None,
         obs_mode: str = "pixels+state", max_episode_steps: int | None = None,
         seed: int | None = None, **kwargs: Any) -> gym.Env:
    """Make a pixel env for ``task`` (``"drawer-open"``, ``"cheetah-run"``, ...).

    Observations are ``{"pixels": uint8 (H, W, 3), "state": float32 (D,)}`` by default
    (``obs_mode="pixels"`` or ``"state"`` for one of them). ``seed`` seeds the first reset.
    """
    spec = get_task(task)
    if spec.suite == "metaworld":
        from moto_rl.envs.metaworld_env import MetaWorldEnv

        env: gym.Env = MetaWorldEnv(spec, image_size=image_size, camera=camera or "corner",
                                    obs_mode=obs_mode, max_episode_steps=max_episode_steps or 200,
                                    **kwargs)
    else:
        from moto_rl.envs.dmc_env import DMCEnv

        env = DMCEnv(spec, image_size=image_size, camera=0 if camera is None else camera,
                     obs_mode=obs_mode, max_episode_steps=max_episode_steps or 1000, **kwargs)
    if seed is not None:
        env.reset(seed=seed)
    return env


def make_vec(task: str, num_envs: int, seed: int = 0, vectorization: str = "sync",
             **kwargs: Any) -> gym.vector.VectorEnv:
    """A vector of ``num_envs`` copies of ``task``; sub-env i is seeded with ``seed + i``.

    ``"sync"`` runs all sub-envs in this process (best on few cores); ``"async"`` uses subprocesses.
    """
    if num_envs < 1:
        raise ValueError(f"num_envs must be >= 1, got {num_envs}")
    get_task(task)  # fail early, in this process, on an unknown name

    def thunk(i: int) -> Callable[[], gym.Env]:
        return lambda: make(task, **kwargs)

    fns = [thunk(i) for i in range(num_envs)]
    if vectorization == "sync":
        venv: gym.vector.VectorEnv = gym.vector.SyncVectorEnv(fns)
    elif vectorization == "async":
        venv = gym.vector.AsyncVectorEnv(fns)
    else:
        raise ValueError(f"unknown vectorization {vectorization!r}; allowed: ['sync', 'async']")
    venv.reset(seed=[seed + i for i in range(num_envs)])
    return venv


def to_torchrl(env: gym.Env, read_success: bool | None = None):
    """Wrap a moto_rl env in torchrl's ``GymWrapper``; Meta-World's ``info["success"]`` becomes
    the boolean entry ``"success"`` of each step's tensordict."""
    import torch
    from torchrl.data import Categorical
    from torchrl.envs import GymWrapper
    from torchrl.envs.gym_like import default_info_dict_reader

    wrapped = GymWrapper(env)
    suite = getattr(getattr(env.unwrapped, "task", None), "suite", None)
    if read_success if read_success is not None else suite == "metaworld":
        wrapped.set_info_dict_reader(default_info_dict_reader(
            ["success"], spec={"success": Categorical(2, shape=(), dtype=torch.bool)}))
    return wrapped
