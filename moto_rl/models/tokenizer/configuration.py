"""Configuration of the Latent Motion Tokenizer.

Not using ``from __future__ import annotations`` on purpose: the nested ``vision`` field keeps a
real type so :func:`moto_rl.models.pretrained.config_from_dict` rebuilds it from ``config.json``.
"""
import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Optional, Tuple

from moto_rl.models.vision import PIXEL_STATS, VisionEncoderConfig

QUANTIZERS = ("vq", "fsq")
VQ_GRADIENTS = ("ste", "rotation")
TARGET_INPUTS = ("frame", "difference")
ACTIVATIONS = ("gelu",)  # exact (erf) GELU, as HF ViT "gelu"


@dataclass
class TokenizerConfig:
    """Sizes and switches of :class:`LatentMotionTokenizer`.

    The M-Former reads ``[num_queries learned queries | proj(cond) | sep | proj(target)]`` where each
    frame contributes ``vision.num_tokens`` tokens; its first ``num_queries`` outputs go through the
    down-resampler (``mformer_hidden -> decoder_hidden -> e_dim``), the quantizer and the
    up-resampler (``e_dim -> e_dim -> decoder_hidden``). The decoder is a ViT over the condition
    frame's ``decoder_patch_size`` patches with the pooled motion vector added to every patch.

    Presets: :meth:`official` (paper sizes) and :meth:`cpu` (the CPU default for 64 px frames).

    Flags:
        legacy_token_type: add ``token_type_embeddings[0]`` to *all* tokens (official behaviour);
            False gives the target frame (and the sep token) type 1.
        legacy_vq_loss: official weighting ``mse(sg(zq), z) + beta * mse(zq, sg(z))`` (beta on the
            codebook term); False is the standard ``mse(zq, sg(z)) + beta * mse(sg(zq), z)``.
            Both have the same value; only the gradients differ.
        vq_warmup_steps: training steps during which the decoder reads the continuous ``z`` (no
            quantisation); at the end the codebook is set by k-means on recent ``z``. Without it, at
            CPU sizes all ``z`` start within 1e-3 of each other and of the codes, every pair maps to
            one code and the decoder learns to ignore it (seen here). 0 = quantise from step 0.
        z_norm: ``"batch"`` standardises each dim of the pre-quantisation ``z`` over the batch
            (BatchNorm without affine; running statistics at eval) so ``z`` can never shrink to a
            point (moto_rl's CPU default); ``"none"`` is the official behaviour.
        unit_init_motion_path: initialise the layers that carry motion (down-resampler,
            up-resampler, decoder query pooling) with unit gain (std 1/sqrt(fan_in)) instead of
            0.02. With three 0.02-std layers in a row the motion reaches the decoder at ~3% of the
            patch embeddings' scale, the decoder learns to ignore it and the tokens collapse (seen
            here); unit gain lets the motion in at the same scale from the first step.
        query_init: ``"learned"`` (official: the 8 queries are free parameters) or ``"readout"``
            (CPU default: each query also gets a linear read-out of the whole target grid, first
            projected to ``readout_dim`` per token). At init the M-Former's attention is uniform
            and averages the target tokens, which keeps *how much* moved but loses *where*: the
            read-out keeps location, as PCA of the frame difference does.
        motion_injection: ``"pooled"`` (official: one vector from the 8 tokens, added to every
            decoder patch) or ``"spatial"`` (CPU default: also a per-patch map, ``spatial_dim`` wide,
            linear in the tokens, so a code can paint a change at a place, as PCA components do).
        dead_code_restart: let :meth:`LatentMotionTokenizer.restart_dead_codes` re-seed codes used
            fewer than ``dead_code_threshold`` times since the last restart (VQ only).
        decoder_residual: the decoder predicts ``frame_t+dt - frame_t`` and frame t is added back
            (moto_rl's CPU default; the official decoder, ``False``, predicts the frame itself).
            Copying frame t is then the starting point, so from the first step the only way to
            lower the loss is through the motion tokens.
        target_input: what the M-Former sees of frame t+dt: ``"frame"`` (official: its features)
            or ``"difference"`` (moto_rl's CPU default: features of the normalised pixel difference
            ``frame_t+dt - frame_t``, which is zero where nothing moved, so the motion queries read
            motion from the first step instead of having to discover it).
        vq_gradient: ``"ste"`` (straight-through, official) or ``"rotation"`` (the rotation trick
            of Fifty et al. 2024: the gradient is rotated from the code's direction to the
            encoder output's, so it carries the codebook geometry; same forward values).
        quantizer: ``"vq"`` (codebook ``n_e x e_dim``) or ``"fsq"`` (finite scalar quantisation
            with ``fsq_levels``, whose product must be ``n_e``; projections ``e_dim <-> len(levels)``).
    """

    vision: VisionEncoderConfig = field(default_factory=VisionEncoderConfig)
    image_size: int = 64
    pixel_norm: str = "mae"
    num_queries: int = 8
    # M-Former
    mformer_hidden_size: int = 128
    mformer_num_layers: int = 4
    mformer_num_heads: int = 4
    mformer_intermediate_size: int = 512
    # quantizer
    quantizer: str = "vq"
    n_e: int = 128
    e_dim: int = 32
    beta: float = 0.25
    fsq_levels: Tuple[int, ...] = (8, 4, 4)
    legacy_vq_loss: bool = False
    dead_code_restart: bool = True
    vq_warmup_steps: int = 500
    z_norm: str = "batch"
    unit_init_motion_path: bool = True
    query_init: str = "readout"
    motion_injection: str = "spatial"
    spatial_dim: int = 16
    readout_dim: int = 16
    dead_code_threshold: float = 1.0
    vq_gradient: str = "ste"
    # decoder
    decoder_hidden_size: int = 128
    decoder_num_layers: int = 4
    decoder_num_heads: int = 4
    decoder_intermediate_size: int = 512
    decoder_patch_size: int = 8
    decoder_residual: bool = True
    target_input: str = "difference"
    # shared transformer details
    legacy_token_type: bool = False
    hidden_act: str = "gelu"
    layer_norm_eps: float = 1e-12
    qkv_bias: bool = True
    dropout: float = 0.0
    attention_dropout: float = 0.0
    # loss
    recon_loss_w: float = 1.0
    commit_loss_w: float = 1.0

    def __post_init__(self) -> None:
        if isinstance(self.vision, dict):
            self.vision = VisionEncoderConfig(**self.vision)
        if not isinstance(self.vision, VisionEncoderConfig):
            raise ValueError(f"vision must be a VisionEncoderConfig, got {type(self.vision).__name__}")
        self.fsq_levels = tuple(self.fsq_levels)
        positive = ("image_size", "num_queries", "mformer_hidden_size", "mformer_num_layers",
                    "mformer_num_heads", "mformer_intermediate_size", "n_e", "e_dim",
                    "decoder_hidden_size", "decoder_num_layers", "decoder_num_heads",
                    "decoder_intermediate_size", "decoder_patch_size")
        for name in positive:
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        for width, heads in (("mformer_hidden_size", "mformer_num_heads"),
                             ("decoder_hidden_size", "decoder_num_heads")):
            if getattr(self, width) % getattr(self, heads):
                raise ValueError(f"{width} {getattr(self, width)} is not divisible by "
                                 f"{heads} {getattr(self, heads)}")
        if self.image_size % self.decoder_patch_size:
            raise ValueError(f"image_size {self.image_size} is not a multiple of decoder_patch_size "
                             f"{self.decoder_patch_size}")
        if self.vision.image_size != self.image_size:
            raise ValueError(f"vision.image_size {self.vision.image_size} must equal image_size "
                             f"{self.image_size} (both frames are seen at one resolution)")
        if self.pixel_norm not in PIXEL_STATS:
            raise ValueError(f"pixel_norm must be one of {sorted(PIXEL_STATS)}, got {self.pixel_norm!r}")
        if self.vision.norm != self.pixel_norm:
            raise ValueError(f"vision.norm {self.vision.norm!r} must equal pixel_norm {self.pixel_norm!r}")
        if self.target_input not in TARGET_INPUTS:
            raise ValueError(f"target_input must be one of {TARGET_INPUTS}, got {self.target_input!r}")
        if self.target_input == "difference" and self.vision.kind == "precomputed":
            raise ValueError("target_input 'difference' needs pixels; a 'precomputed' vision encoder "
                             "only works with target_input 'frame'")
        if self.quantizer not in QUANTIZERS:
            raise ValueError(f"quantizer must be one of {QUANTIZERS}, got {self.quantizer!r}")
        if self.quantizer == "fsq":
            if not self.fsq_levels or any(not isinstance(l, int) or l < 2 for l in self.fsq_levels):
                raise ValueError(f"fsq_levels must be ints >= 2, got {self.fsq_levels!r}")
            if math.prod(self.fsq_levels) != self.n_e:
                raise ValueError(f"fsq_levels {self.fsq_levels} give {math.prod(self.fsq_levels)} codes, "
                                 f"but n_e is {self.n_e}")
        if self.vq_gradient not in VQ_GRADIENTS:
            raise ValueError(f"vq_gradient must be one of {VQ_GRADIENTS}, got {self.vq_gradient!r}")
        if self.quantizer == "fsq" and self.dead_code_restart:
            raise ValueError("dead_code_restart applies to quantizer 'vq' only (FSQ has no codebook)")
        if self.beta < 0:
            raise ValueError(f"beta must be >= 0, got {self.beta}")
        if self.motion_injection not in ("pooled", "spatial"):
            raise ValueError(f"motion_injection must be 'pooled' or 'spatial', got {self.motion_injection!r}")
        if self.query_init not in ("learned", "readout"):
            raise ValueError(f"query_init must be 'learned' or 'readout', got {self.query_init!r}")
        if self.readout_dim < 1:
            raise ValueError(f"readout_dim must be >= 1, got {self.readout_dim}")
        if self.z_norm not in ("none", "batch"):
            raise ValueError(f"z_norm must be 'none' or 'batch', got {self.z_norm!r}")
        if self.vq_warmup_steps < 0:
            raise ValueError(f"vq_warmup_steps must be >= 0, got {self.vq_warmup_steps}")
        if self.dead_code_threshold < 0:
            raise ValueError(f"dead_code_threshold must be >= 0, got {self.dead_code_threshold}")
        if self.hidden_act not in ACTIVATIONS:
            raise ValueError(f"hidden_act must be one of {ACTIVATIONS}, got {self.hidden_act!r}")
        if not 0 < self.layer_norm_eps < 1:
            raise ValueError(f"layer_norm_eps must be in (0, 1), got {self.layer_norm_eps}")
        for name in ("dropout", "attention_dropout"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ValueError(f"{name} must be in [0, 1), got {getattr(self, name)}")
        for name in ("recon_loss_w", "commit_loss_w"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")

    # ---- derived sizes ----
    @property
    def frame_tokens(self) -> int:
        """Vision tokens per frame (pooled/[CLS] + patches)."""
        return self.vision.num_tokens

    @property
    def mformer_seq_len(self) -> int:
        return self.num_queries + 2 * self.frame_tokens + 1

    @property
    def decoder_grid(self) -> int:
        return self.image_size // self.decoder_patch_size

    @property
    def decoder_num_patches(self) -> int:
        return self.decoder_grid ** 2

    # ---- presets ----
    @classmethod
    def official(cls, mae_path: Optional[str] = None, **overrides: Any) -> "TokenizerConfig":
        """Paper (Table 1) sizes: MAE-L features (1024-d, 197 tokens at 224 px, patch 16), M-Former
        768 x 4 layers x 12 heads, decoder 768 x 12 layers x 12 heads (patch 16), codebook 128 x 32.

        The vision encoder is the frozen MAE when ``mae_path`` is given, else ``"precomputed"``.
        """
        vision = VisionEncoderConfig(kind="mae" if mae_path else "precomputed", image_size=224,
                                     patch_size=16, hidden_size=1024, num_layers=0, mae_path=mae_path)
        base = dict(vision=vision, image_size=224, num_queries=8,
                    mformer_hidden_size=768, mformer_num_layers=4, mformer_num_heads=12,
                    mformer_intermediate_size=3072, n_e=128, e_dim=32, beta=0.25,
                    decoder_hidden_size=768, decoder_num_layers=12, decoder_num_heads=12,
                    decoder_intermediate_size=3072, decoder_patch_size=16, decoder_residual=False,
                    target_input="frame", legacy_token_type=True, legacy_vq_loss=True, dead_code_restart=False,
                    vq_warmup_steps=0, z_norm="none", unit_init_motion_path=False, query_init="learned",
                    motion_injection="pooled")
        return cls._with_overrides(base, overrides)

    @classmethod
    def cpu(cls, **overrides: Any) -> "TokenizerConfig":
        """CPU default for 64 x 64 frames (the dataclass defaults): about 4.2 M parameters,
        roughly 15-20 ms per frame pair for forward + backward at batch 32 on one CPU thread.

        * vision: ``"conv"`` encoder, patch 8 -> 64 patches + 1 pooled token, 128-d, 2 blocks (0.28 M);
        * M-Former: 128 wide, 4 layers, 4 heads, MLP 512; 8 + 65 + 1 + 65 = 139 tokens (0.83 M);
        * bottleneck 128 -> 128 -> 32, codebook 128 x 32, 8 queries;
        * decoder: 128 wide, 4 layers, 4 heads, MLP 512, patch 8 (64 tokens), 1x1 conv to 192
          channels + PixelShuffle(8) (0.98 M).

        ``overrides`` replace top-level fields; ``vision`` may be a dict of vision fields to change
        (``image_size`` is passed on to the vision encoder unless ``vision`` sets its own).
        """
        return cls._with_overrides({}, overrides)

    @classmethod
    def _with_overrides(cls, base: dict, overrides: dict) -> "TokenizerConfig":
        unknown = sorted(set(overrides) - {f.name for f in dataclasses.fields(cls)})
        if unknown:
            raise ValueError(f"unknown TokenizerConfig fields {unknown}")
        vision = overrides.pop("vision", None)
        v = base.get("vision", VisionEncoderConfig())
        if "image_size" in overrides:  # keep the encoder at the frame resolution
            v = dataclasses.replace(v, image_size=overrides["image_size"])
        if isinstance(vision, dict):
            v = dataclasses.replace(v, **vision)
        elif vision is not None:
            v = vision
        base["vision"] = v
        base.update(overrides)
        return cls(**base)
