"""Optimizer helpers shared by PPO and SAC."""
from __future__ import annotations

import torch
from torch import nn


def trainable(module: nn.Module) -> list[nn.Parameter]:
    return [p for p in module.parameters() if p.requires_grad]


def optimizer_step(optimizers: list[torch.optim.Optimizer], loss: torch.Tensor, max_grad_norm: float) -> float:
    """Backward ``loss``; clip each optimizer's gradients to ``max_grad_norm``; step them all.

    Returns the largest pre-clip gradient norm. A non-finite loss stops the run with a message
    instead of corrupting the weights.
    """
    if not torch.isfinite(loss):
        raise FloatingPointError(f"RL loss is {float(loss)}: lower the learning rates or check the reward")
    for opt in optimizers:
        opt.zero_grad(set_to_none=True)
    loss.backward()
    norms = []
    for opt in optimizers:
        params = [p for g in opt.param_groups for p in g["params"] if p.grad is not None]
        if params:
            norms.append(float(torch.nn.utils.clip_grad_norm_(params, max_grad_norm)))
    for opt in optimizers:
        opt.step()
    return max(norms) if norms else 0.0
