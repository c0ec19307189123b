"""``MotoPolicy``: frames + instruction -> actions, deterministic or as a Gaussian for RL.

Example:
    >>> policy = MotoPolicy.from_prior("moto-metaworld", tasks={"drawer-open": "open the drawer"})
    >>> chunk = policy.act_chunk(frames, ["open the drawer"])          # (B, chunk, 4), no grad
    >>> dist = policy.distribution(frames, ["open the drawer"])        # Normal over (B, 4)
    >>> a = dist.rsample(); logp = dist.log_prob(a).sum(-1)

The Gaussian's mean is the first action of the chunk the head reads out for the current frame;
its standard deviation is a learned per-dimension parameter, independent of the input.
"""
from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from moto_rl.models.gpt import MotoGPT, MotoGPTConfig
from moto_rl.models.pretrained import PretrainedMixin, config_from_dict, config_to_dict, load_state_dict_strict
from moto_rl.policy.config import ACTION_MODES, PolicyConfig

logger = logging.getLogger(__name__)
ACTION_KEYS = ("action_query", "action_chunk_queries", "action_mlp.", "arm_head.", "gripper_head.")

Frames = np.ndarray | torch.Tensor


class MotoPolicy(nn.Module, PretrainedMixin):
    config_class = PolicyConfig

    def __init__(self, config: PolicyConfig) -> None:
        super().__init__()
        self.config = config
        self.gpt = MotoGPT(config.gpt)
        self.log_std = nn.Parameter(torch.full((config.act_dim,), float(config.log_std_init)))
        self._lang_cache: dict[str, tuple[torch.Tensor, torch.Tensor]] = {}

    @classmethod
    def _skip_prefixes(cls) -> tuple[str, ...]:
        return tuple("gpt." + p for p in MotoGPT._skip_prefixes())

    @property
    def device(self) -> torch.device:
        return self.log_std.device

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_prior(cls, prior: Any = "moto-metaworld", act_dim: int = 4, tasks: dict[str, str] | None = None,
                   device: str | torch.device = "cpu", **config: Any) -> "MotoPolicy":
        """Start co-fine-tuning from a prior (a :class:`~moto_rl.prior.MotoPrior`, its name or folder).

        Every weight of the prior's Moto-GPT is loaded; only the action queries and heads, which
        a prior trained with ``act_pred=False`` lacks, start fresh (named in the log).
        """
        from moto_rl.prior import MotoPrior

        if not isinstance(prior, MotoPrior):
            prior = MotoPrior.from_pretrained(prior)
        gdict = config_to_dict(prior.gpt.config)
        gdict.update(PolicyConfig.policy_gpt_overrides(act_dim, prior.dt, **config.pop("gpt_overrides", {})))
        pcfg = PolicyConfig(gpt=config_from_dict(MotoGPTConfig, gdict), dt=prior.dt,
                            image_size=prior.info.image_size, camera=prior.info.camera,
                            tasks=dict(tasks or {}), **config)
        policy = cls(pcfg)
        state = {k: v for k, v in prior.gpt.state_dict().items() if not k.startswith(MotoGPT._skip_prefixes())}
        own = policy.gpt.state_dict()
        fresh = [k for k in own if k.startswith(ACTION_KEYS) and k not in state]
        # A prior co-trained with actions of another size/chunk: keep its trunk, re-init the heads.
        for k in [k for k in state if k.startswith(ACTION_KEYS)]:
            if k not in own or own[k].shape != state[k].shape:
                del state[k]
                fresh.append(k)
        for k in fresh:
            state[k] = own[k]
        load_state_dict_strict(policy.gpt, state, source="prior Moto-GPT", skip_prefixes=MotoGPT._skip_prefixes())
        if fresh:
            logger.info("co-fine-tuning starts these from scratch (not in the prior): %s", sorted(set(fresh)))
        return policy.to(device)

    @classmethod
    def scratch(cls, act_dim: int = 4, dt: int = 8, tasks: dict[str, str] | None = None,
                motion: bool = False, gpt: dict[str, Any] | None = None, seed: int | None = None,
                **config: Any) -> "MotoPolicy":
        """The same backbone, randomly initialised; ``motion=False`` is the paper's "w/o Motion
        Token" ablation (no motion queries or tokens in the sequence, actions only)."""
        if seed is not None:
            torch.manual_seed(seed)
        g = dict(gpt or {})
        g.update(PolicyConfig.policy_gpt_overrides(act_dim, dt, latent_motion_pred=motion))
        return cls(PolicyConfig(gpt=MotoGPTConfig(**g), dt=dt, tasks=dict(tasks or {}), **config))

    # ------------------------------------------------------------------ inputs
    def lang_features(self, instructions: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
        """Instruction features, cached per distinct string (RL asks for the same one every step)."""
        if not isinstance(instructions, (list, tuple)) or not all(isinstance(s, str) for s in instructions):
            raise ValueError(f"instructions must be a list of strings, got {type(instructions).__name__}")
        uniq = sorted(set(instructions))
        missing = [s for s in uniq if s not in self._lang_cache]
        if missing:
            with torch.no_grad():
                feats, mask = self.gpt.text_encoder.encode(missing)
            for i, s in enumerate(missing):
                n = int(mask[i].sum())
                self._lang_cache[s] = (feats[i, :n].to(self.device), mask[i, :n].to(self.device))
        width = max(self._lang_cache[s][0].shape[0] for s in uniq)
        feats = torch.zeros(len(instructions), width, self.config.gpt.lang_feat_dim, device=self.device)
        mask = torch.zeros(len(instructions), width, dtype=torch.long, device=self.device)
        for i, s in enumerate(instructions):
            f, m = self._lang_cache[s]
            feats[i, :len(f)], mask[i, :len(m)] = f, m
        return feats, mask

    def demo_forward(self, batch: dict, generator: torch.Generator | None = None,
                     mask_probability: float | None = None):
        """The co-fine-tuning pass (Eq. 3) on a :class:`~moto_rl.policy.DemoClips` batch ->
        ``MotoGPTOutput`` with the motion, arm and gripper losses (motion only when the policy
        has motion tokens)."""
        lang, lang_mask = self.lang_features(batch["instructions"])
        dev = self.device
        kw = dict(latent_motion_ids=batch["ids"].to(dev), latent_mask=batch["latent_mask"].to(dev)) \
            if self.config.gpt.latent_motion_pred else {}
        return self.gpt(first_frames=batch["frames"].to(dev), lang_features=lang, lang_mask=lang_mask,
                        actions=batch["actions"].to(dev), action_mask=batch["action_mask"].to(dev),
                        mask_probability=mask_probability, generator=generator, **kw)

    def check_frames(self, frames: Frames) -> Frames:
        s = self.config.image_size
        shape, dtype = tuple(frames.shape), frames.dtype
        if dtype not in (np.uint8, torch.uint8):
            raise ValueError(f"frames must be uint8 RGB (B, {s}, {s}, 3), got dtype {dtype}")
        if len(shape) != 4 or shape[1:] != (s, s, 3):
            raise ValueError(f"frames must be (B, {s}, {s}, 3) uint8 (this policy's frame size), got {shape}")
        return frames

    # ------------------------------------------------------------------ actions
    def chunk_mean(self, frames: Frames, instructions: list[str], mode: str | None = None) -> torch.Tensor:
        """Head output for the current frames -> (B, chunk, act_dim) (differentiable in readout mode)."""
        mode = mode or self.config.mode
        if mode not in ACTION_MODES:
            raise ValueError(f"unknown mode {mode!r}; allowed: {list(ACTION_MODES)}")
        frames = self.check_frames(frames)
        if len(instructions) != frames.shape[0]:
            raise ValueError(f"{len(instructions)} instructions for {frames.shape[0]} frames")
        lang, lang_mask = self.lang_features(list(instructions))
        pixels_kw = dict(first_frames=frames, lang_features=lang, lang_mask=lang_mask)
        ids = None
        if mode == "generate":
            if not self.config.gpt.latent_motion_pred:
                raise ValueError("mode 'generate' needs motion tokens; this policy has none")
            ids = self.gpt.generate(**pixels_kw, steps=1, greedy=True)
        arm, grip = self.gpt.predict_actions(**pixels_kw, latent_motion_ids=ids, steps=1)
        return torch.cat([arm, grip], dim=-1)[:, 0]  # (B, chunk, A)

    @torch.no_grad()
    def act_chunk(self, frames: Frames, instructions: list[str], mode: str | None = None) -> torch.Tensor:
        """Deterministic actions (B, chunk, act_dim), clipped to the action bounds."""
        c = self.config
        return self.chunk_mean(frames, instructions, mode).clamp(c.action_low, c.action_high)

    def std(self) -> torch.Tensor:
        return self.log_std.clamp(self.config.log_std_min, self.config.log_std_max).exp()

    def set_std(self, std: float) -> None:
        """Set the Gaussian actor's std to ``std`` in every action dimension, refusing a value outside
        the ``log_std`` clamp, where it would not take effect."""
        lo, hi = self.config.log_std_min, self.config.log_std_max
        if not np.exp(lo) <= std <= np.exp(hi):
            raise ValueError(f"action_std {std} is outside the policy's range [{np.exp(lo):.4g}, {np.exp(hi):.4g}] "
                             f"(log_std_min {lo}, log_std_max {hi})")
        with torch.no_grad():
            self.log_std.fill_(float(np.log(std)))

    def loc_scale(self, frames: Frames, instructions: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
        """Gaussian parameters of the next action: loc (B, A) = first action of the read-out chunk,
        scale (B, A) = the learned std."""
        loc = self.chunk_mean(frames, instructions, "readout")[:, 0]
        return loc, self.std().expand_as(loc)

    def distribution(self, frames: Frames, instructions: list[str]) -> torch.distributions.Normal:
        """The stochastic actor for RL: an independent Normal per action dim. Sum ``log_prob`` and
        ``entropy`` over the last dim for the joint. Samples are clipped by the env, not here."""
        loc, scale = self.loc_scale(frames, instructions)
        return torch.distributions.Normal(loc, scale)

    # ------------------------------------------------------------------ I/O
    @classmethod
    def from_pretrained(cls, directory: str | os.PathLike, device: str | torch.device = "cpu",
                        **config_overrides: Any) -> "MotoPolicy":
        directory = Path(directory)
        if not (directory / "model.safetensors").is_file() and (directory / "final" / "model.safetensors").is_file():
            directory = directory / "final"  # a fine-tuning run folder
        return super().from_pretrained(directory, device=device, **config_overrides)
