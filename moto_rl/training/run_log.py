"""Metrics of a run: TensorBoard always (``RUN/tb``), wandb when asked (offline by default).

Shared by the supervised trainer and the RL loop so both log the same way.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any


class RunLogger:
    def __init__(self, run_dir: Path, use_wandb: bool = False, config: dict[str, Any] | None = None):
        from torch.utils.tensorboard import SummaryWriter

        self._writer = SummaryWriter(str(Path(run_dir) / "tb"))
        self._wandb = None
        if use_wandb:
            import wandb

            os.environ.setdefault("WANDB_MODE", "offline")
            self._wandb = wandb.init(project="moto_rl", dir=str(run_dir), config=config or {},
                                     resume="allow", id=Path(run_dir).name.replace("/", "_"))

    def log(self, metrics: dict[str, float], step: int) -> None:
        for k, v in metrics.items():
            self._writer.add_scalar(k, v, step)
        if self._wandb is not None:
            self._wandb.log(metrics, step=step)

    def close(self) -> None:
        self._writer.close()
        if self._wandb is not None:
            self._wandb.finish()
