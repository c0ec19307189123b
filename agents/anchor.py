"""The KL anchor PPO and SAC share: ``coeff * KL(policy || start policy)`` on an update's own frames.

A frozen copy of the actor's network as RL began gives the reference action distribution (the
start policy, also on a resume: the copy is taken before a checkpoint's weights are loaded). It is
the usual guard of RL fine-tuning against a learned reward (as in RLHF), and it holds the policy
where the demos are not: on the states RL visits.
"""
from __future__ import annotations

import copy

import torch
from torch.distributions import Independent, Normal, kl_divergence

REF_CHUNK = 100  # frames per pass of the frozen reference


class StartPolicyAnchor:
    def __init__(self, actor, coeff: float):
        if coeff <= 0:
            raise ValueError(f"the KL anchor's coefficient must be > 0, got {coeff}")
        self.coeff = coeff
        self.reference = copy.deepcopy(actor.module[0].module).eval().requires_grad_(False)

    @torch.no_grad()
    def reference_loc_scale(self, pixels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The start policy's (loc, scale) on ``pixels`` (N, H, W, 3), in chunks of ``REF_CHUNK``."""
        out = [self.reference(pixels[i:i + REF_CHUNK]) for i in range(0, pixels.shape[0], REF_CHUNK)]
        return torch.cat([o[0] for o in out]), torch.cat([o[1] for o in out])

    def loss(self, loc: torch.Tensor, scale: torch.Tensor, ref_loc: torch.Tensor,
             ref_scale: torch.Tensor) -> torch.Tensor:
        """``coeff`` x the mean over frames of KL(N(loc, scale) || N(ref_loc, ref_scale)), summed over
        action dims."""
        current = Independent(Normal(loc, scale), 1)
        return self.coeff * kl_divergence(current, Independent(Normal(ref_loc, ref_scale), 1)).mean()


def start_policy_anchor(actor, coeff: float) -> StartPolicyAnchor | None:
    """The anchor for ``ref_kl_coeff`` ``coeff``, None when it is 0 (off). Build it before a resume
    loads a checkpoint's weights, so that its reference is the start policy in every run."""
    return StartPolicyAnchor(actor, coeff) if coeff > 0 else None
