"""Transformer pieces of the tokenizer: a pre-LN ViT block, the M-Former and the motion decoder.

Both transformers follow the HF ``ViTLayer`` arithmetic (pre-LN, separate q/k/v projections,
exact GELU, LayerNorm eps from the config), so official weights load by renaming keys only
(see ``official.py``).
"""
from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F


class SelfAttention(nn.Module):
    """Multi-head self-attention with separate q/k/v projections (HF ViT layout)."""

    def __init__(self, dim: int, num_heads: int, qkv_bias: bool, attn_dropout: float, dropout: float) -> None:
        super().__init__()
        self.num_heads = num_heads
        self.q = nn.Linear(dim, dim, bias=qkv_bias)
        self.k = nn.Linear(dim, dim, bias=qkv_bias)
        self.v = nn.Linear(dim, dim, bias=qkv_bias)
        self.proj = nn.Linear(dim, dim)
        self.attn_dropout = attn_dropout
        self.resid_dropout = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (B, T, C)
        b, t, c = x.shape
        h = self.num_heads

        def split(y: torch.Tensor) -> torch.Tensor:
            return y.view(b, t, h, c // h).transpose(1, 2)  # (B, h, T, C/h)

        q, k, v = split(self.q(x)), split(self.k(x)), split(self.v(x))
        y = F.scaled_dot_product_attention(q, k, v, dropout_p=self.attn_dropout if self.training else 0.0)
        y = y.transpose(1, 2).reshape(b, t, c)  # (B, T, C)
        return self.resid_dropout(self.proj(y))


class MLP(nn.Module):
    def __init__(self, dim: int, hidden: int, dropout: float) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.fc2 = nn.Linear(hidden, dim)
        self.dropout = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.dropout(self.fc2(F.gelu(self.fc1(x))))  # exact (erf) GELU


class ViTBlock(nn.Module):
    """Pre-LN block: ``x += attn(ln_1(x)); x += mlp(ln_2(x))``."""

    def __init__(self, dim: int, num_heads: int, intermediate: int, eps: float, qkv_bias: bool,
                 dropout: float, attn_dropout: float) -> None:
        super().__init__()
        self.ln_1 = nn.LayerNorm(dim, eps=eps)
        self.attn = SelfAttention(dim, num_heads, qkv_bias, attn_dropout, dropout)
        self.ln_2 = nn.LayerNorm(dim, eps=eps)
        self.mlp = MLP(dim, intermediate, dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (B, T, C)
        x = x + self.attn(self.ln_1(x))
        x = x + self.mlp(self.ln_2(x))
        return x


def _blocks(n: int, dim: int, heads: int, inter: int, cfg) -> nn.ModuleList:
    return nn.ModuleList([ViTBlock(dim, heads, inter, cfg.layer_norm_eps, cfg.qkv_bias, cfg.dropout,
                                   cfg.attention_dropout) for _ in range(n)])


class MFormer(nn.Module):
    """Motion former: ``[Q queries | proj(cond) | sep | proj(target)]`` -> ViT -> LayerNorm.

    ``forward`` returns the whole last hidden state (B, Q + 2N + 1, C); the motion queries are the
    first ``Q`` rows.
    """

    def __init__(self, cfg, feature_dim: int, frame_tokens: int) -> None:
        super().__init__()
        d, q, n = cfg.mformer_hidden_size, cfg.num_queries, frame_tokens
        self.num_queries, self.frame_tokens = q, n
        self.legacy_token_type = cfg.legacy_token_type
        self.queries = nn.Parameter(torch.zeros(1, q, d))
        self.sep_token = nn.Parameter(torch.zeros(1, 1, d))
        self.pos_emb = nn.Parameter(torch.zeros(1, q + 2 * n + 1, d))
        self.token_type_emb = nn.Parameter(torch.zeros(2, d))
        self.in_proj = nn.Linear(feature_dim, d)
        self.dropout = nn.Dropout(cfg.dropout)
        self.blocks = _blocks(cfg.mformer_num_layers, d, cfg.mformer_num_heads,
                              cfg.mformer_intermediate_size, cfg)
        self.ln_f = nn.LayerNorm(d, eps=cfg.layer_norm_eps)
        # non-legacy token types: queries and cond frame 0, sep and target frame 1
        types = torch.cat([torch.zeros(q + n, dtype=torch.long), torch.ones(1 + n, dtype=torch.long)])
        self.register_buffer("token_types", types, persistent=False)
        # Optional (moto_rl's CPU default): seed each query with a linear read-out of the whole
        # target grid, so the queries carry *where* things moved from step 0 (attention that starts
        # uniform averages location away).
        self.query_readout = None
        if getattr(cfg, "query_init", "learned") == "readout":
            r = cfg.readout_dim
            self.readout_proj = nn.Linear(d, r)
            self.query_readout = nn.Linear(n * r, q * d)

    def forward(self, cond: torch.Tensor, target: torch.Tensor) -> torch.Tensor:  # (B, N, Dv) x2
        b = cond.shape[0]
        target_t = self.in_proj(target)  # (B, N, C)
        queries = self.queries.expand(b, -1, -1)
        if self.query_readout is not None:
            flat = self.readout_proj(target_t).reshape(b, -1)  # (B, N * r)
            queries = queries + self.query_readout(flat).view(b, self.num_queries, -1)  # (B, Q, C)
        x = torch.cat([queries, self.in_proj(cond),
                       self.sep_token.expand(b, -1, -1), target_t], dim=1)  # (B, T, C)
        x = x + self.pos_emb
        if self.legacy_token_type:
            x = x + self.token_type_emb[0]  # official quirk: type 0 for every token
        else:
            x = x + self.token_type_emb[self.token_types]
        x = self.dropout(x)
        for block in self.blocks:
            x = block(x)
        return self.ln_f(x)  # (B, T, C)


class MotionDecoder(nn.Module):
    """ViT over the condition frame's patches, conditioned by the pooled motion tokens.

    ``patch_embed(cond) + query_pool(flatten(motion)) + pos_emb -> ViT -> LayerNorm -> 1x1 conv ->
    PixelShuffle``; predicts the target frame in normalised pixel space (no output activation).
    """

    def __init__(self, cfg) -> None:
        super().__init__()
        d, p, q = cfg.decoder_hidden_size, cfg.decoder_patch_size, cfg.num_queries
        self.grid, self.hidden = cfg.decoder_grid, d
        self.patch_embed = nn.Conv2d(3, d, kernel_size=p, stride=p)
        self.query_pool = nn.Linear(q * d, d)
        self.pos_emb = nn.Parameter(torch.zeros(1, cfg.decoder_num_patches, d))
        self.dropout = nn.Dropout(cfg.dropout)
        self.blocks = _blocks(cfg.decoder_num_layers, d, cfg.decoder_num_heads,
                              cfg.decoder_intermediate_size, cfg)
        self.ln_f = nn.LayerNorm(d, eps=cfg.layer_norm_eps)
        self.head = nn.Conv2d(d, p * p * 3, kernel_size=1)
        self.shuffle = nn.PixelShuffle(p)
        # Optional (CPU default): a per-patch motion map, so the tokens can say *where* the frame
        # changes through a path that is linear at init (the official pooled vector is the same
        # for every patch and must be decoded through attention first).
        self.spatial = None
        if getattr(cfg, "motion_injection", "pooled") == "spatial":
            r = cfg.spatial_dim
            self.spatial = nn.Linear(q * d, cfg.decoder_num_patches * r)
            self.spatial_proj = nn.Linear(r, d)
            self.spatial_dim = r

    def forward(self, cond_pixels: torch.Tensor, motion: torch.Tensor) -> torch.Tensor:
        # cond_pixels (B, 3, S, S) normalised; motion (B, Q, D) up-projected motion tokens
        b = cond_pixels.shape[0]
        x = self.patch_embed(cond_pixels).flatten(2).transpose(1, 2)  # (B, P, D) row-major
        flat = motion.reshape(b, 1, -1)  # query-major flatten (B, 1, Q*D)
        x = x + self.query_pool(flat)  # (B, 1, D) added to every patch
        if self.spatial is not None:
            x = x + self.spatial_proj(self.spatial(flat).view(b, -1, self.spatial_dim))  # (B, P, D)
        x = self.dropout(x + self.pos_emb)
        for block in self.blocks:
            x = block(x)
        x = self.ln_f(x)  # (B, P, D)
        x = x.transpose(1, 2).reshape(b, self.hidden, self.grid, self.grid)  # (B, D, g, g)
        return self.shuffle(self.head(x))  # (B, 3, S, S)
