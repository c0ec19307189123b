"""``moto-rl pretrain-tokenizer``: train the Latent Motion Tokenizer on episode folders.

Loss: ``recon_loss_w * weighted MSE(recon, frame_t+dt) + commit_loss_w * VQ loss`` in the
normalised pixel space. The weighted MSE gives the pixels that change between t and t+dt a weight
``1 + motion_weight`` (others 1), normalised by the mean weight: at 64 px most pixels are static
and plain MSE is minimised by copying frame t. Evaluation on held-out episodes reports the
reconstruction MSE next to the "copy frame t" baseline and a control that decodes with the tokens
of another, shuffled pair (if that control is as good, the tokens carry no motion), PSNR, active
codes and codebook perplexity.
"""
from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch

from moto_rl.data.dataset import FramePairDataset, load_episodes
from moto_rl.models.tokenizer import LatentMotionTokenizer, TokenizerConfig
from moto_rl.training.trainer import OptimConfig, Trainer, TrainerConfig
from moto_rl.utils.device import resolve_device

logger = logging.getLogger(__name__)


@dataclass
class TokenizerTrainConfig:
    data: str = field(default="data/episodes", metadata={"help": "episode folder (moto-rl collect)"})
    dt: int = field(default=8, metadata={"help": "frame step in env steps between the two frames"})
    tasks: str = field(default="", metadata={"help": "comma-separated tasks to train on; empty = all"})
    exclude_tasks: str = field(default="", metadata={"help": "comma-separated tasks never trained on"})
    policies: str = field(default="", metadata={"help": "comma-separated policies; empty = all"})
    heldout_fraction: float = 0.1
    motion_weight: float = field(default=4.0, metadata={"help": "extra loss weight on pixels that change"})
    motion_threshold: float = field(default=0.1, metadata={"help": "normalised-pixel change counted as motion"})
    restart_every: int = field(default=200, metadata={"help": "dead-code restart period in steps (if enabled)"})
    eval_pairs: int = 1024
    init_from: str = field(default="", metadata={"help": "start from this save_pretrained folder"})
    model: TokenizerConfig = field(default_factory=TokenizerConfig)
    train: TrainerConfig = field(default_factory=lambda: TrainerConfig(out="runs/tokenizer"))
    optim: OptimConfig = field(default_factory=OptimConfig)

    def __post_init__(self) -> None:
        if self.dt < 1:
            raise ValueError(f"dt must be >= 1, got {self.dt}")
        if self.motion_weight < 0:
            raise ValueError(f"motion_weight must be >= 0, got {self.motion_weight}")


def _names(text: str) -> list[str] | None:
    names = [t.strip() for t in text.split(",") if t.strip()]
    return names or None


def select_tasks(data: str, tasks: str, exclude: str) -> list[str] | None:
    """Task names under ``data`` to use: ``tasks`` (or all present) minus ``exclude``."""
    wanted = _names(tasks)
    excluded = set(_names(exclude) or [])
    if not excluded:
        return wanted
    present = wanted or sorted(p.name for p in Path(data).iterdir() if p.is_dir())
    return [t for t in present if t not in excluded]


def weighted_recon_loss(recon: torch.Tensor, target: torch.Tensor, cond: torch.Tensor,
                        motion_weight: float, threshold: float) -> torch.Tensor:
    """MSE with weight ``1 + motion_weight`` where |target - cond| (max over channels) > threshold."""
    err = (recon - target).pow(2)  # (B, 3, H, W)
    if motion_weight == 0:
        return err.mean()
    moving = ((target - cond).abs().amax(dim=1, keepdim=True) > threshold).to(err.dtype)  # (B, 1, H, W)
    w = 1.0 + motion_weight * moving
    return (err * w).mean() / w.mean()


class TokenizerTask:
    def __init__(self, cfg: TokenizerTrainConfig, train: FramePairDataset, heldout: FramePairDataset,
                 device: torch.device, model: LatentMotionTokenizer):
        self.cfg, self.train, self.heldout, self.device = cfg, train, heldout, device
        self.model_ref = model
        self._warm = False
        g = torch.Generator().manual_seed(1234)
        n = min(cfg.eval_pairs, len(heldout))
        self.eval_index = torch.randperm(len(heldout), generator=g)[:n].tolist()
        self._last_z: torch.Tensor | None = None

    def _stack(self, ds: FramePairDataset, idx: list[int]) -> tuple[torch.Tensor, torch.Tensor]:
        a, b = zip(*(ds[i] for i in idx))
        return torch.stack(a).to(self.device), torch.stack(b).to(self.device)

    def in_warmup(self, model: LatentMotionTokenizer, step: int) -> bool:
        return model.config.quantizer == "vq" and step < model.config.vq_warmup_steps

    def batch(self, step: int, generator: torch.Generator):
        idx = torch.randint(0, len(self.train), (self.cfg.train.batch_size,), generator=generator).tolist()
        self._warm = self.in_warmup(self.model_ref, step)
        return self._stack(self.train, idx)

    def loss(self, model: LatentMotionTokenizer, batch):
        f_t, f_dt = batch
        model.set_quantize(not self._warm)
        out = model(f_t, f_dt)
        cond, target = model.pixels(f_t), model.pixels(f_dt)
        recon = weighted_recon_loss(out.recon, target, cond, self.cfg.motion_weight, self.cfg.motion_threshold)
        loss = model.config.recon_loss_w * recon + model.config.commit_loss_w * out.vq_loss
        self._last_z = out.z.detach()
        return loss, {"recon_weighted": recon.item(), "recon_mse": out.recon_loss.item(),
                      "vq": out.vq_loss.item(), "total": loss.item()}

    def after_step(self, model: LatentMotionTokenizer, step: int) -> dict[str, float]:
        if self._warm and not self.in_warmup(model, step):  # warm-up just ended
            self.kmeans_init(model, step)
            return {"kmeans_init": 1.0}
        if self.in_warmup(model, step):
            return {}
        if model.config.dead_code_restart and step % self.cfg.restart_every == 0 and self._last_z is not None:
            return {"restarted_codes": float(model.restart_dead_codes(self._last_z))}
        return {}

    @torch.no_grad()
    def kmeans_init(self, model: LatentMotionTokenizer, step: int, batches: int = 16) -> None:
        """k-means codebook from the z of ``batches`` fresh training batches (deterministic in
        ``step``, so a resumed run gets the same codebook)."""
        gen = torch.Generator().manual_seed(10_007 + step)
        zs = []
        model.eval()
        for _ in range(batches):
            idx = torch.randint(0, len(self.train), (self.cfg.train.batch_size,), generator=gen).tolist()
            f_t, f_dt = self._stack(self.train, idx)
            cond, second = model._pair_features(model.pixels(f_t), model.pixels(f_dt))
            zs.append(model.motion_features(cond, second)[1].reshape(-1, model.config.e_dim))
        model.train()
        model.init_codebook_kmeans(torch.cat(zs), generator=gen)
        model.set_quantize(True)

    @torch.no_grad()
    def evaluate(self, model: LatentMotionTokenizer) -> dict[str, float]:
        model.set_quantize(True)  # evaluation decodes from the codes...
        metrics = evaluate_tokenizer(model, self.heldout, self.eval_index, self.device)
        if self._warm:  # ...and, during the VQ warm-up, also from the continuous z it trains on
            cont = evaluate_tokenizer(model, self.heldout, self.eval_index, self.device, continuous=True)
            metrics.update({f"warmup_{k}": cont[k] for k in ("recon_over_copy", "recon_over_shuffled")})
            model.set_quantize(False)
        return metrics


@torch.no_grad()
def evaluate_tokenizer(model: LatentMotionTokenizer, ds: FramePairDataset, index: list[int],
                       device: torch.device, batch_size: int = 64, continuous: bool = False) -> dict[str, float]:
    """Held-out reconstruction vs the copy baseline and the shuffled-token control.

    ``continuous=True`` decodes from the unquantised ``z`` (to follow the VQ warm-up)."""
    sums = {"recon": 0.0, "copy": 0.0, "shuffled": 0.0, "recon01": 0.0, "copy01": 0.0}
    ids_all = []
    n = 0
    for s in range(0, len(index), batch_size):
        idx = index[s:s + batch_size]
        f_t = torch.stack([ds[i][0] for i in idx]).to(device)
        f_dt = torch.stack([ds[i][1] for i in idx]).to(device)
        cond, target = model.pixels(f_t), model.pixels(f_dt)
        ids = model.tokenize(f_t, f_dt)
        perm = torch.roll(torch.arange(len(idx)), 1)
        if continuous:
            z = model.motion_features(*model._pair_features(cond, target))[1]
            recon = model.reconstruct(cond, model.up(z))
            shuffled = model.reconstruct(cond, model.up(z[perm]))
        else:
            recon = model.decode_pixels(cond, ids)
            shuffled = model.decode_pixels(cond, ids[perm])
        b = len(idx)
        sums["recon"] += (recon - target).pow(2).mean().item() * b
        sums["copy"] += (cond - target).pow(2).mean().item() * b
        sums["shuffled"] += (shuffled - target).pow(2).mean().item() * b
        from moto_rl.models.vision import postprocess_frames

        to01 = lambda x: postprocess_frames(x, model.config.pixel_norm).float() / 255.0  # noqa: E731
        t01 = f_dt.float() / 255.0
        sums["recon01"] += (to01(recon) - t01).pow(2).mean().item() * b
        sums["copy01"] += (f_t.float() / 255.0 - t01).pow(2).mean().item() * b
        ids_all.append(ids.cpu())
        n += b
    m = {k: v / n for k, v in sums.items()}
    ids = torch.cat(ids_all)
    usage = model.codebook_usage(ids)
    return {"recon_mse": m["recon"], "copy_mse": m["copy"], "shuffled_mse": m["shuffled"],
            "recon_over_copy": m["recon"] / max(m["copy"], 1e-12),
            "recon_over_shuffled": m["recon"] / max(m["shuffled"], 1e-12),
            "psnr": float(10 * torch.log10(torch.tensor(1.0 / max(m["recon01"], 1e-12)))),
            "copy_psnr": float(10 * torch.log10(torch.tensor(1.0 / max(m["copy01"], 1e-12)))),
            "active_codes": float((usage > 0).sum()), "perplexity": float(model.perplexity(ids))}


def build_datasets(cfg: TokenizerTrainConfig) -> tuple[FramePairDataset, FramePairDataset]:
    tasks = select_tasks(cfg.data, cfg.tasks, cfg.exclude_tasks)
    policies = _names(cfg.policies)
    train = load_episodes(cfg.data, "train", cfg.heldout_fraction, tasks=tasks, policies=policies)
    held = load_episodes(cfg.data, "heldout", cfg.heldout_fraction, tasks=tasks, policies=policies)
    size = train[0].frames.shape[1]
    if size != cfg.model.image_size:
        raise ValueError(f"episodes in {cfg.data} have {size} px frames but the tokenizer expects "
                         f"{cfg.model.image_size} px: set --model.image_size / --model.vision.image_size "
                         f"or collect with --image-size {cfg.model.image_size}")
    logger.info("tokenizer data: %d train / %d held-out episodes", len(train), len(held))
    return FramePairDataset(train, cfg.dt), FramePairDataset(held, cfg.dt)


def run(cfg: TokenizerTrainConfig) -> dict:
    device = resolve_device(cfg.train.device)
    torch.manual_seed(cfg.train.seed)
    train, held = build_datasets(cfg)
    if cfg.init_from:
        model = LatentMotionTokenizer.from_pretrained(cfg.init_from)
    else:
        model = LatentMotionTokenizer(cfg.model)
    model.to(device)
    trainer = Trainer(model, TokenizerTask(cfg, train, held, device, model), cfg.train, cfg.optim,
                      run_config=asdict(cfg))
    report = trainer.fit()
    final = Path(cfg.train.out) / "final"
    model.save_pretrained(final)
    logger.info("saved %s", final)
    return report
