"""Latent Motion Tokenizer: two frames -> 8 discrete motion tokens -> reconstructed second frame.

Pipeline (sizes from :class:`TokenizerConfig`)::

    frames_t, frames_t_dt (uint8) -> preprocess -> vision encoder -> (B, N, Dv) each
    M-Former([queries | cond | sep | target])[:, :Q]            # (B, Q, Dm)
    down: Linear(Dm, Dd) - Tanh - Linear(Dd, e_dim)             # z (B, Q, e_dim)
    quantizer (VQ codebook n_e x e_dim, or FSQ)                  # ids (B, Q), z_q
    up: Linear(e_dim, e_dim) - Tanh - Linear(e_dim, Dd)          # (B, Q, Dd)
    decoder(cond pixels, motion) -> target frame, normalised    # (B, 3, S, S)

Loss: ``recon_loss_w * MSE(recon, target) + commit_loss_w * vq_loss`` in normalised pixel space
(the official LPIPS term ran under ``no_grad`` and is not implemented).
"""
from __future__ import annotations

import logging
import os
from typing import NamedTuple

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from moto_rl.models.pretrained import PretrainedMixin
from moto_rl.models.tokenizer.configuration import TokenizerConfig
from moto_rl.models.tokenizer.layers import MFormer, MotionDecoder
from moto_rl.models.tokenizer.quantizer import FSQ, VectorQuantizer
from moto_rl.models.vision import VisionEncoder, postprocess_frames, preprocess_frames

logger = logging.getLogger(__name__)

Frames = np.ndarray | torch.Tensor


class TokenizerOutput(NamedTuple):
    recon: torch.Tensor  # (B, 3, S, S) predicted target frame, normalised pixels
    ids: torch.Tensor  # (B, Q) motion token ids
    z: torch.Tensor  # (B, Q, e_dim) pre-quantization vectors (feed to restart_dead_codes)
    z_q: torch.Tensor  # (B, Q, e_dim) straight-through quantized vectors
    vq_loss: torch.Tensor  # ()
    recon_loss: torch.Tensor  # () MSE in normalised pixel space
    loss: torch.Tensor  # () recon_loss_w * recon_loss + commit_loss_w * vq_loss


class FeatureOutput(NamedTuple):
    """Every intermediate of the feature-level pass (what the parity vectors store)."""

    mformer_hidden: torch.Tensor  # (B, Q + 2N + 1, Dm) after the final LayerNorm
    z: torch.Tensor  # (B, Q, e_dim) down-resampled motion queries
    distances: torch.Tensor | None  # (B, Q, n_e) VQ squared distances (None for FSQ)
    ids: torch.Tensor  # (B, Q)
    z_q: torch.Tensor  # (B, Q, e_dim) straight-through
    vq_loss: torch.Tensor  # ()
    motion: torch.Tensor  # (B, Q, Dd) up-resampled motion tokens
    recon: torch.Tensor | None  # (B, 3, S, S) normalised, None when no pixels were given


def codebook_usage(ids: torch.Tensor, n_e: int) -> torch.Tensor:
    """How often each of the ``n_e`` codes occurs in ``ids`` (any shape) -> (n_e,) long."""
    return torch.bincount(ids.reshape(-1).long(), minlength=n_e)


def codebook_perplexity(ids: torch.Tensor, n_e: int) -> torch.Tensor:
    """``exp(entropy)`` of the code distribution in ``ids``: 1 = collapse, ``n_e`` = uniform."""
    p = codebook_usage(ids, n_e).double()
    p = p / p.sum().clamp_min(1)
    return torch.exp(-(p * torch.log(p.clamp_min(1e-12))).sum()).float()


class LatentMotionTokenizer(nn.Module, PretrainedMixin):
    """Moto's latent motion tokenizer (M-Former + VQ + ViT decoder).

    Example:
        >>> cfg = TokenizerConfig.cpu(mformer_num_layers=1, decoder_num_layers=1)
        >>> model = LatentMotionTokenizer(cfg).eval()
        >>> frames = np.zeros((2, 64, 64, 3), dtype=np.uint8)
        >>> tuple(model.tokenize(frames, frames).shape)
        (2, 8)
    """

    config_class = TokenizerConfig

    def __init__(self, config: TokenizerConfig) -> None:
        super().__init__()
        self.config = config
        c = config
        self.vision = VisionEncoder(c.vision)
        self.m_former = MFormer(c, feature_dim=c.vision.hidden_size, frame_tokens=c.frame_tokens)
        # the middle width of the down-resampler is the *decoder* width, as in the official code
        self.down = nn.Sequential(nn.Linear(c.mformer_hidden_size, c.decoder_hidden_size), nn.Tanh(),
                                  nn.Linear(c.decoder_hidden_size, c.e_dim))
        self.z_norm = nn.BatchNorm1d(c.e_dim, affine=False) if c.z_norm == "batch" else None
        if c.quantizer == "vq":
            self.quantizer: VectorQuantizer | FSQ = VectorQuantizer(
                c.n_e, c.e_dim, c.beta, c.legacy_vq_loss, c.vq_gradient)
        else:
            self.quantizer = FSQ(c.fsq_levels, c.e_dim)
        self.up = nn.Sequential(nn.Linear(c.e_dim, c.e_dim), nn.Tanh(),
                                nn.Linear(c.e_dim, c.decoder_hidden_size))
        self.decoder = MotionDecoder(c)
        self._init_weights()

    # ------------------------------------------------------------------ setup
    def _init_weights(self) -> None:
        for name, module in self.named_modules():
            if name.startswith("vision.mae"):
                continue
            if isinstance(module, (nn.Linear, nn.Conv2d)):
                nn.init.trunc_normal_(module.weight, std=0.02)
                if module.bias is not None:
                    nn.init.zeros_(module.bias)
            elif isinstance(module, nn.LayerNorm):
                nn.init.ones_(module.weight)
                nn.init.zeros_(module.bias)
        for p in (self.m_former.queries, self.m_former.sep_token, self.m_former.pos_emb,
                  self.m_former.token_type_emb, self.decoder.pos_emb):
            nn.init.trunc_normal_(p, std=0.02)
        if self.config.unit_init_motion_path:
            readout = [self.m_former.readout_proj, self.m_former.query_readout] if self.m_former.query_readout else []
            for module in (*self.down, *self.up, *readout):
                if isinstance(module, nn.Linear):
                    nn.init.normal_(module.weight, std=module.in_features ** -0.5)
            # zero-init where the motion enters the decoder: random motion vectors would otherwise
            # hurt the reconstruction at first, and the quickest fix the optimiser finds is to make
            # z constant; from zero the decoder learns to use the (varied) z instead
            nn.init.zeros_(self.decoder.query_pool.weight)
            if self.decoder.spatial is not None:
                nn.init.normal_(self.decoder.spatial.weight, std=self.decoder.spatial.in_features ** -0.5)
                nn.init.zeros_(self.decoder.spatial_proj.weight)

    @classmethod
    def _skip_prefixes(cls) -> tuple[str, ...]:
        return ("vision.mae.",)  # the frozen MAE is rebuilt from its own folder, never saved

    @classmethod
    def from_official(cls, directory: str | os.PathLike, mae_path: str | None = None,
                      device: str | torch.device = "cpu") -> "LatentMotionTokenizer":
        """Load an official checkpoint folder (``config.yaml`` + ``pytorch_model.bin``)."""
        from moto_rl.models.tokenizer.official import load_official

        return load_official(directory, mae_path=mae_path, device=device)

    @property
    def device(self) -> torch.device:
        return self.m_former.queries.device

    @property
    def dtype(self) -> torch.dtype:
        return self.m_former.queries.dtype

    @property
    def num_queries(self) -> int:
        return self.config.num_queries

    @property
    def codebook_size(self) -> int:
        return self.config.n_e

    # ------------------------------------------------------------------ inputs
    def pixels(self, frames: Frames, name: str = "frames") -> torch.Tensor:
        """uint8 frames (B, H, W, 3) or (B, 3, H, W) -> normalised (B, 3, S, S) on the model's device."""
        return preprocess_frames(frames, self.config.image_size, self.config.pixel_norm,
                                 device=self.device, dtype=self.dtype, name=name)

    def encode_frames(self, frames: Frames, name: str = "frames") -> torch.Tensor:
        """Frames -> vision features (B, N, Dv). With a ``"precomputed"`` encoder, pass features."""
        if not self.vision.takes_pixels:
            if not isinstance(frames, torch.Tensor):
                frames = torch.as_tensor(frames)
            self.vision.check_features(frames, name)
            return frames.to(self.device, self.dtype)
        return self.vision(self.pixels(frames, name))

    # ------------------------------------------------------------------ core
    def motion_features(self, cond_feats: torch.Tensor, target_feats: torch.Tensor
                        ) -> tuple[torch.Tensor, torch.Tensor]:
        """Vision features of both frames -> (M-Former hidden (B, T, Dm), z (B, Q, e_dim))."""
        self.vision.check_features(cond_feats, "cond_feats")
        self.vision.check_features(target_feats, "target_feats")
        if cond_feats.shape[0] != target_feats.shape[0]:
            raise ValueError(f"batch sizes differ: cond {cond_feats.shape[0]}, target {target_feats.shape[0]}")
        hidden = self.m_former(cond_feats, target_feats)  # (B, T, Dm)
        z = self.down(hidden[:, : self.num_queries])  # (B, Q, e_dim)
        if self.z_norm is not None:
            z = self.z_norm(z.reshape(-1, z.shape[-1])).view_as(z)
        return hidden, z

    def forward_features(self, cond_feats: torch.Tensor, target_feats: torch.Tensor,
                         cond_pixels: torch.Tensor | None = None) -> FeatureOutput:
        """Feature-level pass that bypasses the vision encoder (used for parity).

        ``cond_pixels`` are *normalised* float pixels (B, 3, S, S); without them no reconstruction.
        """
        hidden, z = self.motion_features(cond_feats, target_feats)
        q = self.quantizer(z)
        motion = self.up(q.z_q)  # (B, Q, Dd)
        recon = None
        if cond_pixels is not None:
            self._check_pixels(cond_pixels)
            recon = self.reconstruct(cond_pixels, motion)
        return FeatureOutput(hidden, z, q.distances, q.ids, q.z_q, q.loss, motion, recon)

    def forward(self, frames_t: Frames, frames_t_dt: Frames) -> TokenizerOutput:
        """Training pass on uint8 frame pairs: reconstruct ``frames_t_dt`` from ``frames_t`` + motion."""
        if not self.vision.takes_pixels:
            raise ValueError("forward() needs pixels, but the vision encoder is 'precomputed'; call "
                             "forward_features(cond_feats, target_feats, cond_pixels) instead")
        cond_px = self.pixels(frames_t, "frames_t")
        target_px = self.pixels(frames_t_dt, "frames_t_dt")
        cond_f, target_f = self._pair_features(cond_px, target_px)
        out = self.forward_features(cond_f, target_f, cond_px)
        assert out.recon is not None
        recon_loss = F.mse_loss(out.recon.float(), target_px.float())
        loss = self.config.recon_loss_w * recon_loss + self.config.commit_loss_w * out.vq_loss.float()
        return TokenizerOutput(out.recon, out.ids, out.z, out.z_q, out.vq_loss, recon_loss, loss)

    def _pair_features(self, cond_px: torch.Tensor, target_px: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Vision features of frame t and of what the M-Former sees of frame t+dt (the frame or
        its difference to frame t, see ``config.target_input``), in one encoder call."""
        if cond_px.shape[0] != target_px.shape[0]:
            raise ValueError(f"batch sizes differ: frames_t {cond_px.shape[0]}, frames_t_dt {target_px.shape[0]}")
        second = target_px - cond_px if self.config.target_input == "difference" else target_px
        feats = self.vision(torch.cat([cond_px, second], dim=0))  # (2B, N, Dv)
        cond_f, target_f = feats.chunk(2, dim=0)
        return cond_f, target_f

    # ------------------------------------------------------------------ inference
    @torch.no_grad()
    def tokenize(self, frames_t: Frames, frames_t_dt: Frames) -> torch.Tensor:
        """Frame pairs -> motion token ids (B, Q) long. uint8 frames (or features if precomputed)."""
        if self.vision.takes_pixels:
            cond, target = self._pair_features(self.pixels(frames_t, "frames_t"),
                                               self.pixels(frames_t_dt, "frames_t_dt"))
        else:
            cond = self.encode_frames(frames_t, "frames_t")
            target = self.encode_frames(frames_t_dt, "frames_t_dt")
        _, z = self.motion_features(cond, target)
        return self.quantizer(z).ids

    @torch.no_grad()
    def decode_pixels(self, cond_pixels: torch.Tensor, ids: torch.Tensor) -> torch.Tensor:
        """Normalised cond pixels (B, 3, S, S) + ids (B, Q) -> predicted target, normalised."""
        ids = self._check_ids(ids, cond_pixels.shape[0])
        motion = self.up(self.quantizer.lookup(ids))  # exact codebook rows, (B, Q, Dd)
        return self.reconstruct(cond_pixels, motion)

    def reconstruct(self, cond_pixels: torch.Tensor, motion: torch.Tensor) -> torch.Tensor:
        """Decoder output as a frame: plus ``cond_pixels`` when ``decoder_residual``."""
        out = self.decoder(cond_pixels, motion)
        return out + cond_pixels if self.config.decoder_residual else out

    @torch.no_grad()
    def decode(self, frames_t: Frames, ids: torch.Tensor) -> torch.Tensor:
        """uint8 condition frames + motion ids (B, Q) -> predicted uint8 frames (B, H, W, 3)."""
        recon = self.decode_pixels(self.pixels(frames_t, "frames_t"), ids)
        return postprocess_frames(recon, self.config.pixel_norm)

    # ------------------------------------------------------------------ codebook helpers
    def codebook_usage(self, ids: torch.Tensor) -> torch.Tensor:
        return codebook_usage(ids, self.config.n_e)

    def perplexity(self, ids: torch.Tensor) -> torch.Tensor:
        return codebook_perplexity(ids, self.config.n_e)

    def set_quantize(self, enabled: bool) -> None:
        """Quantise (the normal mode) or pass ``z`` through (VQ warm-up, VQ quantizer only)."""
        if hasattr(self.quantizer, "bypass"):
            self.quantizer.bypass = not enabled

    def init_codebook_kmeans(self, z: torch.Tensor, generator: torch.Generator | None = None) -> None:
        """k-means initialisation of the VQ codebook from encoder outputs ``z`` (N, ..., e_dim)."""
        if not hasattr(self.quantizer, "init_kmeans"):
            raise ValueError(f"k-means init applies to quantizer 'vq', not {self.config.quantizer!r}")
        self.quantizer.init_kmeans(z, generator=generator)

    def restart_dead_codes(self, z_batch: torch.Tensor, generator: torch.Generator | None = None) -> int:
        """Re-seed codes used fewer than ``dead_code_threshold`` times since the last call from
        ``z_batch`` (B, Q, e_dim), e.g. ``TokenizerOutput.z``; returns how many were restarted.

        The trainer calls this every few hundred steps. Adam moments of the restarted rows are kept.
        """
        if not self.config.dead_code_restart:
            raise ValueError("dead_code_restart is False in the config; enable it to restart codes")
        assert isinstance(self.quantizer, VectorQuantizer)
        return self.quantizer.restart_dead_codes(z_batch, self.config.dead_code_threshold, generator)

    # ------------------------------------------------------------------ checks
    def _check_pixels(self, px: torch.Tensor) -> None:
        s = self.config.image_size
        if not torch.is_floating_point(px) or px.ndim != 4 or tuple(px.shape[1:]) != (3, s, s):
            raise ValueError(f"cond_pixels must be normalised float (B, 3, {s}, {s}), got "
                             f"{tuple(px.shape)} {px.dtype}")

    def _check_ids(self, ids: torch.Tensor, batch: int) -> torch.Tensor:
        ids = torch.as_tensor(ids)
        if ids.dtype.is_floating_point or ids.shape != (batch, self.num_queries):
            raise ValueError(f"ids must be integer ({batch}, {self.num_queries}), got "
                             f"{tuple(ids.shape)} {ids.dtype}")
        if ids.numel() and (int(ids.min()) < 0 or int(ids.max()) >= self.config.n_e):
            raise ValueError(f"ids must lie in [0, {self.config.n_e}), got range "
                             f"[{int(ids.min())}, {int(ids.max())}]")
        return ids.to(self.device).long()
