"""A Moto prior: a Latent Motion Tokenizer and a Moto-GPT that were trained together.

A prior folder holds ``tokenizer/`` and ``gpt/`` (each ``config.json`` + ``model.safetensors``)
and ``prior.json``: the frame step ``dt`` (env steps between the two frames of a pair), the frame
size and camera it was trained on, the instruction of every task it knows, its held-out tasks,
the default score, per-task score statistics, and the SHA-256 of every weight file. The default
prior, ``"moto-metaworld"``, ships inside the package (``moto_rl/assets/moto-metaworld``).
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from moto_rl.errors import InputError
from moto_rl.models.gpt import MotoGPT
from moto_rl.models.tokenizer import LatentMotionTokenizer
from moto_rl.utils.io import atomic_write_text

logger = logging.getLogger(__name__)
ASSETS = Path(__file__).resolve().parent / "assets"
SHIPPED = ("moto-metaworld",)
PRIOR_FILE = "prior.json"


@dataclass
class PriorInfo:
    dt: int = 8
    image_size: int = 64
    camera: str = "corner"
    suite: str = "metaworld"
    instructions: dict[str, str] = field(default_factory=dict)
    heldout_tasks: list[str] = field(default_factory=list)
    score: str = "contrast"          # the ranking score (moto_rl.ranking.SCORES)
    contrast_weight: float = 1.0
    reward_score: str = "contrast"   # MotoReward's score (moto_rl.reward.REWARD_SCORES)
    task_stats: dict[str, dict[str, float]] = field(default_factory=dict)
    checksums: dict[str, str] = field(default_factory=dict)
    recipe: dict[str, Any] = field(default_factory=dict)


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def resolve_prior_path(name_or_path: str | os.PathLike) -> Path:
    p = Path(name_or_path)
    if (p / PRIOR_FILE).is_file():
        return p
    if str(name_or_path) in SHIPPED:
        shipped = ASSETS / str(name_or_path)
        if (shipped / PRIOR_FILE).is_file():
            return shipped
        raise FileNotFoundError(f"the shipped prior {name_or_path!r} is missing from {shipped}: "
                                f"reinstall moto-rl, or rebuild it with `moto-rl pretrain` (README)")
    raise FileNotFoundError(f"{name_or_path!r} is neither a prior folder (with {PRIOR_FILE}) nor a "
                            f"shipped prior; shipped: {list(SHIPPED)}")


class MotoPrior(nn.Module):
    """Tokenizer + Moto-GPT + what is needed to use them on env frames."""

    def __init__(self, tokenizer: LatentMotionTokenizer, gpt: MotoGPT, info: PriorInfo):
        super().__init__()
        self.tokenizer, self.gpt, self.info = tokenizer, gpt, info
        if tokenizer.config.image_size != info.image_size:
            raise ValueError(f"tokenizer image_size {tokenizer.config.image_size} != prior image_size "
                             f"{info.image_size}")
        if gpt.config.codebook_size != tokenizer.codebook_size:
            raise ValueError(f"Moto-GPT reads {gpt.config.codebook_size} motion codes but the tokenizer has "
                             f"{tokenizer.codebook_size}: pair the GPT with the tokenizer it was trained on")

    @property
    def dt(self) -> int:
        return self.info.dt

    @property
    def steps(self) -> int:
        """Frame pairs Moto-GPT sees in one window (its ``sequence_length``)."""
        return self.gpt.config.sequence_length

    @property
    def device(self) -> torch.device:
        return self.tokenizer.device

    def instruction(self, task: str | None = None, instruction: str | None = None) -> str:
        if instruction is not None:
            return instruction
        if task is None:
            raise ValueError("give an instruction or a task name: Moto-GPT is conditioned on the instruction")
        key = task[:-3] if task.endswith("-v3") else task
        if key not in self.info.instructions:
            import difflib

            close = difflib.get_close_matches(key, list(self.info.instructions), n=5, cutoff=0.5)
            raise InputError(f"task {task!r} has no instruction in this prior; pass instruction=... "
                             f"(closest known tasks: {close})")
        return self.info.instructions[key]

    # ------------------------------------------------------------------ I/O
    def save_pretrained(self, directory: str | os.PathLike, dtype: torch.dtype | None = None) -> Path:
        """``dtype=torch.float16`` halves the files (the shipped prior is stored that way)."""
        directory = Path(directory)
        self.tokenizer.save_pretrained(directory / "tokenizer", dtype=dtype)
        self.gpt.save_pretrained(directory / "gpt", dtype=dtype)
        self.info.checksums = {f"{sub}/model.safetensors": sha256(directory / sub / "model.safetensors")
                               for sub in ("tokenizer", "gpt")}
        atomic_write_text(directory / PRIOR_FILE, json.dumps(asdict(self.info), indent=2, sort_keys=True))
        return directory

    @classmethod
    def from_pretrained(cls, name_or_path: str | os.PathLike = "moto-metaworld",
                        device: str | torch.device = "cpu", verify: bool = True) -> "MotoPrior":
        path = resolve_prior_path(name_or_path)
        data = json.loads((path / PRIOR_FILE).read_text())
        unknown = set(data) - set(PriorInfo.__dataclass_fields__)
        if unknown:
            raise InputError(f"{path / PRIOR_FILE} has unknown fields {sorted(unknown)}")
        info = PriorInfo(**data)
        if verify:
            for rel, digest in info.checksums.items():
                got = sha256(path / rel)
                if got != digest:
                    raise InputError(f"{path / rel} does not match its recorded checksum ({got[:12]}... vs "
                                     f"{digest[:12]}...): the file is corrupt or was replaced")
        tok = LatentMotionTokenizer.from_pretrained(path / "tokenizer", device=device)
        gpt = MotoGPT.from_pretrained(path / "gpt", device=device)
        return cls(tok, gpt, info).eval()

    # ------------------------------------------------------------------ motion
    def check_frames(self, frames: Any, name: str = "frames") -> np.ndarray:
        arr = frames.cpu().numpy() if isinstance(frames, torch.Tensor) else np.asarray(frames)
        s = self.info.image_size
        if arr.dtype != np.uint8:
            raise ValueError(f"{name} must be uint8 RGB frames (T, {s}, {s}, 3), got dtype {arr.dtype}")
        if arr.ndim != 4 or arr.shape[1:] != (s, s, 3):
            raise ValueError(f"{name} must have shape (T, {s}, {s}, 3) (this prior's frame size), got "
                             f"{arr.shape}; record with moto_rl.envs.make(task, image_size={s}, "
                             f"camera={self.info.camera!r})")
        return arr

    @torch.no_grad()
    def motion_ids(self, frames: np.ndarray, batch_size: int = 128) -> torch.Tensor:
        """Key frames (K, H, W, 3) -> ids (K - 1, 8) of each consecutive pair."""
        out = []
        for s in range(0, len(frames) - 1, batch_size):
            e = min(s + batch_size, len(frames) - 1)
            out.append(self.tokenizer.tokenize(frames[s:e], frames[s + 1:e + 1]))
        if not out:
            return torch.zeros((0, self.tokenizer.config.num_queries), dtype=torch.long, device=self.device)
        return torch.cat(out)

    @torch.no_grad()
    def token_log_probs(self, first_frames: np.ndarray, ids: torch.Tensor, instructions: list[str],
                        latent_mask: torch.Tensor | None = None) -> torch.Tensor:
        """Moto-GPT's per-token log-probabilities (B, T, 8) of ``ids`` (B, T, 8)."""
        return self.gpt.log_prob(first_frames, instructions, ids, latent_mask=latent_mask)
