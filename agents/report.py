"""What a training run reports: evaluation rows, ``report.json`` and the success plot."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from moto_rl.agents.config import TrainConfig
from moto_rl.utils.io import atomic_write_text


def eval_row(frames: int, result) -> dict[str, Any]:
    """One evaluation (an :class:`~moto_rl.envs.evaluate.EvalResult`) at ``frames`` env frames."""
    return {"frames": frames, "success_rate": result.success_rate, "mean_length": result.mean_length,
            "env_return": result.mean_return}


def write_report(cfg: TrainConfig, frames: int, evals: list[dict[str, Any]], train: list[dict[str, Any]],
                 bc_weight: float) -> dict[str, Any]:
    """Write ``OUT/report.json`` and ``OUT/success.png``; returns the report."""
    run_dir = Path(cfg.out)
    report = {"task": cfg.task, "algo": cfg.algo, "reward": cfg.reward, "frames": frames,
              "bc_weight": bc_weight, "evals": evals, "train": train,
              "pre_rl_success": evals[0]["success_rate"] if evals else None,
              "final_success": evals[-1]["success_rate"] if evals else None}
    atomic_write_text(run_dir / "report.json", json.dumps(report, indent=2))
    plot_success(report, run_dir / "success.png")
    return report


def plot_success(report: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.2))
    if report["evals"]:
        ax.plot([e["frames"] for e in report["evals"]], [e["success_rate"] for e in report["evals"]], "o-",
                label="eval (deterministic)")
    train = [r for r in report["train"] if "success_rate" in r]
    if train:
        ax.plot([r["frames"] for r in train], [r["success_rate"] for r in train], ".", alpha=0.5,
                label="rollouts (stochastic)")
    ax.set(xlabel="env frames", ylabel="success rate", ylim=(-0.05, 1.05),
           title=f"{report['algo']} {report['task']} ({report['reward']} reward)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
