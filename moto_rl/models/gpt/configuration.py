"""Configuration of Moto-GPT: sizes, token layout, heads, losses and the nested encoders."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from moto_rl.models.text_encoder import TextEncoderConfig
from moto_rl.models.vision import VisionEncoderConfig

ACTIVATIONS = ("relu", "gelu")
GRIPPER_LOSSES = ("bce", "smooth_l1")
MINILM_DIM = 384  # all-MiniLM-L6-v2 hidden size


def _as_config(value: Any, cls: type, name: str) -> Any:
    if isinstance(value, cls):
        return value
    if isinstance(value, dict):
        allowed = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(value) - allowed)
        if unknown:
            raise ValueError(f"unknown {name} fields {unknown}; allowed: {sorted(allowed)}")
        return cls(**value)
    raise ValueError(f"{name} must be a {cls.__name__} or a dict, got {type(value).__name__}")


@dataclass
class MotoGPTConfig:
    """Moto-GPT hyper-parameters. Defaults are the CPU preset (see :meth:`cpu`).

    Token layout (no positional embeddings unless asked for; order comes from causality):
    ``[lang (L) | patches (P) | obs (1)]`` then, for each timestep ``t < T``,
    ``[motion query | per_latent_motion_len motion tokens | chunk_size action queries]``.

    Attributes:
        n_layer, n_head, n_embd: GPT-2 trunk size (pre-LN, MLP width 4 * n_embd).
        dropout: one rate for embeddings, attention weights and residual branches.
        activation: MLP non-linearity (official: ``"relu"``).
        layer_norm_eps: eps of every LayerNorm (GPT-2 and ``embed_ln``: 1e-5).
        sequence_length: the most timesteps T a sequence may hold.
        per_latent_motion_len: motion tokens per timestep (8).
        codebook_size: motion-token vocabulary (128).
        chunk_size: action queries (predicted actions) per timestep.
        act_dim: action size: ``act_dim - 1`` arm dims and one gripper dim.
        latent_motion_pred, act_pred: which heads (and token groups) exist.
        mask_latent_motion_probability: chance, per (sample, timestep), that the action queries
            may not read that timestep's motion tokens (official pre-training: 0.5; at inference
            the official scripts set 0.0 or 1.0).
        img_feat_dim, patch_feat_dim: vision feature width of the obs / patch tokens.
        lang_feat_dim: language feature width.
        use_timestep_embedding: learned per-timestep embedding added to every step token.
        use_motion_pos_embedding: learned embedding per slot (query + motion tokens) in a step.
        gripper_loss: ``"bce"`` (binary gripper, raw-logit head) or ``"smooth_l1"``.
        arm_loss_weight, gripper_loss_weight, motion_loss_weight: total-loss weights.
        vision: the vision encoder (``"conv"`` trainable, ``"mae"`` frozen, ``"precomputed"``).
        text: the frozen language encoder (``"minilm"``, ``"t5"``, ``"precomputed"``).
    """

    n_layer: int = 4
    n_head: int = 4
    n_embd: int = 256
    dropout: float = 0.1
    activation: str = "relu"
    layer_norm_eps: float = 1e-5
    sequence_length: int = 8
    per_latent_motion_len: int = 8
    codebook_size: int = 128
    chunk_size: int = 5
    act_dim: int = 7
    latent_motion_pred: bool = True
    act_pred: bool = True
    mask_latent_motion_probability: float = 0.5
    img_feat_dim: int = 128
    patch_feat_dim: int = 128
    lang_feat_dim: int = MINILM_DIM
    use_timestep_embedding: bool = False
    use_motion_pos_embedding: bool = False
    gripper_loss: str = "bce"
    arm_loss_weight: float = 100.0
    gripper_loss_weight: float = 1.0
    motion_loss_weight: float = 1.0
    vision: VisionEncoderConfig = field(default_factory=lambda: VisionEncoderConfig(
        kind="conv", image_size=64, patch_size=16, hidden_size=128, num_layers=2))
    text: TextEncoderConfig = field(default_factory=TextEncoderConfig)

    def __post_init__(self) -> None:
        self.vision = _as_config(self.vision, VisionEncoderConfig, "vision")
        self.text = _as_config(self.text, TextEncoderConfig, "text")
        for name in ("n_layer", "n_head", "n_embd", "sequence_length", "per_latent_motion_len",
                     "codebook_size", "chunk_size", "img_feat_dim", "patch_feat_dim", "lang_feat_dim"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        if self.n_embd % self.n_head:
            raise ValueError(f"n_embd {self.n_embd} is not divisible by n_head {self.n_head}")
        if self.n_embd < 2:
            raise ValueError(f"n_embd must be >= 2 (the action MLP is n_embd // 2 wide), got {self.n_embd}")
        if not isinstance(self.act_dim, int) or self.act_dim < 2:
            raise ValueError(f"act_dim must be an int >= 2 (arm dims + 1 gripper), got {self.act_dim!r}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout}")
        if not 0.0 <= self.mask_latent_motion_probability <= 1.0:
            raise ValueError(f"mask_latent_motion_probability must be in [0, 1], got "
                             f"{self.mask_latent_motion_probability}")
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {ACTIVATIONS}, got {self.activation!r}")
        if self.gripper_loss not in GRIPPER_LOSSES:
            raise ValueError(f"gripper_loss must be one of {GRIPPER_LOSSES}, got {self.gripper_loss!r}")
        if not (self.latent_motion_pred or self.act_pred):
            raise ValueError("at least one of latent_motion_pred and act_pred must be True")
        if self.layer_norm_eps <= 0:
            raise ValueError(f"layer_norm_eps must be > 0, got {self.layer_norm_eps}")
        # The token stream takes the obs token and the patches from one (B, 1 + P, D) tensor.
        if self.img_feat_dim != self.patch_feat_dim:
            raise ValueError(f"img_feat_dim ({self.img_feat_dim}) must equal patch_feat_dim "
                             f"({self.patch_feat_dim}): both come from one vision feature tensor")
        if self.vision.hidden_size != self.img_feat_dim:
            raise ValueError(f"vision.hidden_size ({self.vision.hidden_size}) must equal "
                             f"img_feat_dim ({self.img_feat_dim})")
        if self.text.kind == "minilm" and not self.text.path and self.lang_feat_dim != MINILM_DIM:
            raise ValueError(f"text kind 'minilm' gives {MINILM_DIM}-d features but lang_feat_dim "
                             f"is {self.lang_feat_dim}")

    # ------------------------------------------------------------------ derived sizes
    @property
    def arm_dim(self) -> int:
        return self.act_dim - 1

    @property
    def head_dim(self) -> int:
        return self.n_embd // self.n_head

    @property
    def num_patches(self) -> int:
        return self.vision.num_patches

    @property
    def motion_slots(self) -> int:
        """Tokens per timestep used for motion: the query plus the motion tokens (0 without motion)."""
        return 1 + self.per_latent_motion_len if self.latent_motion_pred else 0

    @property
    def action_slots(self) -> int:
        return self.chunk_size if self.act_pred else 0

    # ------------------------------------------------------------------ presets
    @classmethod
    def cpu(cls, **overrides: Any) -> "MotoGPTConfig":
        """CPU default: 4 layers x 256 (4 heads), conv vision encoder (64x64 px, 4x4 patches,
        128-d), frozen MiniLM text (384-d), T = 8 timesteps of 8 motion tokens, chunk 5.
        4.13 M trainable parameters (3.16 M transformer, 0.68 M conv encoder, 0.29 M the rest);
        the frozen MiniLM (22.7 M) is not counted and not saved."""
        return cls(**overrides)

    @classmethod
    def official(cls, t5_path: str | None = None, mae_path: str | None = None,
                 **overrides: Any) -> "MotoGPTConfig":
        """The official Moto-GPT size: 12 layers x 768 (12 heads), ReLU, dropout 0.1, MAE-L
        features (1024-d, 224 px, 16 px patches), T5-base language features (768-d),
        sequence_length 2, chunk_size 5. The encoders are ``"precomputed"`` unless paths are given."""
        vision = VisionEncoderConfig(kind="mae" if mae_path else "precomputed", image_size=224,
                                     patch_size=16, hidden_size=1024, mae_path=mae_path)
        text = TextEncoderConfig(kind="t5" if t5_path else "precomputed", path=t5_path)
        base: dict[str, Any] = dict(n_layer=12, n_head=12, n_embd=768, dropout=0.1, activation="relu",
                                    sequence_length=2, chunk_size=5, act_dim=7, img_feat_dim=1024,
                                    patch_feat_dim=1024, lang_feat_dim=768, vision=vision, text=text)
        base.update(overrides)
        return cls(**base)
