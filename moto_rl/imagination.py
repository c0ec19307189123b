"""Imagined rollouts: Moto-GPT writes the motion, the tokenizer's decoder renders it.

``imagine(prior, first_frame, instruction, steps)`` generates ``steps`` frame pairs of motion tokens
autoregressively (a window of at most ``sequence_length`` pairs, re-conditioned on the newest
imagined frame whenever it is full) and decodes each next frame from the previous one.
``transfer(prior, demo_frames, first_frame)`` is the paper's video imitation: the demo's motion
tokens decoded onto a new first frame. :class:`ImaginedEnv` is a Gymnasium env on top.
"""
from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch

from moto_rl.prior import MotoPrior


@torch.no_grad()
def decode_chain(prior: MotoPrior, first_frame: np.ndarray, ids: torch.Tensor) -> np.ndarray:
    """Decode ids (S, 8) one pair at a time from ``first_frame`` -> frames (S + 1, H, W, 3)."""
    frames = [prior.check_frames(first_frame[None], "first_frame")[0]]
    for i in range(len(ids)):
        frames.append(prior.tokenizer.decode(frames[-1][None], ids[i:i + 1])[0].cpu().numpy())
    return np.stack(frames)


@torch.no_grad()
def imagine(prior: MotoPrior, first_frame: np.ndarray, instruction: str, steps: int,
            temperature: float = 1.0, top_k: int | None = 20, top_p: float | None = None,
            greedy: bool = False, seed: int = 0) -> tuple[np.ndarray, torch.Tensor]:
    """Returns (frames (steps + 1, H, W, 3) uint8, ids (steps, 8))."""
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    gen = torch.Generator(device=prior.device).manual_seed(seed)
    frames = [prior.check_frames(first_frame[None], "first_frame")[0]]
    all_ids: list[torch.Tensor] = []
    done = 0
    while done < steps:
        chunk = min(prior.steps, steps - done)
        ids = prior.gpt.generate(frames[-1][None], [instruction], steps=chunk, temperature=temperature,
                                 top_k=top_k, top_p=top_p, greedy=greedy, generator=gen)[0]  # (chunk, 8)
        chain = decode_chain(prior, frames[-1], ids)
        frames += list(chain[1:])
        all_ids.append(ids)
        done += chunk
    return np.stack(frames), torch.cat(all_ids)


@torch.no_grad()
def transfer(prior: MotoPrior, demo_frames: np.ndarray, first_frame: np.ndarray) -> tuple[np.ndarray, torch.Tensor]:
    """Video imitation: tokenise the demo (env-rate frames) and replay its motion on ``first_frame``."""
    demo = prior.check_frames(demo_frames, "demo frames")[:: prior.dt]
    if len(demo) < 2:
        raise ValueError(f"the demo needs at least {prior.dt + 1} frames at the env step rate")
    ids = prior.motion_ids(demo)
    return decode_chain(prior, first_frame, ids), ids


class ImaginedEnv(gym.Env):
    """An env inside Moto: the action is a motion-token chunk, the observation the decoded frame.

    * action: ``MultiDiscrete([codebook] * 8)``, the 8 tokens of the next frame pair;
    * observation: uint8 (H, W, 3), the frame the decoder renders from the previous one;
    * reward: Moto-GPT's mean log-probability of the chosen tokens given the instruction, the
      window's first frame and the tokens since (a sliding window of ``sequence_length`` pairs);
    * an episode is ``max_steps`` pairs; ``reset`` starts from one of ``start_frames``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, prior: MotoPrior, start_frames: np.ndarray, instruction: str, max_steps: int = 16):
        self.prior, self.instruction, self.max_steps = prior, instruction, max_steps
        self.start_frames = prior.check_frames(start_frames, "start_frames")
        s = prior.info.image_size
        q, v = prior.tokenizer.config.num_queries, prior.tokenizer.config.n_e
        self.observation_space = gym.spaces.Box(0, 255, (s, s, 3), np.uint8)
        self.action_space = gym.spaces.MultiDiscrete([v] * q)
        self.render_mode = "rgb_array"
        self._frame: np.ndarray | None = None

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        i = int(self.np_random.integers(len(self.start_frames)))
        self._frame = self.start_frames[i].copy()
        self._context = self._frame
        self._ids: list[torch.Tensor] = []
        self._t = 0
        return self._frame.copy(), {"start_index": i}

    @torch.no_grad()
    def step(self, action):
        if self._frame is None:
            raise RuntimeError("call reset() before step()")
        ids = torch.as_tensor(np.asarray(action), dtype=torch.long, device=self.prior.device).view(1, -1)
        if len(self._ids) == self.prior.steps:  # window full: re-condition on the current frame
            self._context, self._ids = self._frame, []
        self._ids.append(ids[0])
        seq = torch.stack(self._ids)[None]  # (1, m, 8)
        lp = self.prior.token_log_probs(self._context[None], seq, [self.instruction])[0, -1]
        self._frame = self.prior.tokenizer.decode(self._frame[None], ids)[0].cpu().numpy()
        self._t += 1
        reward = float(lp.mean())
        if not np.isfinite(reward):
            raise FloatingPointError(f"non-finite log-probability for action {action}")
        return self._frame.copy(), reward, False, self._t >= self.max_steps, {"log_prob": reward}

    def render(self):
        return None if self._frame is None else self._frame.copy()
