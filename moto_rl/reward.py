"""Moto's likelihood of the motion just made, as a reward: the batched scorer behind ``MotoReward``.

For each env the wrapper keeps the key frames seen every ``dt`` env steps since ``reset()``. When
key frame ``K_n`` arrives, the pair ``(K_{n-1}, K_n)`` is tokenised into 8 motion tokens and
Moto-GPT scores them in a context window of at most ``W`` pairs (``W`` = the GPT's
``sequence_length`` by default), conditioned on the instruction and the window's context frame
and teacher-forced on the window's earlier pairs. Two windowings (``context``):

* ``"chunked"`` (default): the episode's pairs are cut into consecutive windows of ``W``; pair
  ``n`` sits in the window that starts at key frame ``K_c``, ``c = W * floor((n - 1) / W)``, and
  is scored given ``K_c`` and pairs ``c+1 .. n-1``. These are exactly the windows
  :func:`moto_rl.rank` scores a recorded trajectory in (and the GPT was trained on), so the
  rewards of an episode are its ranking curve. Scored incrementally with a KV cache
  (:mod:`moto_rl.models.gpt.streaming`): each new pair costs 9 GPT tokens per row.
* ``"sliding"``: pair ``n`` is always the last of the ``m = min(n, W)`` most recent pairs,
  conditioned on ``K_{n-m}``: more context for every pair, one full window pass per pair.

Per pair, ``mode="conditional"``: ``raw_n = mean_j log p(token_j of pair n | context)``;
``mode="joint"``: the mean over all tokens of the window so far.

With ``score="contrast"`` (the default prior's reward score) the same is computed without
instruction and ``raw_n = c + w (c - u)``; ``score="pmi"`` gives ``c - u``. All sub-envs are
scored in one batched forward pass.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import torch

from moto_rl.prior import MotoPrior
from moto_rl.ranking import chunked_windows, combine_scores

logger = logging.getLogger(__name__)
MODES = ("conditional", "joint")
REWARD_SCORES = ("conditional", "contrast", "pmi")
CONTEXTS = ("chunked", "sliding")


def cap_scores(raw: np.ndarray, pair_numbers, cap: np.ndarray) -> np.ndarray:
    """Raw values of the pairs numbered ``pair_numbers`` (1 = an episode's first pair), each capped
    at ``cap[n - 1]`` (the last level for pairs past its end). NaN stays NaN."""
    idx = np.minimum(np.asarray(pair_numbers), len(cap)) - 1
    return np.minimum(raw, cap[idx])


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
                 window: int | None = None, context: str = "chunked"):
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}; allowed: {list(MODES)}")
        score = score or prior.info.reward_score
        if score not in REWARD_SCORES:
            raise ValueError(f"unknown score {score!r}; allowed: {list(REWARD_SCORES)}")
        window = window or prior.steps
        if not 1 <= window <= prior.steps:
            raise ValueError(f"window must be in [1, {prior.steps}] (the GPT's sequence_length), got {window}")
        if context not in CONTEXTS:
            raise ValueError(f"unknown context {context!r}; allowed: {list(CONTEXTS)}")
        if not prior.gpt.vision.takes_pixels:
            raise ValueError("a reward needs a Moto-GPT that encodes pixels; this one takes precomputed "
                             "vision features (load it with its vision encoder)")
        self.prior, self.mode, self.score_kind, self.window = prior, mode, score, window
        self.context = context

    def last_window_start(self, n_pairs: int) -> int:
        """The number of the first pair of the chunked window that holds pair ``n_pairs`` (the
        last of an episode of ``n_pairs`` pairs): ``W * floor((n_pairs - 1) / W) + 1``; 1 when
        there are no pairs."""
        windows = self.window_ranges(n_pairs)
        return windows[-1][0] + 1 if windows else 1

    def window_ranges(self, n_pairs: int) -> list[tuple[int, int]]:
        """This scorer's chunked windows over ``n_pairs`` pairs (:func:`chunked_windows`)."""
        return chunked_windows(n_pairs, self.window)

    def streams(self, n_envs: int, instruction: str) -> "EpisodeStreams":
        """Per-env scoring state for ``n_envs`` episodes under one instruction."""
        return EpisodeStreams(self, n_envs, instruction)

    def episode_scores(self, key_frames: np.ndarray, instruction: str) -> np.ndarray:
        """The raw value of every pair of one episode given as its key frames (K, H, W, 3), ``dt``
        env steps apart: exactly what a reward with this scorer pays pair by pair. (K - 1,)"""
        streams = self.streams(1, instruction)
        streams.reset(0, key_frames[0])
        return np.array([streams.step([0], [k])[0] for k in key_frames[1:]], dtype=np.float64)

    def reference_scores(self, episodes, instruction: str) -> np.ndarray:
        """Per pair position, the mean raw value over reference episodes (demonstrations): the
        level of a reward cap (``MotoReward.set_cap``). ``episodes``: :class:`~moto_rl.data.Episode`
        objects (their key frames are the frames whose ``frame_index`` is a multiple of the prior's
        ``dt``) or uint8 arrays (T, H, W, 3) of every env step. An episode shorter than the longest
        keeps its last pair's value for the positions after its end. (P,)"""
        dt = self.prior.dt
        curves = []
        for ep in episodes:
            if isinstance(ep, np.ndarray):
                keys = ep[::dt]
            else:
                index = np.asarray(ep.frame_index)
                at = np.flatnonzero(index % dt == 0)
                if len(at) and (index[at[0]] != 0 or np.any(np.diff(index[at]) != dt)):
                    raise ValueError(f"a reference episode's frames (frame_index {index[:6].tolist()}...) do not "
                                     f"hold a frame every {dt} env steps from step 0; record it with a frame "
                                     f"step that divides {dt}")
                keys = ep.frames[at]
            if len(keys) < 2:
                raise ValueError(f"a reference episode has {len(keys)} key frame(s) {dt} env steps apart; "
                                 f"it needs at least 2")
            curves.append(self.episode_scores(keys, instruction))
        if not curves:
            raise ValueError("reference_scores needs at least one episode")
        n = max(len(c) for c in curves)
        padded = np.stack([np.concatenate([c, np.full(n - len(c), c[-1])]) for c in curves])
        return padded.mean(0)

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
        feats = self.prior.gpt.encode_frames(context_frames)
        both = self.prior.gpt.log_prob(vision_features=feats.repeat(2, 1, 1),
                                       instructions=list(instructions) + [""] * b,
                                       latent_motion_ids=pad.repeat(2, 1, 1), latent_mask=mask.repeat(2, 1))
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


class EpisodeStreams:
    """What a reward keeps per env between steps: the last key frame and the current window.

    ``reset(env, frame)`` starts env ``env``'s episode at key frame ``K_0``; ``step(envs, frames)``
    takes the new key frame of each listed env, scores the pair it completes (one batched pass
    over all of them, see the module docstring for the windows) and returns the raw values (k,).
    """

    def __init__(self, scorer: MotionScorer, n_envs: int, instruction: str):
        self.scorer, self.n = scorer, n_envs
        self.instruction = instruction
        self.contrast = scorer.score_kind != "conditional"
        self.keys: list[np.ndarray | None] = [None] * n_envs  # last key frame
        self.count = np.zeros(n_envs, dtype=np.int64)  # pairs in the current window
        if scorer.context == "sliding":
            self.ctx: list[list[np.ndarray]] = [[] for _ in range(n_envs)]
            self.ids: list[list[torch.Tensor]] = [[] for _ in range(n_envs)]
        else:
            from moto_rl.models.gpt.streaming import MotionStreams

            texts = [instruction] * n_envs + ([""] * n_envs if self.contrast else [])
            lang, lang_mask = scorer.prior.gpt.text_encoder.encode(texts)
            self.gpt = MotionStreams(scorer.prior.gpt, lang, lang_mask)
            self.sums = torch.zeros(self.gpt.n_rows, dtype=torch.float64)  # joint mode: window sums

    def reset(self, env: int, frame: np.ndarray) -> None:
        self.keys[env] = frame
        self.count[env] = 0
        if self.scorer.context == "sliding":
            self.ctx[env], self.ids[env] = [frame], []

    def started(self, env: int) -> bool:
        return self.keys[env] is not None

    @torch.no_grad()
    def step(self, envs: list[int], frames: list[np.ndarray]) -> np.ndarray:
        if any(self.keys[e] is None for e in envs):
            raise RuntimeError("reset() an env before scoring its steps")
        prev = np.stack([self.keys[e] for e in envs])
        ids = self.scorer.tokenize_pairs(prev, np.stack(frames))  # (k, 8)
        if self.scorer.context == "sliding":
            raw = self._sliding(envs, frames, ids)
        else:
            raw = self._chunked(envs, prev, ids)
        for e, f in zip(envs, frames):
            self.keys[e] = f
        return raw

    def _sliding(self, envs, frames, ids) -> np.ndarray:
        w = self.scorer.window
        for e, f, i in zip(envs, frames, ids):
            self.ctx[e] = (self.ctx[e] + [f])[-(w + 1):]
            self.ids[e] = (self.ids[e] + [i])[-w:]
        ctx = np.stack([self.ctx[e][-(len(self.ids[e]) + 1)] for e in envs])
        return self.scorer.score(ctx, [torch.stack(self.ids[e]) for e in envs], [self.instruction] * len(envs))

    def _rows(self, envs) -> torch.Tensor:
        e = torch.as_tensor(list(envs), dtype=torch.long)
        return torch.cat([e, e + self.n]) if self.contrast else e

    def _chunked(self, envs, prev: np.ndarray, ids: torch.Tensor) -> np.ndarray:
        k = len(envs)
        new = [j for j, e in enumerate(envs) if self.count[e] in (0, self.scorer.window)]
        if new:  # a new window, conditioned on the frame before its first pair
            feats = self.scorer.prior.gpt.encode_frames(prev[new])
            reps = 2 if self.contrast else 1
            self.gpt.start(self._rows([envs[j] for j in new]), feats.repeat(reps, 1, 1))
            for j in new:
                self.count[envs[j]] = 0
            self.sums[self._rows([envs[j] for j in new])] = 0.0
        rows = self._rows(envs)
        per_pair = self.gpt.push(rows, ids.repeat(len(rows) // k, 1)).mean(-1).double().cpu()  # (rows,)
        self.count[list(envs)] += 1
        if self.scorer.mode == "joint":
            self.sums[rows] += per_pair
            per_pair = self.sums[rows] / torch.as_tensor(np.tile(self.count[list(envs)], len(rows) // k))
        vals = per_pair.numpy()
        if not self.contrast:
            return vals
        return combine_scores(vals[:k], vals[k:], self.scorer.score_kind, self.scorer.prior.info.contrast_weight)
