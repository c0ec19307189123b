"""Load official Moto tokenizer checkpoints (``config.yaml`` + ``pytorch_model.bin``).

Every size is read from the yaml (hydra/OmegaConf format; ``_target_`` fields are checked, never
instantiated). State-dict keys are renamed to ours; the frozen ``image_encoder.*`` and
``loss_fn_lpips.*`` are dropped; anything missing, unexpected or of the wrong shape is a
``ValueError`` naming the key.
"""
from __future__ import annotations

import logging
import math
import os
import re
from typing import Any

import numpy as np
import torch

from moto_rl.errors import InputError
from moto_rl.models.pretrained import load_state_dict_strict
from moto_rl.models.tokenizer.configuration import TokenizerConfig
from moto_rl.models.vision import VisionEncoderConfig, preprocess_frames

logger = logging.getLogger(__name__)

DROPPED_PREFIXES = ("image_encoder.", "loss_fn_lpips.")

_BLOCK_RULES = [  # official HF ViTLayer names -> ours
    ("attention.attention.query.", "attn.q."),
    ("attention.attention.key.", "attn.k."),
    ("attention.attention.value.", "attn.v."),
    ("attention.output.dense.", "attn.proj."),
    ("intermediate.dense.", "mlp.fc1."),
    ("output.dense.", "mlp.fc2."),
    ("layernorm_before.", "ln_1."),
    ("layernorm_after.", "ln_2."),
]

_KEY_RULES = [  # exact official key (or prefix ending in ".") -> ours
    ("m_former.embeddings.latent_motion_token", "m_former.queries"),
    ("m_former.embeddings.sep_token", "m_former.sep_token"),
    ("m_former.embeddings.position_embeddings", "m_former.pos_emb"),
    ("m_former.embeddings.token_type_embeddings", "m_former.token_type_emb"),
    ("m_former.embeddings.projection.", "m_former.in_proj."),
    ("m_former.layernorm.", "m_former.ln_f."),
    ("vector_quantizer.embedding.", "quantizer.embedding."),
    ("vq_down_resampler.", "down."),
    ("vq_up_resampler.", "up."),
    ("decoder.transformer.embeddings.position_embeddings", "decoder.pos_emb"),
    ("decoder.transformer.embeddings.patch_embeddings.projection.", "decoder.patch_embed."),
    ("decoder.transformer.embeddings.query_pooling_layer.", "decoder.query_pool."),
    ("decoder.transformer.layernorm.", "decoder.ln_f."),
    ("decoder.decoder.0.", "decoder.head."),
]

_LAYER_RE = re.compile(r"^(m_former\.encoder|decoder\.transformer\.encoder)\.layer\.(\d+)\.(.+)$")
_LAYER_OURS = {"m_former.encoder": "m_former.blocks", "decoder.transformer.encoder": "decoder.blocks"}


def official_key_to_ours(key: str) -> str:
    """Rename one official key; keys with no rule come back unchanged (and are then 'unexpected')."""
    m = _LAYER_RE.match(key)
    if m:
        stack, idx, rest = m.groups()
        for old, new in _BLOCK_RULES:
            if rest.startswith(old):
                return f"{_LAYER_OURS[stack]}.{idx}.{new}{rest[len(old):]}"
        return key
    for old, new in _KEY_RULES:
        if key == old or (old.endswith(".") and key.startswith(old)):
            return new + key[len(old):]
    return key


def map_official_state_dict(state: dict[str, torch.Tensor]) -> tuple[dict[str, torch.Tensor], dict[str, str]]:
    """-> (state dict with our keys, {our key: official key}); frozen encoders are dropped."""
    mapped, names = {}, {}
    for key, value in state.items():
        if key.startswith(DROPPED_PREFIXES):
            continue
        ours = official_key_to_ours(key)
        if ours in mapped:
            raise InputError(f"official keys {names[ours]!r} and {key!r} both map to {ours!r}")
        mapped[ours], names[ours] = value, key
    return mapped, names


# -------------------------------------------------------------------------------------- config

def _target(node: dict, name: str, suffix: str) -> None:
    target = node.get("_target_")
    if not isinstance(target, str) or not target.split(".")[-1] == suffix:
        raise InputError(f"config.yaml: {name}._target_ must name {suffix}, got {target!r}")


def _get(node: dict, key: str, where: str) -> Any:
    if key not in node:
        raise InputError(f"config.yaml: {where} has no {key!r}")
    return node[key]


def _same(a: dict, b: dict, key: str, default: Any) -> Any:
    va, vb = a.get(key, default), b.get(key, default)
    if va != vb:
        raise InputError(f"config.yaml: m_former.config.{key}={va!r} and decoder.config.{key}={vb!r} "
                         f"differ; moto_rl uses one value for both transformers")
    return va


def config_from_official(cfg: dict, mae_path: str | None = None) -> TokenizerConfig:
    """Build a :class:`TokenizerConfig` from the parsed official ``config.yaml``."""
    if not isinstance(cfg, dict):
        raise InputError(f"config.yaml must hold a mapping, got {type(cfg).__name__}")
    _target(cfg, "<root>", "LatentMotionTokenizer")
    mf_node, dec_node = _get(cfg, "m_former", "<root>"), _get(cfg, "decoder", "<root>")
    vq, enc = _get(cfg, "vector_quantizer", "<root>"), _get(cfg, "image_encoder", "<root>")
    _target(mf_node, "m_former", "MFormer")
    _target(dec_node, "decoder", "LatentMotionDecoder")
    _target(vq, "vector_quantizer", "VectorQuantizer2")
    mf, dec = _get(mf_node, "config", "m_former"), _get(dec_node, "config", "decoder")
    _target(mf, "m_former.config", "ViTConfig")
    _target(dec, "decoder.config", "ViTConfig")

    # unsupported official options
    if mf_node.get("add_pooling_layer", False):
        raise InputError("config.yaml: m_former.add_pooling_layer=true is not supported")
    for key, want in (("query_fusion_mode", "add"), ("use_mask_token", False), ("is_io_hidden_states", False)):
        if dec_node.get(key, want) != want:
            raise InputError(f"config.yaml: decoder.{key}={dec_node[key]!r} is not supported (only {want!r})")
    if vq.get("remap") is not None:
        raise InputError(f"config.yaml: vector_quantizer.remap={vq['remap']!r} is not supported")
    if int(dec.get("num_channels", 3)) != 3:
        raise InputError(f"config.yaml: decoder.config.num_channels={dec['num_channels']} (only 3)")

    name = str(enc.get("pretrained_model_name_or_path", ""))
    if "mae" not in name.lower():
        raise InputError(f"config.yaml: image_encoder {name!r} is not an MAE; only MAE (ImageNet "
                         f"normalisation) is supported")
    queries = int(_get(mf, "query_num", "m_former.config"))
    if int(dec.get("query_num", queries)) != queries:
        raise InputError(f"config.yaml: m_former query_num {queries} != decoder query_num {dec['query_num']}")
    e_dim = int(_get(vq, "e_dim", "vector_quantizer"))
    if int(cfg.get("codebook_dim", e_dim)) != e_dim:
        raise InputError(f"config.yaml: codebook_dim {cfg['codebook_dim']} != vector_quantizer.e_dim {e_dim}")

    image_size, patch = int(_get(dec, "image_size", "decoder.config")), int(_get(dec, "patch_size", "decoder.config"))
    if int(dec.get("encoder_stride", patch)) != patch:
        raise InputError(f"config.yaml: decoder encoder_stride {dec['encoder_stride']} != patch_size {patch}")
    if "num_patches" in dec and int(dec["num_patches"]) != (image_size // patch) ** 2:
        raise InputError(f"config.yaml: decoder num_patches {dec['num_patches']} != "
                         f"(image_size / patch_size)^2 = {(image_size // patch) ** 2}")
    frame_tokens = int(_get(mf, "num_patches", "m_former.config"))
    side = math.isqrt(frame_tokens - 1)
    if side * side != frame_tokens - 1 or image_size % side:
        raise InputError(f"config.yaml: m_former num_patches {frame_tokens} is not [CLS] + a square "
                         f"grid of patches of a {image_size} px image")
    vision = VisionEncoderConfig(kind="mae" if mae_path else "precomputed", image_size=image_size,
                                 patch_size=image_size // side,
                                 hidden_size=int(_get(mf, "input_hidden_size", "m_former.config")),
                                 num_layers=0, mae_path=mae_path, norm="mae")
    if cfg.get("perceptual_loss_w", 0):
        logger.info("perceptual_loss_w=%s ignored: LPIPS is not implemented (upstream it runs under "
                    "no_grad and does not train)", cfg["perceptual_loss_w"])
    return TokenizerConfig(
        vision=vision, image_size=image_size, pixel_norm="mae", num_queries=queries,
        mformer_hidden_size=int(mf["hidden_size"]), mformer_num_layers=int(mf["num_hidden_layers"]),
        mformer_num_heads=int(mf["num_attention_heads"]), mformer_intermediate_size=int(mf["intermediate_size"]),
        quantizer="vq", n_e=int(_get(vq, "n_e", "vector_quantizer")), e_dim=e_dim,
        beta=float(vq.get("beta", 0.25)), legacy_vq_loss=bool(vq.get("legacy", True)),
        decoder_hidden_size=int(dec["hidden_size"]), decoder_num_layers=int(dec["num_hidden_layers"]),
        decoder_num_heads=int(dec["num_attention_heads"]), decoder_intermediate_size=int(dec["intermediate_size"]),
        decoder_patch_size=patch, legacy_token_type=bool(mf_node.get("legacy", True)),
        decoder_residual=False, target_input="frame", dead_code_restart=False, vq_warmup_steps=0, z_norm="none", unit_init_motion_path=False, query_init="learned", motion_injection="pooled",
        hidden_act=str(_same(mf, dec, "hidden_act", "gelu")),
        layer_norm_eps=float(_same(mf, dec, "layer_norm_eps", 1e-12)),
        qkv_bias=bool(_same(mf, dec, "qkv_bias", True)),
        dropout=float(_same(mf, dec, "hidden_dropout_prob", 0.0)),
        attention_dropout=float(_same(mf, dec, "attention_probs_dropout_prob", 0.0)),
        recon_loss_w=float(cfg.get("recon_loss_w", 1.0)), commit_loss_w=float(cfg.get("commit_loss_w", 1.0)),
    )


# -------------------------------------------------------------------------------------- loading

def load_official(directory: str | os.PathLike, mae_path: str | None = None,
                  device: str | torch.device = "cpu"):
    """Official folder -> :class:`LatentMotionTokenizer` in eval mode."""
    from moto_rl.models.tokenizer.modeling import LatentMotionTokenizer

    from moto_rl.models.pretrained import read_official_folder

    raw, state, w_path = read_official_folder(directory)
    config = config_from_official(raw, mae_path=mae_path)
    model = LatentMotionTokenizer(config)
    load_official_state_dict(model, state, source=str(w_path))
    return model.to(device).eval()


def load_official_state_dict(model, state: dict[str, torch.Tensor], source: str = "state dict") -> None:
    """Map official keys and load strictly; errors name our key and the official one."""
    mapped, names = map_official_state_dict(state)
    own = model.state_dict()
    # our training-only buffers (code usage counters) are not in official checkpoints
    for key in ("quantizer.usage",):
        if key in own and key not in mapped:
            mapped[key] = torch.zeros_like(own[key])
    try:
        load_state_dict_strict(model, mapped, source=source, skip_prefixes=model._skip_prefixes())
    except ValueError as err:
        ours_to_official = {**{k: official_name(k) for k in own}, **names}
        involved = [f"{k} <-> {v}" for k, v in sorted(ours_to_official.items())
                    if k != v and re.search(rf"'{re.escape(k)}'|\b{re.escape(k)}:", str(err))]
        hint = f" | official names: {'; '.join(involved)}" if involved else ""
        raise InputError(f"{err}{hint}") from None


def official_name(ours: str) -> str:
    """Inverse of :func:`official_key_to_ours` (for messages and export)."""
    m = re.match(r"^(m_former|decoder)\.blocks\.(\d+)\.(.+)$", ours)
    if m:
        stack, idx, rest = m.groups()
        prefix = "m_former.encoder" if stack == "m_former" else "decoder.transformer.encoder"
        for old, new in _BLOCK_RULES:
            if rest.startswith(new):
                return f"{prefix}.layer.{idx}.{old}{rest[len(new):]}"
        return ours
    for old, new in _KEY_RULES:
        if ours == new or (new.endswith(".") and ours.startswith(new)):
            return old + ours[len(new):]
    return ours


def official_pixel_values(frames: np.ndarray | torch.Tensor, image_size: int) -> torch.Tensor:
    """The official eval-mode ``RGB_PreProcessor`` with MAE statistics (no resize: sizes must match)."""
    return preprocess_frames(frames, image_size, norm="mae")
