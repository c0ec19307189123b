"""Load official Moto-GPT checkpoints (``config.yaml`` + ``pytorch_model.bin``) into :class:`MotoGPT`.

Every size is read from the yaml (the hydra ``_target_`` fields are ignored). The GPT-2 ``Conv1D``
weights are stored (in, out) and are transposed into ``nn.Linear`` (out, in). The causal buffers
``attn.bias`` / ``attn.masked_bias`` and the unused ``wte`` are checked and dropped. Any missing or
unexpected key and any shape mismatch raises a ``ValueError`` that names it.
"""
from __future__ import annotations

import logging
import math
import os
from typing import TYPE_CHECKING, Any

import torch

from moto_rl.errors import InputError
from moto_rl.models.gpt.configuration import MotoGPTConfig
from moto_rl.models.pretrained import load_state_dict_strict
from moto_rl.models.text_encoder import TextEncoderConfig
from moto_rl.models.vision import VisionEncoderConfig

if TYPE_CHECKING:
    from moto_rl.models.gpt.modeling import MotoGPT

logger = logging.getLogger(__name__)

GPT_PREFIX = "model_causal_transformer."
FROZEN_PREFIXES = ("model_lang.", "model_vision.")  # never in official checkpoints; ignored if present
CONV1D = ("attn.c_attn.weight", "attn.c_proj.weight", "mlp.c_fc.weight", "mlp.c_proj.weight")

# official name -> our name (outside the GPT-2 trunk)
_RENAMES = {
    "embed_condition.weight": "embed_condition",
    "embed_latent_motion.weight": "embed_motion.weight",
    "latent_motion_queries.weight": "motion_query",
    "pred_latent_motion_head.weight": "motion_head.weight",
    "action_queries.weight": "action_query",
    "action_chunk_queries.weight": "action_chunk_queries",
    "embed_timestep.weight": "embed_timestep",
    "embed_latent_motion_pos.weight": "embed_motion_pos",
    "pred_act_mlps.0.weight": "action_mlp.0.weight", "pred_act_mlps.0.bias": "action_mlp.0.bias",
    "pred_act_mlps.1.weight": "action_mlp.1.weight", "pred_act_mlps.1.bias": "action_mlp.1.bias",
    "pred_arm_act.weight": "arm_head.weight", "pred_arm_act.bias": "arm_head.bias",
    "pred_gripper_act.weight": "gripper_head.weight", "pred_gripper_act.bias": "gripper_head.bias",
}
_SAME = ("embed_lang.", "embed_img.", "embed_patch.", "embed_ln.")


def _require(cfg: dict[str, Any], key: str, where: str) -> Any:
    if key not in cfg:
        raise InputError(f"official config {where} has no {key!r}")
    return cfg[key]


def config_from_official(raw: dict[str, Any], text: TextEncoderConfig | None = None,
                         vision: VisionEncoderConfig | None = None, **overrides: Any) -> MotoGPTConfig:
    """Translate an official Moto-GPT ``config.yaml`` dict into a :class:`MotoGPTConfig`."""
    where = "config.yaml"
    gpt = _require(_require(raw, "model_causal_transformer", where), "config", "model_causal_transformer")
    n_embd = int(_require(gpt, "n_embd", "model_causal_transformer.config"))
    hidden = int(raw.get("hidden_size", n_embd))
    if hidden != n_embd:
        raise InputError(f"official hidden_size {hidden} differs from the GPT n_embd {n_embd}")
    if raw.get("pred_discrete_arm_action", False):
        raise InputError("pred_discrete_arm_action=True checkpoints are not supported")
    mv = raw.get("model_vision") or {}
    if not mv.get("use_obs_feature", True):
        raise InputError("model_vision.use_obs_feature=False (no obs token) is not supported")
    img_dim, patch_dim = int(_require(raw, "img_feat_dim", where)), int(_require(raw, "patch_feat_dim", where))
    if vision is None:
        # Official: MAE-L, 224 px, 16 px patches (196 + [CLS]). A stub may state its token count.
        n_tokens = int(mv.get("num_tokens", 197))
        grid = math.isqrt(n_tokens - 1)
        if grid * grid != n_tokens - 1:
            raise InputError(f"model_vision.num_tokens {n_tokens} is not 1 + a square number of patches")
        vision = VisionEncoderConfig(kind="precomputed", image_size=16 * grid, patch_size=16, hidden_size=img_dim)
    if text is None:
        text = TextEncoderConfig(kind="precomputed")
    dropout = gpt.get("dropout", gpt.get("resid_pdrop", 0.1))
    values: dict[str, Any] = dict(
        n_layer=int(_require(gpt, "n_layer", "model_causal_transformer.config")),
        n_head=int(_require(gpt, "n_head", "model_causal_transformer.config")),
        n_embd=n_embd,
        dropout=float(dropout),
        activation=str(gpt.get("activation_function", "gelu_new")),
        layer_norm_eps=float(gpt.get("layer_norm_epsilon", 1e-5)),
        sequence_length=int(_require(raw, "sequence_length", where)),
        per_latent_motion_len=int(_require(raw, "per_latent_motion_len", where)),
        codebook_size=int(_require(raw, "latent_motion_codebook_size", where)),
        chunk_size=int(_require(raw, "chunk_size", where)),
        act_dim=int(_require(raw, "act_dim", where)),
        latent_motion_pred=bool(_require(raw, "latent_motion_pred", where)),
        act_pred=bool(_require(raw, "act_pred", where)),
        mask_latent_motion_probability=float(raw.get("mask_latent_motion_probability", 0.0)),
        img_feat_dim=img_dim, patch_feat_dim=patch_dim,
        lang_feat_dim=int(_require(raw, "lang_feat_dim", where)),
        use_timestep_embedding=bool(raw.get("use_timestep_embedding", False)),
        use_motion_pos_embedding=bool(raw.get("use_latent_motion_pos_embedding", False)),
        vision=vision, text=text,
    )
    if values["activation"] not in ("relu", "gelu"):
        raise InputError(f"official activation_function {values['activation']!r} is not supported "
                         f"(relu or gelu)")
    values.update(overrides)
    return MotoGPTConfig(**values)


def official_name(key: str) -> str:
    """Our state-dict key -> the official one (for error messages)."""
    if key.startswith("transformer."):
        return GPT_PREFIX + key[len("transformer."):]
    reverse = {ours: theirs for theirs, ours in _RENAMES.items()}
    return reverse.get(key, key)


def convert_official_state_dict(state: dict[str, torch.Tensor], config: MotoGPTConfig) -> dict[str, torch.Tensor]:
    """Official key names and layouts -> ours. Raises ``ValueError`` on keys it does not know."""
    out: dict[str, torch.Tensor] = {}
    unknown: list[str] = []
    bad: list[str] = []
    c = config.n_embd
    for key, value in state.items():
        if key.startswith(FROZEN_PREFIXES):
            continue  # frozen encoders: rebuilt from their own source
        if key.startswith(GPT_PREFIX):
            sub = key[len(GPT_PREFIX):]
            if sub == "wte.weight":  # unused word embedding of GPT2Model
                if value.ndim != 2 or value.shape[1] != c:
                    bad.append(f"{key}: {tuple(value.shape)}, expected (vocab, {c})")
                continue
            if sub.endswith(".attn.bias"):  # lower-triangular causal buffer (1, 1, n_pos, n_pos)
                if value.ndim != 4 or value.shape[-1] != value.shape[-2] or value.shape[:2] != (1, 1):
                    bad.append(f"{key}: {tuple(value.shape)}, expected (1, 1, n_positions, n_positions)")
                continue
            if sub.endswith(".attn.masked_bias"):
                if value.numel() != 1:
                    bad.append(f"{key}: {tuple(value.shape)}, expected a scalar")
                continue
            if sub.endswith(CONV1D):
                if value.ndim != 2:
                    bad.append(f"{key}: {tuple(value.shape)}, expected a 2-d Conv1D weight")
                    continue
                value = value.t().contiguous()  # Conv1D (in, out) -> Linear (out, in)
            out["transformer." + sub] = value
        elif key in _RENAMES:
            out[_RENAMES[key]] = value
        elif key.startswith(_SAME):
            out[key] = value
        else:
            unknown.append(key)
    if unknown or bad:
        parts = []
        if unknown:
            parts.append(f"unexpected keys {sorted(unknown)}")
        if bad:
            parts.append("bad shapes: " + "; ".join(bad))
        raise InputError("official Moto-GPT checkpoint: " + " | ".join(parts))
    return out


def _check_buffers(state: dict[str, torch.Tensor], config: MotoGPTConfig) -> None:
    """The causal buffers must exist for every layer (they are persistent in the official code)."""
    missing = [f"{GPT_PREFIX}h.{i}.attn.{name}" for i in range(config.n_layer)
               for name in ("bias", "masked_bias") if f"{GPT_PREFIX}h.{i}.attn.{name}" not in state]
    if f"{GPT_PREFIX}wte.weight" not in state:
        missing.append(f"{GPT_PREFIX}wte.weight")
    if missing:
        raise InputError(f"official Moto-GPT checkpoint: missing keys {missing}")


def load_official(cls: type["MotoGPT"], directory: str | os.PathLike, text: TextEncoderConfig | None = None,
                  vision: VisionEncoderConfig | None = None, device: str | torch.device = "cpu",
                  **overrides: Any) -> "MotoGPT":
    """Build a MotoGPT from an official folder; encoders are ``"precomputed"`` unless given."""
    from moto_rl.models.pretrained import read_official_folder

    raw, state, w_path = read_official_folder(directory)
    config = config_from_official(raw, text=text, vision=vision, **overrides)
    _check_buffers(state, config)
    n_tokens = config.num_patches + 1 + config.sequence_length * (config.motion_slots + config.action_slots)
    n_pos = state[f"{GPT_PREFIX}h.0.attn.bias"].shape[-1]
    if n_pos < n_tokens:
        logger.warning("official causal buffer covers %d positions, fewer than the %d prompt+step "
                       "tokens (before language); the official model cannot run such sequences", n_pos, n_tokens)
    model = cls(config)
    converted = convert_official_state_dict(state, config)
    own = {k for k in model.state_dict() if not k.startswith(cls._skip_prefixes())}
    missing = sorted(official_name(k) for k in own - set(converted))
    if missing:
        raise InputError(f"official Moto-GPT checkpoint {w_path}: missing keys {missing}")
    load_state_dict_strict(model, converted, source=str(w_path),
                           skip_prefixes=cls._skip_prefixes())
    logger.info("loaded official Moto-GPT from %s (%d layers x %d)", directory, config.n_layer, config.n_embd)
    return model.to(device).eval()
