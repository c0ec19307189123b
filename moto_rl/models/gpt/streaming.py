"""Teacher-forced motion log-probabilities fed one timestep at a time, for many streams at once.

``MotoGPT.log_prob`` scores a whole window in one pass. A reward that scores each new frame pair
as it arrives would redo that pass every time; :class:`MotionStreams` instead keeps a KV cache per
stream (a row: one env, with or without its instruction) and runs only the 9 new tokens of each
timestep (motion query + 8 motion tokens). Its numbers are those of ``log_prob`` over the stream's
window so far (tested to float tolerance).

Streams are independent: each sits at its own timestep, so a vector env whose sub-envs reset at
different times is still scored in one batched pass (the cache is written at per-row positions).
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import torch

from moto_rl.models.gpt.masks import MASK_VALUE

if TYPE_CHECKING:
    from moto_rl.models.gpt.modeling import MotoGPT


class RowKVCache:
    """Keys/values (n_layer, R, H, S, hd) of R streams, written at per-row positions.

    Set ``rows`` (k,) and ``positions`` (k, n) before a transformer pass over k rows of n new
    tokens; ``update`` writes them and returns all S keys/values of those rows (positions past a
    row's own are masked by the caller's causal mask).
    """

    def __init__(self, n_layer: int, rows: int, n_head: int, max_len: int, head_dim: int,
                 device: torch.device, dtype: torch.dtype) -> None:
        shape = (n_layer, rows, n_head, max_len, head_dim)
        self.k = torch.zeros(shape, device=device, dtype=dtype)
        self.v = torch.zeros(shape, device=device, dtype=dtype)
        self.rows = torch.zeros(0, dtype=torch.long, device=device)
        self.positions = torch.zeros(0, 0, dtype=torch.long, device=device)

    def update(self, layer: int, k: torch.Tensor, v: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        r, p = self.rows.unsqueeze(1), self.positions  # (k, 1), (k, n)
        self.k[layer][r, :, p] = k.transpose(1, 2)  # (k, n, H, hd)
        self.v[layer][r, :, p] = v.transpose(1, 2)
        return self.k[layer][self.rows], self.v[layer][self.rows]  # (k, H, S, hd)

    def advance(self, n: int) -> None:  # positions are per row, set by the caller
        pass


class MotionStreams:
    """Per-token log p of motion ids, one timestep per call, for ``R`` streams (rows).

    Each row has a fixed language condition (``lang_features`` (R, L, D_l), ``lang_mask`` (R, L)).
    ``start(rows, vision_features)`` begins a new window on those rows (the context frame's
    features (k, 1 + P, D)); ``push(rows, ids)`` scores the next timestep's ids (k, 8) of each
    row given its context and the ids pushed since its start, and returns (k, 8) log-probs.
    """

    def __init__(self, model: "MotoGPT", lang_features: torch.Tensor, lang_mask: torch.Tensor) -> None:
        cfg = model.config
        if not cfg.latent_motion_pred:
            raise ValueError("this Moto-GPT has no motion head (latent_motion_pred=False)")
        self.model, self.cfg = model, cfg
        n_rows, n_lang = lang_features.shape[:2]
        self.layout = model.layout(n_lang, cfg.sequence_length, include_actions=False)
        dev, dtype = model.device, model.embed_ln.weight.dtype
        self.lang = lang_features.to(dev, dtype)
        self.cache = RowKVCache(cfg.n_layer, n_rows, cfg.n_head, self.layout.length, cfg.head_dim, dev, dtype)
        # Key visibility of every row (official rules 1-3 with all timesteps visible): language
        # columns follow the padding mask, everything else is visible; as the additive bias.
        vis = torch.ones(n_rows, self.layout.length, device=dev)
        vis[:, :n_lang] = lang_mask.to(dev, torch.float32)
        self.bias = ((1.0 - vis) * MASK_VALUE).to(dtype).view(n_rows, 1, 1, -1)  # (R, 1, 1, S)
        self.steps = torch.full((n_rows,), -1, dtype=torch.long, device=dev)  # -1: not started
        self.keys = torch.arange(self.layout.length, device=dev)

    @property
    def n_rows(self) -> int:
        return self.lang.shape[0]

    def _run(self, rows: torch.Tensor, x: torch.Tensor, start: torch.Tensor) -> torch.Tensor:
        """New tokens x (k, n, C) of ``rows`` at absolute positions start[r] + 0..n-1 -> hidden (k, n, C)."""
        n = x.shape[1]
        pos = start.unsqueeze(1) + torch.arange(n, device=x.device)  # (k, n)
        self.cache.rows, self.cache.positions = rows, pos
        causal = (self.keys.view(1, 1, -1) <= pos.unsqueeze(-1)).unsqueeze(1)  # (k, 1, n, S)
        return self.model.transformer(x, self.bias[rows], causal, self.cache)

    @torch.no_grad()
    def start(self, rows: torch.Tensor, vision_features: torch.Tensor) -> None:
        rows = torch.as_tensor(rows, dtype=torch.long, device=self.lang.device)
        self.model.vision.check_features(vision_features, "vision_features")
        if vision_features.shape[0] != len(rows):
            raise ValueError(f"{len(rows)} rows but vision features for {vision_features.shape[0]}")
        prompt = self.model.prompt_tokens(vision_features.to(self.lang), self.lang[rows])
        self._run(rows, self.model.embed_ln(prompt), torch.zeros_like(rows))
        self.steps[rows] = 0

    @torch.no_grad()
    def push(self, rows: torch.Tensor, ids: torch.Tensor) -> torch.Tensor:
        rows = torch.as_tensor(rows, dtype=torch.long, device=self.lang.device)
        ids = self.model.check_ids(ids.unsqueeze(1), len(rows))[:, 0]  # (k, 8)
        t = self.steps[rows]
        if (t < 0).any():
            raise RuntimeError(f"rows {rows[t < 0].tolist()} were not started: call start() first")
        if (t >= self.cfg.sequence_length).any():
            raise RuntimeError(f"rows {rows[t >= self.cfg.sequence_length].tolist()} already hold "
                               f"sequence_length = {self.cfg.sequence_length} timesteps: start() a new window")
        # Timestep embeddings differ per row: embed the rows of each timestep together.
        tok = torch.empty(len(rows), self.layout.step_len, self.cfg.n_embd, dtype=self.lang.dtype,
                          device=self.lang.device)  # (k, 9, C)
        for step in t.unique().tolist():
            sel = t == step
            tok[sel] = self.model.step_tokens(ids[sel, None], 1, step, include_actions=False)[:, 0]
        start = self.layout.n_cond + t * self.layout.step_len
        h = self._run(rows, self.model.embed_ln(tok), start)
        logits = self.model.motion_head(h[:, :self.cfg.per_latent_motion_len])  # slot j predicts id j
        self.steps[rows] = t + 1
        return torch.log_softmax(logits.float(), dim=-1).gather(-1, ids.unsqueeze(-1)).squeeze(-1)
