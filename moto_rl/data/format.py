"""The episode format: one compressed ``.npz`` file per episode.

Layout of a dataset folder::

    DIR/<task>/<policy>/<seed>.npz     e.g. data/drawer-open/expert/000007.npz

Each file is a zip (``numpy.savez_compressed``) holding

==============  ====================  =====================================================
``frames``      uint8 (N, H, W, 3)    frames every ``frame_step`` env steps, from step 0
``frame_index`` int32 (N,)            env step of each frame (0, k, 2k, ...)
``actions``     float32 (T, A)        action taken at each env step
``rewards``     float32 (T,)          env reward of each step
``successes``   bool (T,)             ``info["success"]`` after each step (all False for dmc)
``states``      float32 (T + 1, D)    simulator state before each step and after the last
``meta``        uint8 (bytes)         UTF-8 JSON: task, suite, instruction, policy, seed,
                                      frame_step, image_size, camera, success, length, ...
==============  ====================  =====================================================

Why this shape: per-episode files stream (read one at a time), append (a new episode is a new
file) and fail alone (a corrupt file is reported by name, the rest still load). Files are written to
a temporary name and renamed, so a crash loses at most the episode in flight.
"""
from __future__ import annotations

import io
import json
import logging
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from moto_rl.errors import InputError
from moto_rl.utils.io import atomic_write_bytes

logger = logging.getLogger(__name__)
FORMAT_VERSION = 1
_ARRAYS = ("frames", "frame_index", "actions", "rewards", "successes", "states")


class EpisodeError(InputError):
    """A missing, truncated or malformed episode file; the message names the file."""


@dataclass
class Episode:
    frames: np.ndarray                 # (N, H, W, 3) uint8
    frame_index: np.ndarray            # (N,) int32
    actions: np.ndarray                # (T, A) float32
    rewards: np.ndarray                # (T,) float32
    successes: np.ndarray              # (T,) bool
    states: np.ndarray                 # (T + 1, D) float32
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        f = self.frames
        if f.dtype != np.uint8 or f.ndim != 4 or f.shape[-1] != 3:
            raise EpisodeError(f"frames must be uint8 (N, H, W, 3), got {f.dtype} {f.shape}")
        t = len(self.actions)
        if len(self.rewards) != t or len(self.successes) != t or len(self.states) != t + 1:
            raise EpisodeError(f"inconsistent lengths: actions {t}, rewards {len(self.rewards)}, "
                               f"successes {len(self.successes)}, states {len(self.states)} (want T+1)")
        if len(self.frame_index) != len(f):
            raise EpisodeError(f"frame_index has {len(self.frame_index)} entries for {len(f)} frames")

    @property
    def length(self) -> int:
        return len(self.actions)

    @property
    def success(self) -> bool:
        return bool(self.successes.any())

    @property
    def instruction(self) -> str:
        return str(self.meta.get("instruction", ""))

    @property
    def task(self) -> str:
        return str(self.meta.get("task", ""))


def episode_path(root: str | os.PathLike, task: str, policy: str, seed: int) -> Path:
    return Path(root) / task / policy / f"{seed:06d}.npz"


def write_episode(path: str | os.PathLike, episode: Episode) -> Path:
    """Write atomically (temp file + rename)."""
    meta = {"format_version": FORMAT_VERSION, **episode.meta, "length": episode.length,
            "success": episode.success, "num_frames": int(len(episode.frames))}
    buf = io.BytesIO()
    np.savez_compressed(
        buf, frames=episode.frames, frame_index=episode.frame_index.astype(np.int32),
        actions=episode.actions.astype(np.float32), rewards=episode.rewards.astype(np.float32),
        successes=episode.successes.astype(bool), states=episode.states.astype(np.float32),
        meta=np.frombuffer(json.dumps(meta).encode("utf-8"), dtype=np.uint8))
    atomic_write_bytes(path, buf.getvalue())
    episode.meta = meta
    return Path(path)


def _open(path: Path):
    try:
        return np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise EpisodeError(f"episode file {path} does not exist") from None
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise EpisodeError(f"episode file {path} is corrupt or truncated ({exc}); delete it and "
                           f"rerun the collection to re-record it") from None


def read_meta(path: str | os.PathLike) -> dict[str, Any]:
    """Only the metadata (cheap: frames are not decompressed)."""
    path = Path(path)
    with _open(path) as z:
        try:
            return json.loads(bytes(z["meta"]).decode("utf-8"))
        except Exception as exc:
            raise EpisodeError(f"episode file {path} has unreadable metadata ({exc})") from None


def read_episode(path: str | os.PathLike) -> Episode:
    path = Path(path)
    with _open(path) as z:
        try:
            missing = [k for k in (*_ARRAYS, "meta") if k not in z.files]
            if missing:
                raise EpisodeError(f"episode file {path} lacks arrays {missing}")
            arrays = {k: z[k] for k in _ARRAYS}
            meta = json.loads(bytes(z["meta"]).decode("utf-8"))
        except EpisodeError:
            raise
        except Exception as exc:
            raise EpisodeError(f"episode file {path} is corrupt or truncated ({exc})") from None
    return Episode(**arrays, meta=meta)


def is_valid_episode(path: str | os.PathLike) -> bool:
    """True when the file opens and every array decompresses (used to resume collections)."""
    try:
        read_episode(path)
        return True
    except EpisodeError:
        return False


def iter_episode_paths(root: str | os.PathLike, tasks: list[str] | None = None,
                       policies: list[str] | None = None) -> Iterator[Path]:
    """Episode files under ``root`` in a stable order, optionally filtered by task and policy."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"dataset folder {root} does not exist")
    for p in sorted(root.glob("*/*/*.npz")):
        task, policy = p.parent.parent.name, p.parent.name
        if tasks is not None and task not in tasks:
            continue
        if policies is not None and policy not in policies:
            continue
        yield p
