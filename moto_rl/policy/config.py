"""What a Moto policy is: its Moto-GPT, how actions map onto the head, and its exploration noise.

Meta-World's action is 4-d: an xyz end-effector delta and a gripper effort, all in [-1, 1]. It
maps onto the official head as ``act_dim = 4`` (3 arm dims + 1 gripper dim). The official model
treats the gripper as binary (BCE on a raw logit); Meta-World's scripted experts command
continuous efforts (mostly +-1, some in between), and RL needs one distribution over all four
dims, so moto_rl regresses the gripper with smooth-L1 (the official code's other option,
``gripper_loss="smooth_l1"``) and reads it out in action units. Each timestep of Moto-GPT spans
``dt`` env steps (one motion-token pair), so its action chunk holds the ``chunk_size = dt``
actions taken between frame t and frame t + dt.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from moto_rl.models.gpt import MotoGPTConfig
from moto_rl.models.gpt.configuration import _as_config

ACTION_MODES = ("readout", "generate")


@dataclass
class PolicyConfig:
    """Attributes:
        gpt: the Moto-GPT (must have ``act_pred=True``).
        dt: env steps per Moto-GPT timestep (the prior's tokenizer dt).
        image_size, camera: the frames the policy reads (the prior's).
        mode: ``"readout"`` (the action queries do not see motion tokens: one forward pass) or
            ``"generate"`` (sample the next motion tokens greedily, then read the actions with them).
        execute_steps: actions of a chunk executed before the policy looks again (evaluation);
            0 = half the chunk.
        log_std_init: initial log standard deviation of the Gaussian actor, per action dim.
        log_std_min, log_std_max: clamp of the learned log standard deviation.
        action_low, action_high: the env's action bounds (actions are clipped to them).
        tasks: the tasks the policy was fine-tuned on (task -> instruction).
    """

    gpt: MotoGPTConfig = field(default_factory=lambda: MotoGPTConfig(act_dim=4, chunk_size=8,
                                                                     gripper_loss="smooth_l1"))
    dt: int = 8
    image_size: int = 64
    camera: str = "corner"
    mode: str = "readout"
    execute_steps: int = 0
    log_std_init: float = -1.2
    log_std_min: float = -5.0
    log_std_max: float = 1.0
    action_low: float = -1.0
    action_high: float = 1.0
    tasks: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.gpt = _as_config(self.gpt, MotoGPTConfig, "gpt")
        if not self.gpt.act_pred:
            raise ValueError("a policy's Moto-GPT needs action queries: gpt.act_pred must be True")
        if self.mode not in ACTION_MODES:
            raise ValueError(f"unknown mode {self.mode!r}; allowed: {list(ACTION_MODES)}")
        if self.mode == "generate" and not self.gpt.latent_motion_pred:
            raise ValueError("mode 'generate' needs motion tokens, but this policy has none "
                             "(gpt.latent_motion_pred=False); use mode 'readout'")
        if self.execute_steps == 0:
            self.execute_steps = max(1, self.gpt.chunk_size // 2)
        if not 1 <= self.execute_steps <= self.gpt.chunk_size:
            raise ValueError(f"execute_steps must be in [1, chunk_size = {self.gpt.chunk_size}], "
                             f"got {self.execute_steps}")
        if self.dt < 1:
            raise ValueError(f"dt must be >= 1, got {self.dt}")
        if not self.log_std_min < self.log_std_max:
            raise ValueError(f"log_std_min ({self.log_std_min}) must be < log_std_max ({self.log_std_max})")
        if not self.action_low < self.action_high:
            raise ValueError(f"action_low ({self.action_low}) must be < action_high ({self.action_high})")

    @property
    def act_dim(self) -> int:
        return self.gpt.act_dim

    @property
    def chunk_size(self) -> int:
        return self.gpt.chunk_size

    @staticmethod
    def policy_gpt_overrides(act_dim: int, dt: int, **extra: Any) -> dict[str, Any]:
        """What co-fine-tuning changes in a prior's Moto-GPT config."""
        return {"act_pred": True, "act_dim": act_dim, "chunk_size": dt, "gripper_loss": "smooth_l1", **extra}
