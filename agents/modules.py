"""torchrl modules around a :class:`~moto_rl.policy.MotoPolicy`, and the state critics.

The actor reads ``"pixels"`` (what the policy was co-fine-tuned on) and writes ``loc``/``scale``
of an independent Normal; samples go to the env unclipped (the env clips to [-1, 1]), so the
log-probabilities are those of the actions taken. The critics read the simulator ``"state"``
(privileged information, used only for training: the policy never sees it). With precision
``bf16`` the policy's batched passes (updates, SAC targets) run under ``torch.autocast`` (weights,
gradients and outputs stay fp32); passes on fewer than ``BF16_MIN_BATCH`` frames, such as a
collection step, stay fp32, where bf16 is slower (``benchmarks/precision.py``).
"""
from __future__ import annotations

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import MLP, IndependentNormal, ProbabilisticActor, ValueOperator

from moto_rl.policy import MotoPolicy


BF16_MIN_BATCH = 8


NATIVE_BF16_FLAGS = ("amx_bf16", "avx512_bf16")


def cpu_flags(path: str = "/proc/cpuinfo") -> set[str] | None:
    """The CPU's feature flags from ``path``; None where it cannot be read (not Linux)."""
    try:
        with open(path) as f:
            return set(f.read().split())
    except OSError:
        return None


def precision_warning(precision: str, device: str, flags: set[str] | None) -> str | None:
    """A warning for ``--precision bf16`` on a CPU without native bf16 (``flags`` lacks AMX-BF16
    and AVX512-BF16), where autocast emulates it: ``benchmarks/precision.py`` measured a
    forward + backward on 64 frames 20x slower than fp32 on an AVX2-only AMD EPYC. ``device`` is a
    ``torch.device.type`` (``"cpu"``, ``"cuda"``). None otherwise, and where the flags are unknown."""
    if precision != "bf16" or device != "cpu" or flags is None:
        return None
    if flags.isdisjoint(NATIVE_BF16_FLAGS):
        return ("--precision bf16 on a CPU without AMX-BF16 or AVX512-BF16: bf16 is emulated there and the "
                "updates run many times slower than fp32 (benchmarks/precision.py measures it); use fp32")
    return None


def policy_autocast(policy: MotoPolicy, precision: str) -> torch.autocast:
    """The autocast context for the policy's forward and backward passes at ``precision``."""
    return torch.autocast(policy.device.type, dtype=torch.bfloat16, enabled=precision == "bf16")


class MotoActorNet(nn.Module):
    """pixels (..., H, W, 3) uint8 -> (loc, scale) (..., act_dim), for one fixed instruction."""

    def __init__(self, policy: MotoPolicy, instruction: str, precision: str = "fp32"):
        super().__init__()
        self.policy, self.instruction, self.precision = policy, instruction, precision
        policy.lang_features([instruction])  # load the text encoder and cache the instruction now

    def forward(self, pixels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        lead = pixels.shape[:-3]
        flat = pixels.reshape(-1, *pixels.shape[-3:])
        precision = self.precision if flat.shape[0] >= BF16_MIN_BATCH else "fp32"
        with policy_autocast(self.policy, precision):
            loc, scale = self.policy.loc_scale(flat, [self.instruction] * flat.shape[0])
        return loc.float().reshape(*lead, -1), scale.float().reshape(*lead, -1)


def make_actor(policy: MotoPolicy, instruction: str, action_spec, precision: str = "fp32") -> ProbabilisticActor:
    net = TensorDictModule(MotoActorNet(policy, instruction, precision), in_keys=["pixels"],
                           out_keys=["loc", "scale"])
    return ProbabilisticActor(net, in_keys=["loc", "scale"], spec=action_spec, distribution_class=IndependentNormal,
                              return_log_prob=True, default_interaction_type="random")


def make_value(state_dim: int, hidden: int = 256) -> ValueOperator:
    return ValueOperator(MLP(in_features=state_dim, out_features=1, num_cells=[hidden, hidden],
                             activation_class=nn.Tanh), in_keys=["observation"])


class _StateAction(nn.Module):
    def __init__(self, state_dim: int, act_dim: int, hidden: int):
        super().__init__()
        self.mlp = MLP(in_features=state_dim + act_dim, out_features=1, num_cells=[hidden, hidden],
                       activation_class=nn.ReLU)

    def forward(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.mlp(torch.cat([state, action], dim=-1))


def make_qvalue(state_dim: int, act_dim: int, hidden: int = 256) -> ValueOperator:
    return ValueOperator(_StateAction(state_dim, act_dim, hidden), in_keys=["observation", "action"],
                         out_keys=["state_action_value"])
