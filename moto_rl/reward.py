"""Moto's likelihood of the motion just made, as a reward: the batched scorer behind ``MotoReward``.

For each env the wrapper keeps the key frames seen every ``dt`` env steps since ``reset()``. When
key frame ``K_n`` arrives, the pair ``(K_{n-1}, K_n)`` is tokenised into 8 motion tokens and
Moto-GPT scores them in a sliding context window of at most ``W`` pairs (``W`` = the GPT's
``sequence_length``): conditioned on the instruction and the context frame ``K_{n-m}``
(``m = min(n, W)``) and teacher-forced on the ``m - 1`` pairs before it,

* ``mode="conditional"``: ``raw_n = mean_j log p(token_j of pair n | context)``;
* ``mode="joint"``: ``raw_n = mean over all 8m tokens of the window``.

With ``score="contrast"`` (the default prior's reward score) the same is computed without
instruction and ``raw_n = c + w (c - u)``; ``score="pmi"`` gives ``c - u``. All sub-envs are scored in one batched forward pass.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import torch

from moto_rl.prior import MotoPrior
from moto_rl.ranking import combine_scores

logger = logging.getLogger(__name__)
MODES = ("conditional", "joint")
REWARD_SCORES = ("conditional", "contrast", "pmi")


@dataclass
class RunningStats:
    """Welford running mean / variance of the raw log-likelihoods."""

    count: float = 0.0
    mean: float = 0.0
    m2: float = 0.0

    def update(self, x: np.ndarray) -> None:
        for v in np.asarray(x, dtype=np.float64).ravel():
            self.count += 1
            d = v - self.mean
            self.mean += d / self.count
            self.m2 += d * (v - self.mean)

    @property
    def std(self) -> float:
        return float(np.sqrt(self.m2 / self.count)) if self.count > 1 else 1.0


class MotionScorer:
    """Scores the newest frame pair of many envs at once (see the module docstring)."""

    def __init__(self, prior: MotoPrior, mode: str = "conditional", score: str | None = None,
                 window: int | None = None):
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}; allowed: {list(MODES)}")
        score = score or prior.info.reward_score
        if score not in REWARD_SCORES:
            raise ValueError(f"unknown score {score!r}; allowed: {list(REWARD_SCORES)}")
        window = window or prior.steps
        if not 1 <= window <= prior.steps:
            raise ValueError(f"window must be in [1, {prior.steps}] (the GPT's sequence_length), got {window}")
        self.prior, self.mode, self.score_kind, self.window = prior, mode, score, window

    @torch.no_grad()
    def tokenize_pairs(self, frames_a: np.ndarray, frames_b: np.ndarray) -> torch.Tensor:
        return self.prior.tokenizer.tokenize(frames_a, frames_b)  # (B, 8)

    @torch.no_grad()
    def score(self, context_frames: np.ndarray, ids: list[torch.Tensor], instructions: list[str]) -> np.ndarray:
        """``context_frames`` (B, H, W, 3); ``ids[b]`` (m_b, 8) the pairs of env b's window, the
        newest last (1 <= m_b <= window). Returns raw log-likelihoods (B,)."""
        b = len(ids)
        W = max(len(x) for x in ids)  # causal: padding past the longest window changes nothing, skip it
        if W > self.window:
            raise ValueError(f"a window holds {W} pairs; this scorer takes at most {self.window}")
        pad = torch.zeros((b, W, ids[0].shape[-1]), dtype=torch.long, device=self.prior.device)
        mask = torch.zeros((b, W), device=self.prior.device)
        lengths = torch.tensor([len(x) for x in ids], device=self.prior.device)
        for i, x in enumerate(ids):
            pad[i, :len(x)] = x
            mask[i, :len(x)] = 1
        if self.score_kind == "conditional":
            return self._reduce(self.prior.token_log_probs(context_frames, pad, instructions, mask), mask, lengths)
        # one forward pass over [with instruction; without]; the context frames are encoded once
        gpt = self.prior.gpt
        if gpt.vision.takes_pixels:
            from moto_rl.models.vision import preprocess_frames

            vc = gpt.config.vision
            feats = gpt.vision(preprocess_frames(context_frames, vc.image_size, vc.norm, device=self.prior.device))
            both = gpt.log_prob(vision_features=feats.repeat(2, 1, 1), instructions=list(instructions) + [""] * b,
                                latent_motion_ids=pad.repeat(2, 1, 1), latent_mask=mask.repeat(2, 1))
        else:
            both = self.prior.token_log_probs(np.concatenate([context_frames, context_frames]), pad.repeat(2, 1, 1),
                                              list(instructions) + [""] * b, mask.repeat(2, 1))
        cond = self._reduce(both[:b], mask, lengths)
        uncond = self._reduce(both[b:], mask, lengths)
        return combine_scores(cond, uncond, self.score_kind, self.prior.info.contrast_weight)

    def _reduce(self, lp: torch.Tensor, mask: torch.Tensor, lengths: torch.Tensor) -> np.ndarray:
        # lp (B, W, 8)
        if self.mode == "conditional":
            last = lp[torch.arange(lp.shape[0]), lengths - 1]  # (B, 8)
            return last.mean(-1).cpu().numpy().astype(np.float64)
        per_step = lp.mean(-1) * mask
        return (per_step.sum(-1) / mask.sum(-1)).cpu().numpy().astype(np.float64)

    def compute_reward(self, batch: dict) -> torch.Tensor:
        """LeRobot-style interface: ``batch["frames"]`` uint8 (B, K, H, W, 3) key frames (K >= 2,
        ``dt`` env steps apart, oldest first) and ``batch["instruction"]`` (list of B strings) ->
        raw reward of the newest pair (B,)."""
        frames = np.asarray(batch["frames"])
        if frames.ndim != 5 or frames.shape[1] < 2:
            raise ValueError(f"batch['frames'] must be (B, K >= 2, H, W, 3), got {frames.shape}")
        k = min(frames.shape[1] - 1, self.window)
        frames = frames[:, -(k + 1):]
        ids = [torch.stack([self.tokenize_pairs(f[i:i + 1], f[i + 1:i + 2])[0] for i in range(k)])
               for f in frames]
        return torch.from_numpy(self.score(frames[:, 0], ids, list(batch["instruction"])))
