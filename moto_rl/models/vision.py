"""Pixel pre/post-processing and a pluggable vision encoder, shared by the tokenizer and Moto-GPT.

Frames come from environments as ``uint8`` arrays shaped ``(B, H, W, 3)``; models see float
tensors ``(B, 3, S, S)`` normalised exactly as the official ``RGB_PreProcessor`` does in eval mode:
``x = u8.float() * (1/255.)`` then ``(x - mean) / (std + 1e-6)``.

A :class:`VisionEncoder` maps normalised pixels to ``(B, 1 + P, D)`` features: a pooled / [CLS]
token first, then the ``P`` patch tokens in row-major order. Three kinds:

* ``"conv"``: a small trainable conv patchifier (the CPU default).
* ``"mae"``: a frozen ``transformers.ViTMAEModel`` loaded from a local folder (the official encoder).
* ``"precomputed"``: the input already is the ``(B, 1 + P, D)`` feature tensor (parity tests).
"""
from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

logger = logging.getLogger(__name__)

# ImageNet statistics, used by the official code for MAE ("mae" in the encoder name).
PIXEL_STATS: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    "mae": ((0.485, 0.456, 0.406), (0.229, 0.224, 0.225)),
    "half": ((0.5, 0.5, 0.5), (0.5, 0.5, 0.5)),
}
STD_EPS = 1e-6  # the official pre-processor divides by (std + 1e-6)


def _stats(norm: str, device: torch.device, dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor]:
    if norm not in PIXEL_STATS:
        raise ValueError(f"unknown pixel normalisation {norm!r}; allowed: {sorted(PIXEL_STATS)}")
    mean, std = PIXEL_STATS[norm]
    mean_t = torch.tensor(mean, device=device, dtype=dtype).view(1, 3, 1, 1)
    std_t = torch.tensor(std, device=device, dtype=dtype).view(1, 3, 1, 1)
    return mean_t, std_t


def as_uint8_chw(frames: np.ndarray | torch.Tensor, image_size: int, name: str = "frames") -> torch.Tensor:
    """Validate ``uint8`` frames shaped (B, H, W, 3) or (B, 3, H, W); return a (B, 3, H, W) tensor."""
    if isinstance(frames, np.ndarray):
        if frames.dtype != np.uint8:
            raise ValueError(f"{name} must be uint8 pixels in 0..255, got dtype {frames.dtype}")
        frames = torch.from_numpy(np.ascontiguousarray(frames))
    elif not isinstance(frames, torch.Tensor):
        raise ValueError(f"{name} must be a uint8 numpy array or torch tensor, got {type(frames).__name__}")
    if frames.dtype != torch.uint8:
        raise ValueError(f"{name} must be uint8 pixels in 0..255, got dtype {frames.dtype}")
    got = tuple(frames.shape)
    if frames.ndim != 4:
        raise ValueError(f"{name} must have 4 dims (B, H, W, 3) or (B, 3, H, W), got shape {tuple(frames.shape)}")
    if frames.shape[-1] == 3 and frames.shape[1] != 3:
        frames = frames.permute(0, 3, 1, 2)  # (B, H, W, 3) -> (B, 3, H, W)
    elif frames.shape[1] != 3:
        raise ValueError(f"{name} must have 3 colour channels (B, H, W, 3) or (B, 3, H, W), "
                         f"got shape {tuple(frames.shape)}")
    h, w = frames.shape[2], frames.shape[3]
    if h != image_size or w != image_size:
        raise ValueError(f"{name} have shape {got} (H={h}, W={w}); expected "
                         f"H = W = {image_size}, i.e. (B, {image_size}, {image_size}, 3) or "
                         f"(B, 3, {image_size}, {image_size})")
    return frames


def preprocess_frames(frames: np.ndarray | torch.Tensor, image_size: int, norm: str = "mae",
                      device: torch.device | str | None = None,
                      dtype: torch.dtype = torch.float32, name: str = "frames") -> torch.Tensor:
    """uint8 frames (B, H, W, 3) or (B, 3, H, W) -> normalised float (B, 3, S, S).

    The arithmetic is done in float32 (as the official code does) and cast to ``dtype`` at the end.
    """
    x = as_uint8_chw(frames, image_size, name)
    if device is not None:
        x = x.to(device)
    x = x.float() * (1 / 255.0)  # (B, 3, S, S) in [0, 1]
    mean, std = _stats(norm, x.device, x.dtype)
    x = (x - mean) / (std + STD_EPS)
    return x.to(dtype).contiguous()


def postprocess_frames(x: torch.Tensor, norm: str = "mae") -> torch.Tensor:
    """Normalised float (B, 3, H, W) -> uint8 frames (B, H, W, 3): ``x*std + mean``, clamp, round."""
    if x.ndim != 4 or x.shape[1] != 3:
        raise ValueError(f"expected normalised pixels (B, 3, H, W), got shape {tuple(x.shape)}")
    x = x.detach().float()
    mean, std = _stats(norm, x.device, x.dtype)
    x = (x * std + mean).clamp(0.0, 1.0)
    return (x * 255.0).round().to(torch.uint8).permute(0, 2, 3, 1).contiguous()  # (B, H, W, 3)


# --------------------------------------------------------------------------------------------------
# Config

VISION_KINDS = ("conv", "mae", "precomputed")


@dataclass
class VisionEncoderConfig:
    """Which vision encoder to use and its sizes.

    Attributes:
        kind: ``"conv"`` (trainable, built-in), ``"mae"`` (frozen HF ViTMAE from ``mae_path``) or
            ``"precomputed"`` (inputs already are features).
        image_size: square input side in pixels.
        patch_size: patch side; ``P = (image_size // patch_size) ** 2`` patch tokens.
        hidden_size: output feature dim ``D`` (for ``"mae"`` it must equal the MAE's hidden size).
        num_layers: conv residual blocks after the patchifier (``"conv"`` only).
        mae_path: local folder with a ``ViTMAEModel`` (``config.json`` + weights), ``"mae"`` only.
        norm: pixel normalisation the encoder expects (``"mae"``: ImageNet statistics).
    """

    kind: str = "conv"
    image_size: int = 64
    patch_size: int = 8
    hidden_size: int = 128
    num_layers: int = 2
    mae_path: str | None = None
    norm: str = "mae"

    def __post_init__(self) -> None:
        if self.kind not in VISION_KINDS:
            raise ValueError(f"vision kind must be one of {VISION_KINDS}, got {self.kind!r}")
        for name in ("image_size", "patch_size", "hidden_size"):
            value = getattr(self, name)
            if not isinstance(value, int) or value <= 0:
                raise ValueError(f"vision {name} must be a positive int, got {value!r}")
        if self.image_size % self.patch_size:
            raise ValueError(f"vision image_size {self.image_size} is not a multiple of "
                             f"patch_size {self.patch_size}")
        if not isinstance(self.num_layers, int) or self.num_layers < 0:
            raise ValueError(f"vision num_layers must be an int >= 0, got {self.num_layers!r}")
        if self.kind == "conv" and self.patch_size % 2:
            raise ValueError(f"the conv encoder needs an even patch_size, got {self.patch_size}")
        if self.kind == "mae" and not self.mae_path:
            raise ValueError("vision kind 'mae' needs mae_path: a local folder holding a ViTMAEModel")
        if self.norm not in PIXEL_STATS:
            raise ValueError(f"vision norm must be one of {sorted(PIXEL_STATS)}, got {self.norm!r}")

    @property
    def grid_size(self) -> int:
        return self.image_size // self.patch_size

    @property
    def num_patches(self) -> int:
        return self.grid_size ** 2

    @property
    def num_tokens(self) -> int:
        return 1 + self.num_patches

    def replace(self, **changes) -> "VisionEncoderConfig":
        return dataclasses.replace(self, **changes)


# --------------------------------------------------------------------------------------------------
# Encoders


class ConvBlock(nn.Module):
    """ConvNeXt-lite residual block on the patch grid: depthwise 3x3, LayerNorm, MLP (2x)."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dwconv = nn.Conv2d(dim, dim, kernel_size=3, padding=1, groups=dim)
        self.norm = nn.LayerNorm(dim)
        self.fc1 = nn.Linear(dim, 2 * dim)
        self.fc2 = nn.Linear(2 * dim, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (B, D, g, g)
        h = self.dwconv(x).permute(0, 2, 3, 1)  # (B, g, g, D)
        h = self.fc2(F.gelu(self.fc1(self.norm(h))))
        return x + h.permute(0, 3, 1, 2)


class ConvPatchEncoder(nn.Module):
    """Trainable patchifier: stride-2 3x3 conv, then a (patch/2)-stride conv to one token per patch.

    Output ``(B, 1 + P, D)``: the LayerNorm'ed mean over patches first, then the patches row-major.
    """

    def __init__(self, cfg: VisionEncoderConfig) -> None:
        super().__init__()
        d, half = cfg.hidden_size, max(cfg.hidden_size // 2, 8)
        self.stem = nn.Conv2d(3, half, kernel_size=3, stride=2, padding=1)
        self.patchify = nn.Conv2d(half, d, kernel_size=cfg.patch_size // 2, stride=cfg.patch_size // 2)
        self.blocks = nn.ModuleList([ConvBlock(d) for _ in range(cfg.num_layers)])
        self.norm = nn.LayerNorm(d)
        self.pool_proj = nn.Linear(d, d)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (B, 3, S, S)
        h = self.patchify(F.gelu(self.stem(x)))  # (B, D, g, g)
        for block in self.blocks:
            h = block(h)
        patches = self.norm(h.flatten(2).transpose(1, 2))  # (B, P, D), row-major
        pooled = self.pool_proj(patches.mean(dim=1, keepdim=True))  # (B, 1, D)
        return torch.cat([pooled, patches], dim=1)  # (B, 1 + P, D)


class FrozenMAE(nn.Module):
    """Frozen ``transformers.ViTMAEModel`` (mask ratio 0) returning its ``last_hidden_state``.

    Deliberate difference from the official code: HF ViTMAE shuffles the patch tokens at random
    even at mask ratio 0 (``argsort(rand)``), so the official features come in a random per-sample
    order. We pass ``noise = arange(P)`` so the order is the identity (row-major patches, [CLS]
    first), which makes the encoder deterministic.
    """

    def __init__(self, cfg: VisionEncoderConfig) -> None:
        super().__init__()
        from transformers import ViTMAEModel

        path = Path(cfg.mae_path or "")
        if not path.is_dir():
            raise FileNotFoundError(f"mae_path {str(path)!r} is not a folder; it must hold a local "
                                    f"ViTMAEModel (config.json + weights)")
        self.mae = ViTMAEModel.from_pretrained(str(path), mask_ratio=0.0)
        mc = self.mae.config
        if mc.hidden_size != cfg.hidden_size or mc.image_size != cfg.image_size \
                or mc.patch_size != cfg.patch_size:
            raise ValueError(f"MAE at {path} has hidden_size {mc.hidden_size}, image_size "
                             f"{mc.image_size}, patch_size {mc.patch_size}; the vision config says "
                             f"{cfg.hidden_size}, {cfg.image_size}, {cfg.patch_size}")
        self.mae.requires_grad_(False)
        self.mae.eval()
        self.num_patches = cfg.num_patches

    def train(self, mode: bool = True) -> "FrozenMAE":
        super().train(mode)
        self.mae.eval()  # frozen: never in training mode
        return self

    @torch.no_grad()
    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (B, 3, S, S)
        b = x.shape[0]
        noise = torch.arange(self.num_patches, device=x.device, dtype=torch.float32).expand(b, -1)
        return self.mae(pixel_values=x, noise=noise).last_hidden_state  # (B, 1 + P, D)


class VisionEncoder(nn.Module):
    """Normalised pixels (B, 3, S, S) -> features (B, 1 + P, D), pooled/[CLS] token first.

    With ``kind="precomputed"`` the input must already be the (B, 1 + P, D) features.
    """

    def __init__(self, cfg: VisionEncoderConfig) -> None:
        super().__init__()
        self.cfg = cfg
        if cfg.kind == "conv":
            self.conv = ConvPatchEncoder(cfg)
        elif cfg.kind == "mae":
            self.mae = FrozenMAE(cfg)

    @property
    def num_tokens(self) -> int:
        return self.cfg.num_tokens

    @property
    def feature_dim(self) -> int:
        return self.cfg.hidden_size

    @property
    def is_frozen(self) -> bool:
        return self.cfg.kind == "mae"

    @property
    def takes_pixels(self) -> bool:
        return self.cfg.kind != "precomputed"

    def check_features(self, feats: torch.Tensor, name: str = "features") -> None:
        want = (self.num_tokens, self.feature_dim)
        if not torch.is_floating_point(feats) or feats.ndim != 3 or tuple(feats.shape[1:]) != want:
            raise ValueError(f"{name} must be float (B, {want[0]}, {want[1]}) vision features, got "
                             f"{tuple(feats.shape)} {feats.dtype}")

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.cfg.kind == "precomputed":
            self.check_features(x)
            return x
        s = self.cfg.image_size
        if x.ndim != 4 or tuple(x.shape[1:]) != (3, s, s):
            raise ValueError(f"vision encoder expects normalised pixels (B, 3, {s}, {s}), got "
                             f"{tuple(x.shape)}")
        out = self.conv(x) if self.cfg.kind == "conv" else self.mae(x)
        return out  # (B, 1 + P, D)


def count_params(module: nn.Module, trainable_only: bool = True) -> int:
    return sum(p.numel() for p in module.parameters() if p.requires_grad or not trainable_only)


def grid_side(num_patches: int) -> int:
    side = math.isqrt(num_patches)
    if side * side != num_patches:
        raise ValueError(f"{num_patches} patches do not form a square grid")
    return side
