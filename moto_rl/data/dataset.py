"""Loaders over episode folders: frame pairs (t, t+dt) for the tokenizer and clips for Moto-GPT.

``dt`` is counted in env steps and must be a multiple of the episodes' stored ``frame_step``.
Splits are by episode, decided by a stable hash of the file's path inside the dataset, so the same
episode is held out on every machine and in every run, and appending episodes never moves old ones.
"""
from __future__ import annotations

import hashlib
import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from moto_rl.data.format import Episode, EpisodeError, iter_episode_paths, read_episode

logger = logging.getLogger(__name__)
SPLITS = ("train", "heldout", "all")


def in_heldout(path: Path, root: Path, heldout_fraction: float) -> bool:
    key = str(path.relative_to(root)).encode()
    return int(hashlib.sha1(key).hexdigest()[:8], 16) / 0xFFFFFFFF < heldout_fraction


def load_episodes(root: str | os.PathLike, split: str = "all", heldout_fraction: float = 0.1,
                  tasks: list[str] | None = None, policies: list[str] | None = None,
                  strict: bool = False) -> list[Episode]:
    """Read the episodes of ``split``; a corrupt file is skipped with a warning naming it
    (``strict=True`` raises instead)."""
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; allowed: {list(SPLITS)}")
    root = Path(root)
    out = []
    for p in iter_episode_paths(root, tasks=tasks, policies=policies):
        if split != "all" and in_heldout(p, root, heldout_fraction) != (split == "heldout"):
            continue
        try:
            out.append(read_episode(p))
        except EpisodeError as exc:
            if strict:
                raise
            logger.warning("skipping %s", exc)
    if not out:
        raise ValueError(f"no episodes for split {split!r} under {root} (tasks={tasks}, policies={policies})")
    return out


def frame_stride(episode: Episode, dt: int) -> int:
    step = int(episode.meta.get("frame_step", 1))
    if dt < 1 or dt % step:
        raise ValueError(f"dt={dt} env steps is not a multiple of the stored frame_step={step} "
                         f"({episode.meta.get('task')} seed {episode.meta.get('seed')})")
    return dt // step


class FramePairDataset(Dataset):
    """Every pair (frame at step s, frame at step s + dt) of every episode, as uint8 tensors."""

    def __init__(self, episodes: list[Episode], dt: int):
        self.episodes = episodes
        self.index: list[tuple[int, int, int]] = []
        for e, ep in enumerate(episodes):
            k = frame_stride(ep, dt)
            self.index += [(e, i, i + k) for i in range(len(ep.frames) - k)]
        if not self.index:
            raise ValueError(f"no frame pairs at dt={dt}: episodes are too short")

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, idx: int) -> tuple[torch.Tensor, torch.Tensor]:
        e, i, j = self.index[idx]
        frames = self.episodes[e].frames
        return torch.from_numpy(frames[i]), torch.from_numpy(frames[j])


@dataclass
class Clip:
    frames: torch.Tensor        # (T + 1, H, W, 3) uint8, spaced dt env steps
    actions: torch.Tensor       # (T, dt, A) float32: the actions between consecutive frames
    mask: torch.Tensor          # (T,) float32: 1 where the step is inside the episode
    instruction: str
    task: str


class ClipDataset(Dataset):
    """Clips of ``num_steps + 1`` frames spaced ``dt`` env steps, with the actions in between.

    Clips start at every stored frame; a clip that runs past the episode end is padded by repeating
    the last frame, with ``mask`` 0 on the padded steps.
    """

    def __init__(self, episodes: list[Episode], dt: int, num_steps: int, starts: str = "all"):
        if num_steps < 1:
            raise ValueError(f"num_steps must be >= 1, got {num_steps}")
        if starts not in ("all", "first"):
            raise ValueError(f"starts must be 'all' or 'first', got {starts!r}")
        self.episodes, self.dt, self.num_steps = episodes, dt, num_steps
        self.index: list[tuple[int, int]] = []
        for e, ep in enumerate(episodes):
            k = frame_stride(ep, dt)
            last = len(ep.frames) - k  # a clip needs at least one full step
            self.index += [(e, i) for i in (range(max(last, 0)) if starts == "all" else range(min(1, last)))]
        if not self.index:
            raise ValueError(f"no clips at dt={dt}: episodes are too short")

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, idx: int) -> Clip:
        e, i = self.index[idx]
        ep = self.episodes[e]
        k = frame_stride(ep, self.dt)
        n = len(ep.frames)
        pos = [min(i + s * k, n - 1) for s in range(self.num_steps + 1)]
        mask = np.array([1.0 if i + (s + 1) * k <= n - 1 else 0.0 for s in range(self.num_steps)], np.float32)
        a_dim = ep.actions.shape[1]
        acts = np.zeros((self.num_steps, self.dt, a_dim), np.float32)
        for s in range(self.num_steps):
            if mask[s]:
                t0 = int(ep.frame_index[pos[s]])
                acts[s] = ep.actions[t0:t0 + self.dt]
        return Clip(frames=torch.from_numpy(ep.frames[pos]), actions=torch.from_numpy(acts),
                    mask=torch.from_numpy(mask), instruction=ep.instruction, task=ep.task)


def collate_clips(clips: list[Clip]) -> dict[str, object]:
    return {"frames": torch.stack([c.frames for c in clips]),
            "actions": torch.stack([c.actions for c in clips]),
            "mask": torch.stack([c.mask for c in clips]),
            "instruction": [c.instruction for c in clips],
            "task": [c.task for c in clips]}
