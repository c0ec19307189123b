"""Quantizers for the motion tokens: a VQ codebook (official) and FSQ (collapse-free option)."""
from __future__ import annotations

import logging
import math
from typing import NamedTuple

import torch
from torch import nn

from moto_rl.models.tokenizer.configuration import VQ_GRADIENTS

logger = logging.getLogger(__name__)


class QuantizerOutput(NamedTuple):
    z_q: torch.Tensor  # (B, Q, e_dim) straight-through quantized vectors
    ids: torch.Tensor  # (B, Q) long
    loss: torch.Tensor  # () VQ loss (0 for FSQ)
    distances: torch.Tensor | None  # (B, Q, n_e) squared distances (VQ only)


def rotate_to(z: torch.Tensor, q: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """The rotation trick (Fifty et al. 2024): returns ``q`` in the forward pass, but as ``s R z``
    with the rotation ``R`` (taking ``z``'s direction to ``q``'s) and the scale ``s = |q| / |z|``
    held constant, so the gradient reaching ``z`` is the decoder's gradient rotated and scaled
    the same way instead of copied unchanged (straight-through). Works on the last dimension.
    """
    z_norm = z.norm(dim=-1, keepdim=True).clamp_min(eps)
    q_norm = q.norm(dim=-1, keepdim=True).clamp_min(eps)
    z_hat, q_hat = (z / z_norm).detach(), (q / q_norm).detach()
    r = z_hat + q_hat
    r = (r / r.norm(dim=-1, keepdim=True).clamp_min(eps)).detach()
    rotated = z - 2 * (z * r).sum(-1, keepdim=True) * r + 2 * (z * z_hat).sum(-1, keepdim=True) * q_hat
    return rotated * (q_norm / z_norm).detach()


class VectorQuantizer(nn.Module):
    """Codebook of ``n_e`` x ``e_dim`` vectors, Euclidean argmin, straight-through gradients.

    The distance is the expanded form ``|z|^2 + |e|^2 - 2 z.e`` (as the official legacy VQ does, not
    ``cdist``). ``usage`` counts how often each code was picked in training since the last
    :meth:`restart_dead_codes`. ``gradient``: how the decoder's gradient reaches the encoder,
    ``"ste"`` (straight-through, official) or ``"rotation"`` (:func:`rotate_to`).
    """

    def __init__(self, n_e: int, e_dim: int, beta: float, legacy_loss: bool = True,
                 gradient: str = "ste") -> None:
        super().__init__()
        if gradient not in VQ_GRADIENTS:
            raise ValueError(f"unknown VQ gradient {gradient!r}; allowed: {list(VQ_GRADIENTS)}")
        self.n_e, self.e_dim, self.beta, self.legacy_loss = n_e, e_dim, beta, legacy_loss
        self.gradient = gradient
        self.embedding = nn.Embedding(n_e, e_dim)
        nn.init.uniform_(self.embedding.weight, -1.0 / n_e, 1.0 / n_e)
        self.register_buffer("usage", torch.zeros(n_e))
        # While ``bypass`` is on (VQ warm-up), the decoder gets the continuous ``z``; the ids are
        # still the nearest codes. Set by the trainer from the step, so it is never saved.
        self.bypass = False

    def distances(self, z: torch.Tensor) -> torch.Tensor:  # (N, e_dim) -> (N, n_e)
        e = self.embedding.weight
        return z.pow(2).sum(dim=1, keepdim=True) + e.pow(2).sum(dim=1) - 2 * (z @ e.t())

    def forward(self, z: torch.Tensor) -> QuantizerOutput:  # (B, Q, e_dim)
        b, q, _ = z.shape
        flat = z.reshape(-1, self.e_dim)  # (B*Q, e_dim)
        d = self.distances(flat)  # (B*Q, n_e)
        ids = d.argmin(dim=1)  # (B*Q,)
        z_q = self.embedding(ids).view_as(z)
        commit = torch.mean((z_q.detach() - z) ** 2)  # moves the encoder
        codebook = torch.mean((z_q - z.detach()) ** 2)  # moves the codes
        if self.legacy_loss:  # official: beta on the codebook term
            loss = commit + self.beta * codebook
        else:  # standard VQ-VAE weighting
            loss = codebook + self.beta * commit
        if self.bypass:
            return QuantizerOutput(z, ids.view(b, q), z.new_zeros(()), d.view(b, q, self.n_e))
        if self.training and torch.is_grad_enabled():
            with torch.no_grad():
                self.usage += torch.bincount(ids, minlength=self.n_e).to(self.usage.dtype)
        z_q = rotate_to(z, z_q) if self.gradient == "rotation" else z + (z_q - z).detach()
        return QuantizerOutput(z_q, ids.view(b, q), loss, d.view(b, q, self.n_e))

    def lookup(self, ids: torch.Tensor) -> torch.Tensor:  # (B, Q) -> (B, Q, e_dim)
        return self.embedding(ids)

    @torch.no_grad()
    def init_kmeans(self, z: torch.Tensor, iters: int = 20, generator: torch.Generator | None = None) -> None:
        """Set the codebook to k-means centroids of ``z`` (N, e_dim) (k-means++-free: random init
        from the samples, then Lloyd iterations; empty clusters take a random sample)."""
        flat = z.detach().reshape(-1, self.e_dim).to(self.embedding.weight.dtype)
        if flat.shape[0] < self.n_e:
            raise ValueError(f"k-means init needs at least {self.n_e} vectors, got {flat.shape[0]}")
        pick = torch.randperm(flat.shape[0], generator=generator)[: self.n_e]
        c = flat[pick].clone()
        for _ in range(iters):
            assign = (flat.pow(2).sum(1, keepdim=True) + c.pow(2).sum(1) - 2 * flat @ c.t()).argmin(1)
            sums = torch.zeros_like(c).index_add_(0, assign, flat)
            counts = torch.bincount(assign, minlength=self.n_e).to(flat.dtype)
            empty = counts == 0
            c = torch.where(empty.unsqueeze(1), flat[torch.randint(0, flat.shape[0], (self.n_e,), generator=generator)],
                            sums / counts.clamp_min(1).unsqueeze(1))
        self.embedding.weight.copy_(c)
        self.usage.zero_()
        logger.info("codebook initialised by k-means on %d vectors", flat.shape[0])

    @torch.no_grad()
    def restart_dead_codes(self, z: torch.Tensor, threshold: float,
                           generator: torch.Generator | None = None) -> int:
        """Replace codes used fewer than ``threshold`` times by random rows of ``z`` (B, Q, e_dim).

        A little noise (1% of z's std) separates codes drawn from the same row. The counters are
        reset afterwards. Returns how many codes were restarted.
        """
        dead = (self.usage < threshold).nonzero().flatten()
        n = int(dead.numel())
        if n:
            flat = z.detach().reshape(-1, self.e_dim).to(self.embedding.weight.dtype)
            device = generator.device if generator is not None else flat.device
            pick = torch.randint(0, flat.shape[0], (n,), generator=generator, device=device)
            noise = torch.randn(n, self.e_dim, generator=generator, device=device)
            new = flat[pick.to(flat.device)] + 0.01 * flat.std() * noise.to(flat.device, flat.dtype)
            weight = self.embedding.weight
            weight[dead.to(weight.device)] = new.to(weight.device, weight.dtype)
            logger.info("restarted %d dead codes of %d", n, self.n_e)
        self.usage.zero_()
        return n


class FSQ(nn.Module):
    """Finite scalar quantisation (Mentzer et al. 2023): ``e_dim -> len(levels)``, bound each
    channel with tanh, round (straight-through), project back. ``prod(levels)`` codes; no codebook
    to collapse and no auxiliary loss.
    """

    def __init__(self, levels: tuple[int, ...], e_dim: int, eps: float = 1e-3) -> None:
        super().__init__()
        self.n_e = math.prod(levels)
        lv = torch.tensor(levels, dtype=torch.float32)
        basis = torch.cumprod(torch.tensor((1,) + tuple(levels[:-1]), dtype=torch.float32), dim=0)
        half_l = (lv - 1) * (1 + eps) / 2
        offset = torch.where(lv % 2 == 0, 0.5, 0.0)
        for name, value in (("levels", lv), ("basis", basis), ("half_l", half_l), ("offset", offset),
                            ("shift", torch.atanh(offset / half_l)), ("half_width", torch.floor(lv / 2))):
            self.register_buffer(name, value, persistent=False)
        self.proj_in = nn.Linear(e_dim, len(levels))
        self.proj_out = nn.Linear(len(levels), e_dim)

    def forward(self, z: torch.Tensor) -> QuantizerOutput:  # (B, Q, e_dim)
        h = self.proj_in(z)  # (B, Q, d)
        bounded = torch.tanh(h + self.shift) * self.half_l - self.offset
        rounded = bounded + (bounded.round() - bounded).detach()  # straight-through round
        codes = rounded / self.half_width  # (B, Q, d) in [-1, 1]
        ids = ((rounded.detach() + self.half_width) * self.basis).sum(dim=-1).round().long()  # (B, Q)
        return QuantizerOutput(self.proj_out(codes), ids, z.new_zeros(()), None)

    def lookup(self, ids: torch.Tensor) -> torch.Tensor:  # (B, Q) -> (B, Q, e_dim)
        digits = torch.div(ids.unsqueeze(-1), self.basis.long(), rounding_mode="floor") % self.levels.long()
        codes = (digits.to(self.half_width.dtype) - self.half_width) / self.half_width
        return self.proj_out(codes.to(self.proj_out.weight.dtype))
