"""Token layout and attention masks of Moto-GPT, as the official code builds them.

The visibility matrix ``vis`` (B, 1, N, N) holds 0/1 floats (row = query, column = key) and is
*not* causal; causality is applied separately inside attention. Attention then follows GPT-2:
``w = where(causal, q.k / sqrt(d), -1e4) + (1 - vis) * -1e4`` before the softmax. Both masks are
finite (-1e4), not -inf, exactly as in the official code.

Rules (official ``MotoGPT.forward`` with both motion and action prediction on):

1. condition rows (lang, patches, obs) see condition columns only; language columns follow the
   language padding mask, patch and obs columns are always visible;
2. every non-condition row sees the condition columns under the same padding rule;
3. motion columns (query + motion tokens) of timestep t' have the value ``latent_mask[b, t']``
   (future steps are removed by the causal mask, not here);
4. action-query columns are 0 for every row: no token ever attends to an action query;
5. action-query rows see the motion columns of timestep t' only if additionally
   ``mask_action_to_motion[b, t']`` is False (one Bernoulli draw per (sample, timestep)).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

MASK_VALUE = -1e4  # GPT-2's finite "minus infinity"


@dataclass(frozen=True)
class TokenLayout:
    """Where every token sits in the flattened sequence.

    ``[lang (n_lang) | patches (n_patch) | obs (1)]`` then ``steps`` times
    ``[motion query + motion tokens (motion_slots) | action queries (action_slots)]``.
    """

    n_lang: int
    n_patch: int
    steps: int
    motion_slots: int  # 1 + per_latent_motion_len, or 0 without motion prediction
    action_slots: int  # chunk_size, or 0 when action queries are left out

    @property
    def n_cond(self) -> int:
        return self.n_lang + self.n_patch + 1

    @property
    def obs_index(self) -> int:
        return self.n_lang + self.n_patch

    @property
    def step_len(self) -> int:
        return self.motion_slots + self.action_slots

    @property
    def length(self) -> int:
        return self.n_cond + self.steps * self.step_len

    def step_start(self, t: int) -> int:
        return self.n_cond + t * self.step_len

    def motion_index(self, t: int, slot: int) -> int:
        """Index of slot ``slot`` of timestep ``t``: 0 = query, k = motion token k - 1."""
        return self.step_start(t) + slot

    def action_index(self, t: int, k: int) -> int:
        return self.step_start(t) + self.motion_slots + k


def causal_mask(n_query: int, n_key: int, offset: int = 0, device: torch.device | None = None) -> torch.Tensor:
    """Bool (n_query, n_key): query i (at absolute position offset + i) may see key j <= offset + i."""
    rows = torch.arange(n_query, device=device).unsqueeze(1) + offset
    cols = torch.arange(n_key, device=device).unsqueeze(0)
    return cols <= rows


def sample_action_motion_mask(batch_size: int, steps: int, probability: float,
                              generator: torch.Generator | None = None,
                              device: torch.device | str | None = None) -> torch.Tensor:
    """Bool (B, T): True where the action queries may NOT read that timestep's motion tokens.

    One Bernoulli(probability) draw per (sample, timestep). Probability 0 gives all False and 1
    all True, deterministically (the official code draws ``bernoulli(1 - p)`` "keep" flags).
    """
    if not 0.0 <= probability <= 1.0:
        raise ValueError(f"mask probability must be in [0, 1], got {probability}")
    if probability == 0.0:
        return torch.zeros(batch_size, steps, dtype=torch.bool, device=device)
    if probability == 1.0:
        return torch.ones(batch_size, steps, dtype=torch.bool, device=device)
    gen_device = generator.device if generator is not None else device
    u = torch.rand(batch_size, steps, generator=generator, device=gen_device)
    return (u < probability).to(device)


def build_attention_mask(lang_mask: torch.Tensor, latent_mask: torch.Tensor,
                         mask_action_to_motion: torch.Tensor | None, layout: TokenLayout) -> torch.Tensor:
    """Official 0/1 visibility matrix (B, 1, N, N), float32, not causal (see the module docstring).

    Args:
        lang_mask: (B, L) 1 on real language tokens, 0 on padding.
        latent_mask: (B, T) 1 where a timestep's motion tokens may be attended to.
        mask_action_to_motion: (B, T) bool, True where the action queries may not read that
            timestep's motion tokens; ``None`` means all False.
        layout: the token layout (``layout.n_lang == L``, ``layout.steps == T``).
    """
    b, n_lang = lang_mask.shape
    t = layout.steps
    if n_lang != layout.n_lang or tuple(latent_mask.shape) != (b, t):
        raise ValueError(f"mask shapes lang {tuple(lang_mask.shape)} latent {tuple(latent_mask.shape)} "
                         f"do not fit the layout (L={layout.n_lang}, T={t}, B={b})")
    device = lang_mask.device
    latent = latent_mask.to(device=device, dtype=torch.float32)
    n_cond, ms, acts = layout.n_cond, layout.motion_slots, layout.action_slots

    # Columns as seen by every row outside the condition block.
    cond_cols = torch.ones(b, n_cond, device=device)  # (B, n_cond)
    cond_cols[:, :n_lang] = lang_mask.to(device=device, dtype=torch.float32)
    step_cols = torch.zeros(b, t, layout.step_len, device=device)  # (B, T, S): action slots stay 0
    step_cols[:, :, :ms] = latent.unsqueeze(-1)
    n = layout.length
    vis = torch.zeros(b, n, n, device=device)  # (B, N, N)
    vis[:, :n_cond, :n_cond] = cond_cols.unsqueeze(1)  # rule 1
    vis[:, n_cond:, :n_cond] = cond_cols.unsqueeze(1)  # rule 2
    vis[:, n_cond:, n_cond:] = step_cols.reshape(b, 1, t * layout.step_len)  # rules 3 and 4

    if acts and ms and mask_action_to_motion is not None:  # rule 5
        if tuple(mask_action_to_motion.shape) != (b, t):
            raise ValueError(f"mask_action_to_motion must be (B, T) = {(b, t)}, got "
                             f"{tuple(mask_action_to_motion.shape)}")
        keep = latent * (~mask_action_to_motion.to(device=device, dtype=torch.bool)).float()  # (B, T')
        block = vis[:, n_cond:, n_cond:].view(b, t, layout.step_len, t, layout.step_len)
        # action rows (any t, slots ms:) x motion columns (t', slots :ms) <- keep[b, t']
        block[:, :, ms:, :, :ms] = keep.view(b, 1, 1, t, 1)
    return vis.unsqueeze(1)  # (B, 1, N, N)


def additive_mask(vis: torch.Tensor) -> torch.Tensor:
    """0/1 visibility -> the additive bias GPT-2 adds to the attention scores: ``(1 - vis) * -1e4``."""
    return (1.0 - vis) * MASK_VALUE
