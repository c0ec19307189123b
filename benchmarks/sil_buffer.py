"""What did self-imitation keep? The kept episodes of `--algo sil` runs, read from their checkpoints.

For each run folder (a ``moto-rl train`` / ``benchmarks/train.py`` run with ``--self-imitation-top``)
the latest checkpoint holds the kept-episode buffer (the last ``self_imitation_keep`` kept rollouts,
with their per-step MotoReward and success) and the ranking window (the last 64 returns). This
prints, per run:

* the buffer's size and success share;
* how well each part of the episode's MotoReward tells the kept successes from the kept failures:
  the AUC of the whole return and of each chunked reward window's return (the GPT's
  ``sequence_length`` pairs; the last window is what ``--reward-span last`` pays), success over
  failure, 0.5 = no better than chance;
* the success share the buffer would have at stricter cuts: the kept episodes whose return clears
  the window's q-quantile, for a few q (an offline view of ``--self-imitation-top``; the policy
  that collected them would have differed).

The kept episodes were already chosen by their return, so these are statements about what the
ranking lets through, not about all rollouts.

    python benchmarks/sil_buffer.py runs/train/sil_seed0 runs/train/sil_seed1 [--quantiles 0.5,0.75,0.9]

Ends with ``RESULT sil_buffer_success_<i>``, ``RESULT sil_buffer_auc_all_<i>`` and
``RESULT sil_buffer_auc_last_window_<i>`` per run, in the order given (nan where the buffer holds
only one class).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from moto_rl.prior import MotoPrior
from moto_rl.ranking import auc, chunked_windows
from moto_rl.training.checkpoint import latest_checkpoint, load_state


def window_bounds(max_steps: int, dt: int, window: int) -> list[tuple[int, int]]:
    """Env-step ranges [lo, hi) of the chunked reward windows of a ``max_steps`` episode: pair p
    (1-based, covering steps (p-1)*dt .. p*dt) is paid at step index p*dt - 1; the windows are
    ``moto_rl.ranking.chunked_windows``, the last one reaching to the episode's end."""
    windows = chunked_windows(max_steps // dt, window)
    return [(lo * dt, hi * dt if k < len(windows) - 1 else max_steps) for k, (lo, hi) in enumerate(windows)]


def read_run(run: Path) -> tuple[dict, dict]:
    ckpt = latest_checkpoint(run)
    if ckpt is None:
        raise SystemExit(f"{run}: no checkpoint (expected {run}/checkpoints/<frames>/state.pt)")
    sil = load_state(ckpt).get("self_imitation") or {}
    if not sil.get("n"):
        raise SystemExit(f"{ckpt}: no kept self-imitation episodes (was it run with --self-imitation-top?)")
    return json.loads((run / "run_config.json").read_text()), {**sil, "checkpoint": ckpt}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="+", type=Path, help="run folders (each with checkpoints/ and run_config.json)")
    ap.add_argument("--quantiles", default="0.5,0.75,0.9", help="window quantiles to re-cut the buffer at")
    args = ap.parse_args()
    qs = [float(q) for q in args.quantiles.split(",")]
    priors: dict[str, MotoPrior] = {}
    results = []
    for run in args.runs:
        cfg, sil = read_run(run)
        if cfg["prior"] not in priors:
            priors[cfg["prior"]] = MotoPrior.from_pretrained(cfg["prior"])
        prior = priors[cfg["prior"]]
        rewards = sil["rewards"].double().numpy()  # (n, max_steps)
        success = sil["successes"].numpy().astype(bool).any(-1)
        window = np.asarray(sil["returns"], dtype=float)
        total = rewards.sum(-1)
        print(f"{run} ({sil['checkpoint'].name} frames, reward_span {cfg.get('reward_span', 'all')}, "
              f"top {cfg.get('self_imitation_top')}, group {cfg.get('self_imitation_group', 1)}): "
              f"{len(success)} kept, {success.mean():.2f} successes")
        if success.any():
            print(f"  mean kept return: successes {total[success].mean():.2f}"
                  + (f", failures {total[~success].mean():.2f}" if (~success).any() else ""))
        a_all = auc(total[success], total[~success])
        parts = [f"all {a_all:.2f}"]
        a_win = []
        for lo, hi in window_bounds(rewards.shape[1], prior.dt, prior.steps):
            a_win.append(auc(rewards[success, lo:hi].sum(-1), rewards[~success, lo:hi].sum(-1)))
            parts.append(f"steps {lo}-{hi} {a_win[-1]:.2f}")
        print("  AUC success over failure by return of: " + ", ".join(parts))
        # the buffer's return is what the ranking saw: the paid span's (``reward_span``) sum
        for q in qs:
            cut = float(np.quantile(window, q))
            keep = total >= cut
            share = f"{success[keep].mean():.2f}" if keep.any() else "-"
            print(f"  at the window's {q:.2f} quantile ({cut:.2f}): {int(keep.sum())} of {len(keep)} kept, "
                  f"success share {share}")
        results.append((success.mean(), a_all, a_win[-1]))
    for i, (share, a_all, a_last) in enumerate(results):
        print(f"RESULT sil_buffer_success_{i} {share:.3f}")
        print(f"RESULT sil_buffer_auc_all_{i} {a_all:.3f}")
        print(f"RESULT sil_buffer_auc_last_window_{i} {a_last:.3f}")


if __name__ == "__main__":
    main()
