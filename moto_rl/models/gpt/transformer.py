"""GPT-2 style pre-LN causal transformer with a hand-written KV cache.

The attention math matches GPT-2 (and therefore the official Moto-GPT) operation for operation:
``w = q @ k^T / sqrt(head_dim)``, ``w = where(causal, w, -1e4)``, ``w = w + bias`` with the
additive visibility bias ``(1 - vis) * -1e4``, softmax, dropout, ``w @ v``. There are no
positional embeddings: order comes only from the causal mask.
"""
from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from moto_rl.models.gpt.masks import MASK_VALUE


class KVCache:
    """Pre-allocated keys and values of every layer, for incremental decoding.

    ``update(layer, k, v)`` writes the new keys/values at the current length and returns all of
    them so far; ``advance(n)`` moves the length on once every layer has been updated.
    """

    def __init__(self, n_layer: int, batch_size: int, n_head: int, max_len: int, head_dim: int,
                 device: torch.device, dtype: torch.dtype) -> None:
        shape = (n_layer, batch_size, n_head, max_len, head_dim)
        self.k = torch.zeros(shape, device=device, dtype=dtype)
        self.v = torch.zeros(shape, device=device, dtype=dtype)
        self.max_len = max_len
        self.length = 0

    def update(self, layer: int, k: torch.Tensor, v: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        end = self.length + k.shape[2]
        if end > self.max_len:
            raise ValueError(f"KV cache holds {self.max_len} positions; cannot grow to {end}")
        self.k[layer, :, :, self.length:end] = k
        self.v[layer, :, :, self.length:end] = v
        return self.k[layer, :, :, :end], self.v[layer, :, :, :end]  # (B, H, S, hd) each

    def advance(self, n: int) -> None:
        self.length += n


class CausalSelfAttention(nn.Module):
    def __init__(self, n_embd: int, n_head: int, dropout: float) -> None:
        super().__init__()
        self.n_head = n_head
        self.head_dim = n_embd // n_head
        self.c_attn = nn.Linear(n_embd, 3 * n_embd)  # q, k, v for all heads
        self.c_proj = nn.Linear(n_embd, n_embd)
        self.attn_dropout = nn.Dropout(dropout)
        self.resid_dropout = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor, bias: torch.Tensor, causal: torch.Tensor,
                cache: KVCache | None = None, layer: int = 0) -> torch.Tensor:
        b, n, c = x.shape  # (B, N, C): N new positions
        q, k, v = self.c_attn(x).split(c, dim=2)
        q = q.view(b, n, self.n_head, self.head_dim).transpose(1, 2)  # (B, H, N, hd)
        k = k.view(b, n, self.n_head, self.head_dim).transpose(1, 2)
        v = v.view(b, n, self.n_head, self.head_dim).transpose(1, 2)
        if cache is not None:
            k, v = cache.update(layer, k, v)  # (B, H, S, hd), S = cached + N
        w = torch.matmul(q, k.transpose(-2, -1)) / (float(self.head_dim) ** 0.5)  # (B, H, N, S)
        w = w.masked_fill(~causal, MASK_VALUE)  # causal: (N, S) bool
        w = w + bias  # (B, 1, N, S) additive visibility bias
        w = self.attn_dropout(F.softmax(w, dim=-1))
        y = torch.matmul(w, v)  # (B, H, N, hd)
        y = y.transpose(1, 2).contiguous().view(b, n, c)
        return self.resid_dropout(self.c_proj(y))


class MLP(nn.Module):
    def __init__(self, n_embd: int, dropout: float, activation: str) -> None:
        super().__init__()
        self.c_fc = nn.Linear(n_embd, 4 * n_embd)
        self.act = nn.ReLU() if activation == "relu" else nn.GELU()
        self.c_proj = nn.Linear(4 * n_embd, n_embd)
        self.dropout = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.dropout(self.c_proj(self.act(self.c_fc(x))))


class Block(nn.Module):
    """Pre-LN block: ``x += attn(ln_1(x)); x += mlp(ln_2(x))``."""

    def __init__(self, n_embd: int, n_head: int, dropout: float, activation: str, eps: float) -> None:
        super().__init__()
        self.ln_1 = nn.LayerNorm(n_embd, eps=eps)
        self.attn = CausalSelfAttention(n_embd, n_head, dropout)
        self.ln_2 = nn.LayerNorm(n_embd, eps=eps)
        self.mlp = MLP(n_embd, dropout, activation)

    def forward(self, x: torch.Tensor, bias: torch.Tensor, causal: torch.Tensor,
                cache: KVCache | None = None, layer: int = 0) -> torch.Tensor:
        x = x + self.attn(self.ln_1(x), bias, causal, cache, layer)
        return x + self.mlp(self.ln_2(x))


class Transformer(nn.Module):
    """Stack of blocks plus the final LayerNorm; takes already embedded inputs (B, N, C)."""

    def __init__(self, n_layer: int, n_embd: int, n_head: int, dropout: float, activation: str,
                 eps: float) -> None:
        super().__init__()
        self.drop = nn.Dropout(dropout)
        self.h = nn.ModuleList([Block(n_embd, n_head, dropout, activation, eps) for _ in range(n_layer)])
        self.ln_f = nn.LayerNorm(n_embd, eps=eps)

    def forward(self, x: torch.Tensor, bias: torch.Tensor, causal: torch.Tensor,
                cache: KVCache | None = None) -> torch.Tensor:
        """x (B, N, C) new positions; bias (B, 1, N, S); causal (N, S) bool -> (B, N, C).

        With ``cache`` the N positions are appended after the cached ones (S = cached + N).
        """
        x = self.drop(x)
        for i, block in enumerate(self.h):
            x = block(x, bias, causal, cache, i)
        if cache is not None:
            cache.advance(x.shape[1])
        return self.ln_f(x)
