"""Optimizer helpers shared by PPO and SAC."""
from __future__ import annotations

import torch
from torch import nn


def trainable(module: nn.Module) -> list[nn.Parameter]:
    return [p for p in module.parameters() if p.requires_grad]


def actor_optimizer(policy: nn.Module, lr: float, std_lr: float = 0.0) -> torch.optim.Adam:
    """Adam over the policy's trainable weights; its ``log_std`` (the actor's exploration noise) gets
    ``std_lr`` when that is > 0, the weights' ``lr`` otherwise."""
    std = getattr(policy, "log_std", None)
    if not std_lr or std is None or not std.requires_grad:
        return torch.optim.Adam(trainable(policy), lr=lr)
    rest = [p for p in trainable(policy) if p is not std]
    return torch.optim.Adam([{"params": rest, "lr": lr}, {"params": [std], "lr": std_lr}])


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


def imitation_optimizer(policy: nn.Module, cfg) -> dict[str, torch.optim.Adam]:
    """``{"imitation": Adam}`` over the policy's weights at ``cfg.imitation_lr`` when that is > 0, to
    add to an algorithm's optimizers (and so to its checkpoints); ``{}`` otherwise."""
    return {"imitation": actor_optimizer(policy, cfg.imitation_lr, cfg.std_lr)} if cfg.imitation_lr else {}


def step_with_imitation(terms: dict[str, torch.Tensor], imitation, policy: nn.Module, frames: int,
                        optimizers: dict[str, torch.optim.Optimizer], max_grad_norm: float) -> dict[str, float]:
    """One optimizer step on the RL loss ``terms`` plus the imitation term -> this step's metrics.

    With an ``"imitation"`` optimizer (:func:`imitation_optimizer`) the two take separate steps: the
    others step on ``terms``, then that one on the imitation term, computed after the first step.
    Adam's step does not grow or shrink with a loss term's weight, so only separate optimizers set
    how far each gradient moves the policy."""
    rest = [o for k, o in optimizers.items() if k != "imitation"]
    if "imitation" in optimizers:
        metrics = {k: v.item() for k, v in terms.items()}
        if terms:
            metrics["grad_norm"] = optimizer_step(rest, sum(terms.values()), max_grad_norm)
        il, il_metrics = imitation.loss(policy, frames)
        if il is not None:
            metrics.update(loss_imitation=il.item(), **il_metrics,
                           grad_norm_imitation=optimizer_step([optimizers["imitation"]], il, max_grad_norm))
        return metrics
    il, il_metrics = imitation.loss(policy, frames)
    if il is not None:
        terms = {**terms, "loss_imitation": il}
    gnorm = optimizer_step(rest, sum(terms.values()), max_grad_norm)
    return {**{k: v.item() for k, v in terms.items()}, **il_metrics, "grad_norm": gnorm}


class MeanMetrics:
    """Averages the metrics of the update steps of one batch, each over the steps that had it."""

    def __init__(self) -> None:
        self.sums: dict[str, float] = {}
        self.counts: dict[str, int] = {}

    def add(self, metrics: dict[str, float]) -> None:
        for k, v in metrics.items():
            self.sums[k] = self.sums.get(k, 0.0) + v
            self.counts[k] = self.counts.get(k, 0) + 1

    def means(self) -> dict[str, float]:
        return {k: v / self.counts[k] for k, v in self.sums.items()}
