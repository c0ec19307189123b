"""Moto-GPT: a causal transformer over [instruction, first frame, latent motion tokens, action queries].

Each timestep holds ``[motion query | 8 motion tokens | chunk action queries]`` after a prompt of
``[language tokens | patch tokens | obs token]``. The motion head predicts motion token k from
the hidden state of the slot before it (the query predicts the first), the action heads read the
action queries. See :mod:`moto_rl.models.gpt.masks` for who may attend to whom.

Example:
    >>> import torch
    >>> from moto_rl.models.gpt import MotoGPT, MotoGPTConfig
    >>> cfg = MotoGPTConfig.cpu(n_layer=1, n_embd=32, n_head=2, sequence_length=2,
    ...                         text={"kind": "precomputed"}, lang_feat_dim=16)
    >>> model = MotoGPT(cfg).eval()
    >>> frames = torch.zeros(2, 64, 64, 3, dtype=torch.uint8)
    >>> lang = torch.randn(2, 5, 16)
    >>> ids = torch.randint(0, 128, (2, 2, 8))
    >>> model.log_prob(frames, lang_features=lang, latent_motion_ids=ids).shape
    torch.Size([2, 2, 8])
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from moto_rl.models.gpt.configuration import MotoGPTConfig
from moto_rl.models.gpt.masks import (TokenLayout, additive_mask, build_attention_mask, causal_mask,
                                      sample_action_motion_mask)
from moto_rl.models.gpt.transformer import Transformer
from moto_rl.models.pretrained import PretrainedMixin
from moto_rl.models.text_encoder import TextEncoder
from moto_rl.models.vision import VisionEncoder, preprocess_frames

logger = logging.getLogger(__name__)

Frames = np.ndarray | torch.Tensor


@dataclass
class MotoGPTOutput:
    """What :meth:`MotoGPT.forward` returns. Losses are ``None`` when their targets are missing."""

    motion_logits: torch.Tensor | None  # (B, T, 8, V): [b, t, j] predicts ids[b, t, j]
    arm_action_preds: torch.Tensor | None  # (B, T, chunk, act_dim - 1)
    gripper_action_preds: torch.Tensor | None  # (B, T, chunk, 1), a raw logit for "bce"
    loss: torch.Tensor | None  # weighted sum of the losses below
    loss_motion: torch.Tensor | None
    loss_arm: torch.Tensor | None
    loss_gripper: torch.Tensor | None
    last_hidden_state: torch.Tensor  # (B, N, C) after ln_f
    inputs_embeds: torch.Tensor  # (B, N, C) after embed_ln, the transformer input
    attention_mask: torch.Tensor  # (B, 1, N, N) 0/1 visibility (not causal)


@dataclass
class GreedyDecodeOutput:
    """What :meth:`MotoGPT.official_greedy_decode` returns."""

    ids: torch.Tensor  # (B, T, 8) long
    step_logits: torch.Tensor  # (B, T, 8, V): the head output at greedy step j
    arm_action_preds: torch.Tensor | None  # from the last pass
    gripper_action_preds: torch.Tensor | None


def masked_loss(loss: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Official ``masked_loss``: ``sum(loss * mask) / sum(mask) / prod(trailing dims)``.

    ``loss`` is unreduced with the target's shape; ``mask`` covers its leading dims.
    """
    trailing = math.prod(loss.shape[mask.ndim:])
    m = mask.to(loss.dtype).reshape(*mask.shape, *([1] * (loss.ndim - mask.ndim)))
    return (loss * m).sum() / mask.to(loss.dtype).sum().clamp_min(1e-12) / trailing


class MotoGPT(nn.Module, PretrainedMixin):
    """Moto-GPT with teacher-forced scoring, KV-cached generation and the action heads."""

    config_class = MotoGPTConfig

    def __init__(self, config: MotoGPTConfig) -> None:
        super().__init__()
        self.config = config
        c = config.n_embd
        # Encoders. Frozen ones live under prefixes that checkpoints skip (see _skip_prefixes).
        self.text_encoder = TextEncoder(config.text)
        vision = VisionEncoder(config.vision)
        if vision.is_frozen:
            self.frozen_vision_encoder = vision
        else:
            self.vision_encoder = vision
        enc_dim = self.text_encoder.feature_dim
        if enc_dim is not None and enc_dim != config.lang_feat_dim:
            raise ValueError(f"the {config.text.kind} text encoder gives {enc_dim}-d features but "
                             f"lang_feat_dim is {config.lang_feat_dim}")

        self.transformer = Transformer(config.n_layer, c, config.n_head, config.dropout,
                                       config.activation, config.layer_norm_eps)
        # Prompt embeddings.
        self.embed_lang = nn.Linear(config.lang_feat_dim, c)
        self.embed_patch = nn.Linear(config.patch_feat_dim, c)
        self.embed_img = nn.Linear(config.img_feat_dim, c)
        self.embed_condition = nn.Parameter(torch.zeros(1, c))  # added to every prompt token
        self.embed_ln = nn.LayerNorm(c, eps=config.layer_norm_eps)  # over the whole sequence
        if config.use_timestep_embedding:
            self.embed_timestep = nn.Parameter(torch.zeros(config.sequence_length, c))
        if config.latent_motion_pred:
            self.embed_motion = nn.Embedding(config.codebook_size, c)
            self.motion_query = nn.Parameter(torch.zeros(1, c))
            self.motion_head = nn.Linear(c, config.codebook_size, bias=False)
            if config.use_motion_pos_embedding:
                self.embed_motion_pos = nn.Parameter(torch.zeros(config.motion_slots, c))
        if config.act_pred:
            self.action_query = nn.Parameter(torch.zeros(1, c))
            self.action_chunk_queries = nn.Parameter(torch.zeros(config.sequence_length * config.chunk_size, c))
            # Official quirk kept: no activation between or after the two Linear layers.
            self.action_mlp = nn.Sequential(nn.Linear(c, c // 2), nn.Linear(c // 2, c // 2))
            self.arm_head = nn.Linear(c // 2, config.arm_dim)
            self.gripper_head = nn.Linear(c // 2, 1)
        self._init_weights()

    # ------------------------------------------------------------------ setup helpers
    def _init_weights(self) -> None:
        for name, module in self.named_modules():
            if name.startswith(self._skip_prefixes()) or name.startswith("vision_encoder"):
                continue
            if isinstance(module, (nn.Linear, nn.Embedding)):
                nn.init.normal_(module.weight, mean=0.0, std=0.02)
                if getattr(module, "bias", None) is not None:
                    nn.init.zeros_(module.bias)
        for pname, p in self.transformer.named_parameters():
            if pname.endswith("c_proj.weight"):  # GPT-2: scale residual projections by depth
                nn.init.normal_(p, mean=0.0, std=0.02 / math.sqrt(2 * self.config.n_layer))
        for pname in ("embed_condition", "motion_query", "action_query"):
            if hasattr(self, pname):
                nn.init.normal_(getattr(self, pname), mean=0.0, std=0.02)

    @classmethod
    def _skip_prefixes(cls) -> tuple[str, ...]:
        return ("text_encoder.", "frozen_vision_encoder.")

    @property
    def vision(self) -> VisionEncoder:
        return self.frozen_vision_encoder if hasattr(self, "frozen_vision_encoder") else self.vision_encoder

    @property
    def device(self) -> torch.device:
        return self.embed_ln.weight.device

    def num_parameters(self, trainable_only: bool = True) -> int:
        return sum(p.numel() for p in self.parameters() if p.requires_grad or not trainable_only)

    # ------------------------------------------------------------------ inputs
    def encode_frames(self, frames: Frames) -> torch.Tensor:
        """uint8 first/context frames (B, H, W, 3) -> vision features (B, 1 + P, D)."""
        if not self.vision.takes_pixels:
            raise ValueError("the vision encoder is 'precomputed': pass vision_features "
                             "(B, 1 + P, D) instead of first_frames")
        cfg = self.config
        return self.vision(preprocess_frames(frames, cfg.vision.image_size, cfg.vision.norm, device=self.device))

    def encode_condition(self, first_frames: Frames | None = None, instructions: list[str] | None = None,
                         *, vision_features: torch.Tensor | None = None,
                         lang_features: torch.Tensor | None = None,
                         lang_mask: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Resolve the prompt inputs -> (vision (B, 1+P, D), lang (B, L, D_l), lang_mask (B, L) long)."""
        cfg, dev = self.config, self.device
        if vision_features is None:
            if first_frames is None:
                raise ValueError("Moto-GPT needs the first frame: pass first_frames (uint8 "
                                 "(B, H, W, 3)) or vision_features (B, 1 + P, D)")
            vision_features = self.encode_frames(first_frames)  # (B, 1 + P, D)
        elif first_frames is not None:
            raise ValueError("pass either first_frames or vision_features, not both")
        self.vision.check_features(vision_features, "vision_features")
        vision_features = vision_features.to(device=dev, dtype=self.embed_ln.weight.dtype)

        if lang_features is None:
            if instructions is None:
                raise ValueError("Moto-GPT needs the instruction: pass instructions (list[str]) or "
                                 "lang_features (B, L, D) with lang_mask (B, L)")
            if lang_mask is not None:
                raise ValueError("lang_mask goes with lang_features, not with instructions")
            lang_features, lang_mask = self.text_encoder.encode(list(instructions))
        elif instructions is not None:
            raise ValueError("pass either instructions or lang_features, not both")
        if lang_features.ndim != 3 or lang_features.shape[-1] != cfg.lang_feat_dim \
                or not torch.is_floating_point(lang_features):
            raise ValueError(f"lang_features must be float (B, L, {cfg.lang_feat_dim}), got "
                             f"{tuple(lang_features.shape)} {lang_features.dtype}")
        b, n_lang = lang_features.shape[:2]
        if lang_mask is None:
            lang_mask = torch.ones(b, n_lang, dtype=torch.long, device=dev)
        if tuple(lang_mask.shape) != (b, n_lang):
            raise ValueError(f"lang_mask must be (B, L) = {(b, n_lang)}, got {tuple(lang_mask.shape)}")
        if vision_features.shape[0] != b:
            raise ValueError(f"batch sizes differ: vision {vision_features.shape[0]}, language {b}")
        return vision_features, lang_features.to(device=dev, dtype=vision_features.dtype), lang_mask.to(dev).long()

    def check_ids(self, ids: torch.Tensor, batch_size: int, name: str = "latent_motion_ids") -> torch.Tensor:
        """Validate motion ids (B, T, per_latent_motion_len) in [0, codebook_size)."""
        cfg = self.config
        if not isinstance(ids, torch.Tensor):
            ids = torch.as_tensor(ids)
        if ids.dtype.is_floating_point or ids.dtype == torch.bool or ids.is_complex():
            raise ValueError(f"{name} must be an integer tensor, got {ids.dtype}")
        if ids.ndim != 3 or ids.shape[0] != batch_size or ids.shape[2] != cfg.per_latent_motion_len:
            raise ValueError(f"{name} must be (B, T, {cfg.per_latent_motion_len}) with B = {batch_size}, "
                             f"got {tuple(ids.shape)}")
        if not 1 <= ids.shape[1] <= cfg.sequence_length:
            raise ValueError(f"{name} has T = {ids.shape[1]} timesteps; this model takes 1 to "
                             f"sequence_length = {cfg.sequence_length}")
        bad = (ids < 0) | (ids >= cfg.codebook_size)
        if bad.any():
            value = int(ids[bad][0])
            raise ValueError(f"{name} holds {value}, outside the codebook range [0, {cfg.codebook_size})")
        return ids.to(self.device).long()

    # ------------------------------------------------------------------ embeddings
    def prompt_tokens(self, vision_features: torch.Tensor, lang_features: torch.Tensor) -> torch.Tensor:
        """(B, 1+P, D), (B, L, D_l) -> pre-LN prompt tokens (B, L + P + 1, C): lang, patches, obs."""
        lang = self.embed_lang(lang_features)  # (B, L, C)
        patches = self.embed_patch(vision_features[:, 1:])  # (B, P, C)
        obs = self.embed_img(vision_features[:, :1])  # (B, 1, C)
        return torch.cat([lang, patches, obs], dim=1) + self.embed_condition

    def step_tokens(self, ids: torch.Tensor | None, steps: int, t0: int = 0,
                    include_actions: bool = True) -> torch.Tensor:
        """Pre-LN tokens of timesteps t0 .. t0+steps-1 -> (B, steps, S, C).

        ``ids`` (B, steps, 8) fill the motion slots (``None`` only without motion prediction).
        """
        cfg, c = self.config, self.config.n_embd
        parts = []
        b = ids.shape[0] if ids is not None else 1
        if cfg.latent_motion_pred:
            query = self.motion_query.view(1, 1, 1, c).expand(b, steps, 1, c)
            motion = torch.cat([query, self.embed_motion(ids)], dim=2)  # (B, steps, 1 + 8, C)
            if cfg.use_motion_pos_embedding:
                motion = motion + self.embed_motion_pos
            parts.append(motion)
        if cfg.act_pred and include_actions:
            rows = self.action_chunk_queries[t0 * cfg.chunk_size:(t0 + steps) * cfg.chunk_size]
            act = (rows + self.action_query).view(1, steps, cfg.chunk_size, c)
            parts.append(act.expand(b, -1, -1, -1))  # (B, steps, chunk, C)
        tokens = torch.cat(parts, dim=2)  # (B, steps, S, C)
        if cfg.use_timestep_embedding:
            tokens = tokens + self.embed_timestep[t0:t0 + steps].view(1, steps, 1, c)
        return tokens

    def layout(self, n_lang: int, steps: int, include_actions: bool = True) -> TokenLayout:
        cfg = self.config
        return TokenLayout(n_lang=n_lang, n_patch=cfg.num_patches, steps=steps,
                           motion_slots=cfg.motion_slots,
                           action_slots=cfg.action_slots if include_actions else 0)

    def run_transformer(self, inputs_embeds: torch.Tensor, vis: torch.Tensor) -> torch.Tensor:
        """Full (uncached) pass: inputs (B, N, C), visibility (B, 1, N, N) -> hidden (B, N, C)."""
        n = inputs_embeds.shape[1]
        causal = causal_mask(n, n, device=inputs_embeds.device)
        return self.transformer(inputs_embeds, additive_mask(vis), causal)

    def _sequence(self, vision_features, lang_features, lang_mask, ids, steps, latent_mask,
                  mask_action_to_motion, include_actions):
        """Embed and mask a full teacher-forced sequence -> (inputs (B, N, C), vis, layout)."""
        layout = self.layout(lang_features.shape[1], steps, include_actions)
        prompt = self.prompt_tokens(vision_features, lang_features)  # (B, n_cond, C)
        step = self.step_tokens(ids, steps, 0, include_actions)  # (B, T, S, C)
        b = prompt.shape[0]
        x = torch.cat([prompt, step.expand(b, -1, -1, -1).reshape(b, -1, self.config.n_embd)], dim=1)
        vis = build_attention_mask(lang_mask, latent_mask, mask_action_to_motion, layout)
        return self.embed_ln(x), vis, layout

    def _heads(self, h: torch.Tensor, layout: TokenLayout):
        """Hidden (B, N, C) -> motion logits (B, T, 8, V), arm (B, T, chunk, A-1), gripper (B, T, chunk, 1)."""
        cfg = self.config
        b = h.shape[0]
        steps = h[:, layout.n_cond:].reshape(b, layout.steps, layout.step_len, cfg.n_embd)
        logits = arm = grip = None
        if cfg.latent_motion_pred:
            logits = self.motion_head(steps[:, :, :cfg.per_latent_motion_len])  # slot j predicts id j
        if layout.action_slots:
            a = self.action_mlp(steps[:, :, layout.motion_slots:])  # (B, T, chunk, C/2)
            arm, grip = self.arm_head(a), self.gripper_head(a)
        return logits, arm, grip

    # ------------------------------------------------------------------ main API
    def forward(self, first_frames: Frames | None = None, instructions: list[str] | None = None,
                latent_motion_ids: torch.Tensor | None = None, *,
                vision_features: torch.Tensor | None = None, lang_features: torch.Tensor | None = None,
                lang_mask: torch.Tensor | None = None, latent_mask: torch.Tensor | None = None,
                actions: torch.Tensor | None = None, action_mask: torch.Tensor | None = None,
                mask_action_to_motion: torch.Tensor | None = None,
                mask_probability: float | None = None,
                generator: torch.Generator | None = None, steps: int | None = None) -> MotoGPTOutput:
        """Teacher-forced pass over motion ids (B, T, 8) with the action queries.

        ``latent_mask`` (B, T) (default ones) hides whole timesteps of motion tokens and weights
        the motion loss; ``actions`` (B, T, chunk, act_dim) with ``action_mask`` (B, T, chunk)
        give the action losses. Unless ``mask_action_to_motion`` (B, T) bool is given, it is drawn
        per (sample, timestep) with ``mask_probability`` (default: the config's
        ``mask_latent_motion_probability``) on every call, as the official code does; use 0.0 or
        1.0 for deterministic inference. The official ``attention_mask`` (B, T) argument is not
        taken: with both heads on it has no effect in the official model either. ``steps`` sets T
        for a model without motion tokens when no ``actions`` are given (default: sequence_length).
        """
        cfg = self.config
        vis_f, lang_f, lang_m = self.encode_condition(first_frames, instructions, vision_features=vision_features,
                                                      lang_features=lang_features, lang_mask=lang_mask)
        b = vis_f.shape[0]
        if cfg.latent_motion_pred:
            if latent_motion_ids is None:
                raise ValueError("latent_motion_ids (B, T, 8) are required (use generate() to sample them)")
            ids = self.check_ids(latent_motion_ids, b)
            steps = ids.shape[1]
        else:
            ids = None
            if actions is not None:
                steps = actions.shape[1]
            elif steps is None:
                steps = cfg.sequence_length
            if not 1 <= steps <= cfg.sequence_length:
                raise ValueError(f"steps must be in [1, sequence_length = {cfg.sequence_length}], got {steps}")
        latent_mask = self._check_mask(latent_mask, (b, steps), "latent_mask", torch.float32)
        if mask_action_to_motion is None:
            p = cfg.mask_latent_motion_probability if mask_probability is None else mask_probability
            mask_action_to_motion = sample_action_motion_mask(b, steps, p, generator, self.device)
        else:
            mask_action_to_motion = self._check_mask(mask_action_to_motion, (b, steps),
                                                     "mask_action_to_motion", torch.bool)
        x, vis, layout = self._sequence(vis_f, lang_f, lang_m, ids, steps, latent_mask,
                                        mask_action_to_motion, include_actions=True)
        h = self.run_transformer(x, vis)
        logits, arm, grip = self._heads(h, layout)

        loss_motion = loss_arm = loss_grip = None
        if logits is not None:
            ce = F.cross_entropy(logits.reshape(-1, cfg.codebook_size), ids.reshape(-1), reduction="none")
            loss_motion = masked_loss(ce.view(b, steps, -1), latent_mask)
        if actions is not None and arm is not None:
            want = (b, steps, cfg.chunk_size, cfg.act_dim)
            if tuple(actions.shape) != want:
                raise ValueError(f"actions must be (B, T, chunk, act_dim) = {want}, got {tuple(actions.shape)}")
            actions = actions.to(device=self.device, dtype=arm.dtype)
            action_mask = self._check_mask(action_mask, want[:3], "action_mask", arm.dtype)
            loss_arm = masked_loss(F.smooth_l1_loss(arm, actions[..., :-1], reduction="none"), action_mask)
            if cfg.gripper_loss == "bce":
                g = F.binary_cross_entropy_with_logits(grip, actions[..., -1:], reduction="none")
            else:
                g = F.smooth_l1_loss(grip, actions[..., -1:], reduction="none")
            loss_grip = masked_loss(g, action_mask)
        terms = [(cfg.motion_loss_weight, loss_motion), (cfg.arm_loss_weight, loss_arm),
                 (cfg.gripper_loss_weight, loss_grip)]
        present = [w * v for w, v in terms if v is not None]
        loss = torch.stack(present).sum() if present else None
        return MotoGPTOutput(motion_logits=logits, arm_action_preds=arm, gripper_action_preds=grip,
                             loss=loss, loss_motion=loss_motion, loss_arm=loss_arm, loss_gripper=loss_grip,
                             last_hidden_state=h, inputs_embeds=x, attention_mask=vis)

    def predict_actions(self, first_frames: Frames | None = None, instructions: list[str] | None = None,
                        latent_motion_ids: torch.Tensor | None = None, *, steps: int = 1,
                        vision_features: torch.Tensor | None = None,
                        lang_features: torch.Tensor | None = None,
                        lang_mask: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Action-head read-out -> (arm (B, steps, chunk, A-1), gripper (B, steps, chunk, 1)).

        With ``latent_motion_ids`` (B, steps, 8) the action queries read them (generate-then-act);
        without, they are masked from the motion tokens (direct read-out, the official inference
        with ``mask_latent_motion_probability = 1``), so placeholder ids are used and never seen.
        """
        cfg = self.config
        if not cfg.act_pred:
            raise ValueError("this Moto-GPT has no action head (act_pred=False); co-fine-tune it first "
                             "(moto-rl finetune-policy)")
        vis_f, lang_f, lang_m = self.encode_condition(first_frames, instructions, vision_features=vision_features,
                                                      lang_features=lang_features, lang_mask=lang_mask)
        b = vis_f.shape[0]
        read = latent_motion_ids is not None
        ids = None
        if cfg.latent_motion_pred:
            ids = self.check_ids(latent_motion_ids, b) if read else \
                torch.zeros(b, steps, cfg.per_latent_motion_len, dtype=torch.long, device=self.device)
            steps = ids.shape[1]
        elif read:
            raise ValueError("this Moto-GPT has no motion tokens (latent_motion_pred=False): "
                             "pass no latent_motion_ids")
        if not 1 <= steps <= cfg.sequence_length:
            raise ValueError(f"steps must be in [1, sequence_length = {cfg.sequence_length}], got {steps}")
        mask = torch.full((b, steps), not read, dtype=torch.bool, device=self.device)
        latent = torch.ones(b, steps, device=self.device)
        x, vis, layout = self._sequence(vis_f, lang_f, lang_m, ids, steps, latent, mask, include_actions=True)
        _, arm, grip = self._heads(self.run_transformer(x, vis), layout)
        return arm, grip

    def _check_mask(self, mask: torch.Tensor | None, shape: tuple[int, ...], name: str,
                    dtype: torch.dtype) -> torch.Tensor:
        if mask is None:
            return torch.ones(shape, device=self.device, dtype=dtype)
        mask = torch.as_tensor(mask)
        if tuple(mask.shape) != tuple(shape):
            raise ValueError(f"{name} must have shape {tuple(shape)}, got {tuple(mask.shape)}")
        return mask.to(device=self.device, dtype=dtype)

    def log_prob(self, first_frames: Frames | None = None, instructions: list[str] | None = None,
                 latent_motion_ids: torch.Tensor | None = None, *,
                 vision_features: torch.Tensor | None = None, lang_features: torch.Tensor | None = None,
                 lang_mask: torch.Tensor | None = None,
                 latent_mask: torch.Tensor | None = None) -> torch.Tensor:
        """Teacher-forced per-token log-probabilities log p(ids[b, t, j] | prefix) -> (B, T, 8).

        No reduction. The action queries are left out of the sequence: no token attends to them,
        so the motion log-probabilities are the same as with them.
        """
        if not self.config.latent_motion_pred:
            raise ValueError("this Moto-GPT has no motion head (latent_motion_pred=False)")
        if latent_motion_ids is None:
            raise ValueError("latent_motion_ids (B, T, 8) are required")
        vis_f, lang_f, lang_m = self.encode_condition(first_frames, instructions, vision_features=vision_features,
                                                      lang_features=lang_features, lang_mask=lang_mask)
        ids = self.check_ids(latent_motion_ids, vis_f.shape[0])
        b, steps = ids.shape[:2]
        latent_mask = self._check_mask(latent_mask, (b, steps), "latent_mask", torch.float32)
        x, vis, layout = self._sequence(vis_f, lang_f, lang_m, ids, steps, latent_mask, None,
                                        include_actions=False)
        logits, _, _ = self._heads(self.run_transformer(x, vis), layout)
        return torch.log_softmax(logits.float(), dim=-1).gather(-1, ids.unsqueeze(-1)).squeeze(-1)

    @torch.no_grad()
    def generate(self, first_frames: Frames | None = None, instructions: list[str] | None = None, *,
                 steps: int, vision_features: torch.Tensor | None = None,
                 lang_features: torch.Tensor | None = None, lang_mask: torch.Tensor | None = None,
                 temperature: float = 1.0, top_k: int | None = None, top_p: float | None = None,
                 greedy: bool = False, use_cache: bool = True,
                 generator: torch.Generator | None = None) -> torch.Tensor:
        """Sample motion ids (B, steps, 8) token by token (see :mod:`.generation`)."""
        from moto_rl.models.gpt.generation import generate_motion

        vis_f, lang_f, lang_m = self.encode_condition(first_frames, instructions, vision_features=vision_features,
                                                      lang_features=lang_features, lang_mask=lang_mask)
        return generate_motion(self, vis_f, lang_f, lang_m, steps=steps, temperature=temperature,
                               top_k=top_k, top_p=top_p, greedy=greedy, use_cache=use_cache,
                               generator=generator)

    @torch.no_grad()
    def official_greedy_decode(self, first_frames: Frames | None = None, instructions: list[str] | None = None,
                               latent_motion_ids: torch.Tensor | None = None, *,
                               vision_features: torch.Tensor | None = None,
                               lang_features: torch.Tensor | None = None, lang_mask: torch.Tensor | None = None,
                               latent_mask: torch.Tensor | None = None,
                               mask_action_to_motion: torch.Tensor | None = None,
                               mask_probability: float | None = None,
                               generator: torch.Generator | None = None) -> GreedyDecodeOutput:
        """The official ``greedy_decode(parallel=True)``, for parity (not a proper sampler).

        Starting from the given ids, step j takes the argmax at slot j of *every* timestep at once,
        writes it into slot j + 1 of every timestep, and reruns the whole sequence (actions
        included, same mask). Timestep t > 0 therefore sees not-yet-decoded given ids of earlier
        timesteps. The actions come from the last pass.
        """
        cfg = self.config
        if not cfg.latent_motion_pred:
            raise ValueError("this Moto-GPT has no motion head (latent_motion_pred=False)")
        if latent_motion_ids is None:
            raise ValueError("latent_motion_ids (B, T, 8) are required: the official greedy decode starts from them")
        vis_f, lang_f, lang_m = self.encode_condition(first_frames, instructions, vision_features=vision_features,
                                                      lang_features=lang_features, lang_mask=lang_mask)
        ids = self.check_ids(latent_motion_ids, vis_f.shape[0]).clone()
        b, steps = ids.shape[:2]
        latent_mask = self._check_mask(latent_mask, (b, steps), "latent_mask", torch.float32)
        if mask_action_to_motion is None:
            p = cfg.mask_latent_motion_probability if mask_probability is None else mask_probability
            mask_action_to_motion = sample_action_motion_mask(b, steps, p, generator, self.device)
        step_logits = []
        x, vis, layout = self._sequence(vis_f, lang_f, lang_m, ids, steps, latent_mask,
                                        mask_action_to_motion, include_actions=True)
        logits, arm, grip = self._heads(self.run_transformer(x, vis), layout)
        for j in range(cfg.per_latent_motion_len):
            step_logits.append(logits[:, :, j])  # (B, T, V)
            ids[:, :, j] = F.softmax(logits[:, :, j], dim=-1).argmax(dim=-1)
            x, _, _ = self._sequence(vis_f, lang_f, lang_m, ids, steps, latent_mask, None, True)
            logits, arm, grip = self._heads(self.run_transformer(x, vis), layout)
        return GreedyDecodeOutput(ids=ids, step_logits=torch.stack(step_logits, dim=2),
                                  arm_action_preds=arm, gripper_action_preds=grip)

    # ------------------------------------------------------------------ loading official weights
    @classmethod
    def from_official(cls, directory: str, **kwargs: Any) -> "MotoGPT":
        """Load an official Moto-GPT folder (config.yaml + pytorch_model.bin); see :mod:`.official`."""
        from moto_rl.models.gpt.official import load_official

        return load_official(cls, directory, **kwargs)
