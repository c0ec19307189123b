"""Simulated tasks for moto_rl: Meta-World v3 and dm_control as fast pixel Gymnasium envs.

Installed as ``moto_rl.envs``. Importing it picks a headless GL backend (see :mod:`.gl`).
"""
from moto_rl.envs.gl import select_gl_backend

select_gl_backend()

from moto_rl.envs.factory import make, make_vec, to_torchrl  # noqa: E402
from moto_rl.envs.reward import MotoReward, MotoRewardVector  # noqa: E402
from moto_rl.envs.registry import TASKS, TaskSpec, get_task, instruction_for, list_tasks, resolve_tasks  # noqa: E402

__all__ = ["make", "make_vec", "to_torchrl", "MotoReward", "MotoRewardVector", "TASKS", "TaskSpec", "get_task", "instruction_for", "list_tasks",
           "resolve_tasks", "select_gl_backend"]
