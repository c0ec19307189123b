"""Autoregressive motion-token generation for Moto-GPT, token by token, with or without a KV cache.

Unlike the official parallel greedy decode, every token here is predicted from a prefix that holds
only the prompt and the tokens generated so far. The action queries are left out: no token may
attend to them, so they cannot change the motion tokens.

With ``use_cache=True`` each new token runs through the transformer once against cached keys and
values; with ``use_cache=False`` the whole prefix is recomputed for every token. Both read the
same embeddings and masks, so greedy decoding gives identical ids, and sampling with equally
seeded generators draws the same ids.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from torch.nn import functional as F

from moto_rl.models.gpt.masks import additive_mask, build_attention_mask, causal_mask
from moto_rl.models.gpt.transformer import KVCache

if TYPE_CHECKING:
    from moto_rl.models.gpt.modeling import MotoGPT


def filter_logits(logits: torch.Tensor, top_k: int | None = None, top_p: float | None = None) -> torch.Tensor:
    """Top-k then nucleus (top-p) filtering of (..., V) logits; removed entries become -inf.

    Top-p keeps the smallest set of most likely tokens whose probability reaches ``top_p`` (the
    most likely token is always kept).
    """
    if top_k is not None and top_k > 0 and top_k < logits.shape[-1]:
        kth = torch.topk(logits, top_k, dim=-1).values[..., -1:]  # (..., 1)
        logits = logits.masked_fill(logits < kth, float("-inf"))
    if top_p is not None and top_p < 1.0:
        sorted_logits, order = torch.sort(logits, dim=-1, descending=True)
        cum = torch.cumsum(F.softmax(sorted_logits, dim=-1), dim=-1)
        remove_sorted = cum > top_p
        remove_sorted[..., 1:] = remove_sorted[..., :-1].clone()  # keep the token that crosses top_p
        remove_sorted[..., 0] = False
        remove = remove_sorted.scatter(-1, order, remove_sorted)
        logits = logits.masked_fill(remove, float("-inf"))
    return logits


def sample_next(logits: torch.Tensor, temperature: float = 1.0, top_k: int | None = None,
                top_p: float | None = None, greedy: bool = False,
                generator: torch.Generator | None = None) -> torch.Tensor:
    """(B, V) logits -> (B,) token ids: argmax if ``greedy``, else a draw after temperature/filters."""
    if greedy:
        return logits.argmax(dim=-1)
    probs = F.softmax(filter_logits(logits.float() / temperature, top_k, top_p), dim=-1)
    return torch.multinomial(probs, 1, generator=generator).squeeze(-1)


def _check_sampling_args(steps: int, max_steps: int, temperature: float, top_k: int | None,
                         top_p: float | None) -> None:
    if not isinstance(steps, int) or not 1 <= steps <= max_steps:
        raise ValueError(f"steps must be an int in [1, sequence_length = {max_steps}], got {steps!r}")
    if not temperature > 0:
        raise ValueError(f"temperature must be > 0, got {temperature}")
    if top_k is not None and (not isinstance(top_k, int) or top_k < 0):
        raise ValueError(f"top_k must be None or an int >= 0, got {top_k!r}")
    if top_p is not None and not 0.0 < top_p <= 1.0:
        raise ValueError(f"top_p must be None or in (0, 1], got {top_p}")


@torch.no_grad()
def generate_motion(model: "MotoGPT", vision_features: torch.Tensor, lang_features: torch.Tensor,
                    lang_mask: torch.Tensor, *, steps: int, temperature: float = 1.0,
                    top_k: int | None = None, top_p: float | None = None, greedy: bool = False,
                    use_cache: bool = True, generator: torch.Generator | None = None) -> torch.Tensor:
    """Generate motion ids (B, steps, 8) given encoded prompt inputs (see ``MotoGPT.generate``)."""
    cfg = model.config
    if not cfg.latent_motion_pred:
        raise ValueError("this Moto-GPT has no motion head (latent_motion_pred=False)")
    _check_sampling_args(steps, cfg.sequence_length, temperature, top_k, top_p)
    b, n_lang = lang_features.shape[:2]
    dev = vision_features.device
    per = cfg.per_latent_motion_len
    layout = model.layout(n_lang, steps, include_actions=False)
    ones = torch.ones(b, steps, device=dev)
    bias = additive_mask(build_attention_mask(lang_mask, ones, None, layout))  # (B, 1, N, N)

    ids = torch.zeros(b, steps, per, dtype=torch.long, device=dev)
    # The whole embedded sequence; motion slots are filled in as their ids are drawn.
    prompt = model.prompt_tokens(vision_features, lang_features)  # (B, n_cond, C)
    step = model.step_tokens(ids, steps, 0, include_actions=False)  # (B, T, S, C)
    x = model.embed_ln(torch.cat([prompt, step.reshape(b, -1, cfg.n_embd)], dim=1))  # (B, N, C)

    cache = KVCache(cfg.n_layer, b, cfg.n_head, layout.length, cfg.head_dim, dev, x.dtype) if use_cache else None
    fed = 0  # positions already in the cache
    for t in range(steps):
        for j in range(per):
            pos = layout.motion_index(t, j)  # this slot's output predicts ids[:, t, j]
            if cache is not None:
                causal = causal_mask(pos + 1 - fed, pos + 1, offset=fed, device=dev)
                h = model.transformer(x[:, fed:pos + 1], bias[:, :, fed:pos + 1, :pos + 1], causal, cache)
                fed = pos + 1
            else:
                causal = causal_mask(pos + 1, pos + 1, device=dev)
                h = model.transformer(x[:, :pos + 1], bias[:, :, :pos + 1, :pos + 1], causal)
            logits = model.motion_head(h[:, -1])  # (B, V)
            ids[:, t, j] = sample_next(logits, temperature, top_k, top_p, greedy, generator)
            # Embed the new token into its slot (j + 1) exactly as the teacher-forced path does.
            tok = model.step_tokens(ids[:, t:t + 1], 1, t, include_actions=False)  # (B, 1, S, C)
            x[:, layout.motion_index(t, j + 1)] = model.embed_ln(tok[:, 0, j + 1])
    return ids
