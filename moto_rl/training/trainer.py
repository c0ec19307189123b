"""The training loop shared by the tokenizer, Moto-GPT and policy co-fine-tuning.

AdamW (weight decay on ndim >= 2 parameters only), linear warmup + cosine decay stepped every
optimizer step (the official code steps it once per print interval), gradient clipping, a progress
bar, TensorBoard always and wandb when asked (offline by default), periodic evaluation, atomic
checkpoints and exact resume. What differs between models lives in a :class:`TrainTask`.
"""
from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import torch
from torch import nn
from tqdm import tqdm

from moto_rl.training.checkpoint import (latest_checkpoint, load_model_weights, load_state, refuse_to_overwrite,
                                         rng_state, save_checkpoint, set_rng_state)
from moto_rl.training.run_log import RunLogger
from moto_rl.utils.io import atomic_write_text

logger = logging.getLogger(__name__)


@dataclass
class OptimConfig:
    lr: float = 1e-3
    weight_decay: float = 1e-4
    betas: tuple[float, float] = (0.9, 0.999)
    warmup_steps: int = 200
    min_lr_ratio: float = 0.1
    grad_clip: float = 1.0

    def __post_init__(self) -> None:
        if self.lr <= 0:
            raise ValueError(f"lr must be > 0, got {self.lr}")
        if self.warmup_steps < 0:
            raise ValueError(f"warmup_steps must be >= 0, got {self.warmup_steps}")
        if not 0 <= self.min_lr_ratio <= 1:
            raise ValueError(f"min_lr_ratio must be in [0, 1], got {self.min_lr_ratio}")


@dataclass
class TrainerConfig:
    out: str = field(default="runs/train", metadata={"help": "run folder: checkpoints/, tb/, report.json"})
    steps: int = 2000
    batch_size: int = 32
    eval_every: int = 500
    ckpt_every: int = 250
    keep_checkpoints: int = 2
    log_every: int = 20
    seed: int = 0
    resume: bool = field(default=False, metadata={"help": "continue from the newest checkpoint in out"})
    wandb: bool = field(default=False, metadata={"help": "also log to wandb (offline unless WANDB_MODE says otherwise)"})
    device: str = "auto"
    threads: int = field(default=0, metadata={"help": "torch threads; 0 = leave torch's default"})
    progress: bool = True
    max_minutes: float = field(default=0.0, metadata={"help": "stop (with a checkpoint) after this long; 0 = no limit"})

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size", "eval_every", "ckpt_every", "log_every", "keep_checkpoints"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")


class TrainTask(Protocol):
    """What a model's training needs beyond the loop."""

    def batch(self, step: int, generator: torch.Generator) -> Any: ...

    def loss(self, model: nn.Module, batch: Any) -> tuple[torch.Tensor, dict[str, float]]: ...

    def evaluate(self, model: nn.Module) -> dict[str, float]: ...

    def after_step(self, model: nn.Module, step: int) -> dict[str, float]: ...


def lr_factor(step: int, total: int, warmup: int, min_ratio: float) -> float:
    """Linear warmup to 1, then cosine decay to ``min_ratio`` at ``total``."""
    if warmup and step < warmup:
        return (step + 1) / warmup
    progress = min(1.0, (step - warmup) / max(1, total - warmup))
    return min_ratio + (1 - min_ratio) * 0.5 * (1 + math.cos(math.pi * progress))


class Trainer:
    def __init__(self, model: nn.Module, task: TrainTask, cfg: TrainerConfig, optim: OptimConfig,
                 run_config: dict[str, Any] | None = None):
        self.model, self.task, self.cfg, self.optim_cfg = model, task, cfg, optim
        self.run_dir = Path(cfg.out)
        self.run_config = run_config or {}
        groups = model.param_groups(optim.weight_decay) if hasattr(model, "param_groups") else \
            [{"params": [p for p in model.parameters() if p.requires_grad]}]
        self.optimizer = torch.optim.AdamW(groups, lr=optim.lr, betas=tuple(optim.betas))
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(
            self.optimizer, lambda s: lr_factor(s, cfg.steps, optim.warmup_steps, optim.min_lr_ratio))
        self.step = 0
        self.history: list[dict[str, Any]] = []
        self._logger: RunLogger | None = None

    # --------------------------------------------------------------- logging
    def log(self, metrics: dict[str, float], step: int) -> None:
        self._logger.log(metrics, step)

    # --------------------------------------------------------------- state
    def _state(self) -> dict[str, Any]:
        return {"step": self.step, "optimizer": self.optimizer.state_dict(),
                "scheduler": self.scheduler.state_dict(), "rng": rng_state(),
                "history": json.dumps(self.history)}

    def save(self) -> Path:
        return save_checkpoint(self.run_dir, self.step, self.model, self._state(), keep=self.cfg.keep_checkpoints)

    def try_resume(self) -> bool:
        ckpt = latest_checkpoint(self.run_dir)
        if ckpt is None:
            logger.info("no checkpoint in %s: starting from scratch", self.run_dir)
            return False
        state = load_state(ckpt)
        load_model_weights(self.model, ckpt)
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        set_rng_state(state["rng"])
        self.step = int(state["step"])
        self.history = json.loads(state["history"])
        logger.info("resumed from %s at step %d", ckpt, self.step)
        return True

    # --------------------------------------------------------------- loop
    def fit(self) -> dict[str, Any]:
        cfg = self.cfg
        if cfg.threads:
            torch.set_num_threads(cfg.threads)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_text(self.run_dir / "config.json", json.dumps(self.run_config, indent=2, default=str))
        if cfg.resume:
            self.try_resume()
        else:
            refuse_to_overwrite(self.run_dir)
        self._logger = RunLogger(self.run_dir, cfg.wandb, self.run_config)
        t_start = time.time()
        bar = tqdm(total=cfg.steps, initial=self.step, desc="train", disable=not cfg.progress, dynamic_ncols=True)
        self.model.train()
        try:
            while self.step < cfg.steps:
                gen = torch.Generator().manual_seed(cfg.seed * 1_000_003 + self.step)
                batch = self.task.batch(self.step, gen)
                loss, metrics = self.task.loss(self.model, batch)
                if not torch.isfinite(loss):
                    raise FloatingPointError(f"loss is {loss.item()} at step {self.step}: "
                                             f"lower the lr or check the data")
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                gnorm = torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.optim_cfg.grad_clip)
                self.optimizer.step()
                self.scheduler.step()
                self.step += 1
                metrics.update(self.task.after_step(self.model, self.step))
                if self.step % cfg.log_every == 0:
                    self.log({**{f"losses/{k}": v for k, v in metrics.items()},
                              "charts/lr": self.scheduler.get_last_lr()[0], "charts/grad_norm": float(gnorm)},
                             self.step)
                bar.update(1)
                bar.set_postfix(loss=f"{loss.item():.4f}")
                timed_out = cfg.max_minutes and (time.time() - t_start) / 60 >= cfg.max_minutes
                if self.step % cfg.eval_every == 0 or self.step == cfg.steps or timed_out:
                    self._evaluate()
                if self.step % cfg.ckpt_every == 0 or self.step == cfg.steps or timed_out:
                    self.save()
                if timed_out:
                    logger.info("stopping after %.1f min (max_minutes); resume with --resume true",
                                cfg.max_minutes)
                    break
        finally:
            bar.close()
            self._logger.close()
        report = {"step": self.step, "finished": self.step >= cfg.steps, "history": self.history,
                  "final": self.history[-1] if self.history else {}}
        atomic_write_text(self.run_dir / "report.json", json.dumps(report, indent=2))
        return report

    def _evaluate(self) -> None:
        self.model.eval()
        with torch.no_grad():
            metrics = self.task.evaluate(self.model)
        self.model.train()
        self.log({f"eval/{k}": v for k, v in metrics.items()}, self.step)
        self.history.append({"step": self.step, **metrics})
        logger.info("eval @ %d: %s", self.step, ", ".join(f"{k}={v:.4g}" for k, v in metrics.items()))
