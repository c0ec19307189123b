"""Where along the trajectory does `pmi` tell the expert from the purposeful failure?

For each task, the first ``--groups`` cached ranking groups (``benchmarks/ranking.py --cache``) are
scored under the task's instruction and under none, and each pair's ``pmi`` term (conditional minus
unconditional log-likelihood per token) is averaged over the first and the second half of the
trajectory's pairs, for the expert and for the purposeful failure (``--failure perturbed``: the
expert aimed at a shifted target, from the groups themselves; ``stopped``: the expert stopping half
way, from ``CACHE/stopped/``, written by ``ranking.py --failure stopped``). A stopped expert equals
the expert in its first half, so the second halves show whether the prior prefers the task's own
motion to a still hand.

    python benchmarks/ranking.py --cache runs/ranking_groups --failure stopped   # builds the groups
    python benchmarks/pmi_halves.py --cache runs/ranking_groups [--failure stopped] [--groups 10]
        [--tasks plate-slide-back-side,button-press-wall,...] [--model moto-metaworld]

Ends with ``RESULT second_half_gap_<task>`` (the expert's second-half `pmi` minus the failure's,
nats per token; positive = the expert preferred) per task and ``RESULT second_half_gap_mean``.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from moto_rl.ranking import get_prior, pair_log_likelihoods

FAILURES = ("perturbed", "stopped")


def cached_pairs(cache: Path, task: str, failure: str, n: int) -> list[dict[str, np.ndarray]]:
    """{"expert", "failed"} of the first ``n`` cached groups of ``task`` (by seed) that have ``failure``."""
    out = []
    paths = sorted(cache.glob(f"{task}_*.npz"), key=lambda p: int(p.stem.rsplit("_", 1)[1]))
    for p in paths:
        fail_path = p if failure == "perturbed" else cache / "stopped" / p.name
        if not fail_path.is_file():
            continue
        with np.load(p) as z, np.load(fail_path) as f:
            out.append({"expert": z["expert"], "failed": f["failed"]})
        if len(out) == n:
            break
    return out


def half_means(prior, task: str, groups) -> np.ndarray:
    """(groups, 4): the expert's first / second half `pmi`, then the failure's."""
    texts = [prior.instruction(task), ""]
    rows = []
    for g in groups:
        row = []
        for ll, _ in pair_log_likelihoods([g["expert"], g["failed"]], texts, prior):
            pmi = ll[0] - ll[1]
            h = len(pmi) // 2
            row += [pmi[:h].mean(), pmi[h:].mean()]
        rows.append(row)
    return np.array(rows)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default="moto-metaworld")
    ap.add_argument("--cache", required=True, help="ranking.py's group cache folder")
    ap.add_argument("--failure", default="stopped", choices=FAILURES)
    ap.add_argument("--groups", type=int, default=10, help="groups per task (the first, by seed)")
    ap.add_argument("--tasks", default="plate-slide-back-side,button-press-wall,faucet-close,door-close,"
                                        "window-close,drawer-open")
    args = ap.parse_args()
    cache = Path(args.cache)
    prior = get_prior(args.model)
    tasks = [t for t in args.tasks.split(",") if t]
    unknown = sorted(set(tasks) - set(prior.info.instructions))
    if unknown:
        raise SystemExit(f"the prior has no instruction for {unknown}; it knows {sorted(prior.info.instructions)}")
    held = set(prior.info.heldout_tasks)
    gaps = {}
    for task in tasks:
        groups = cached_pairs(cache, task, args.failure, args.groups)
        if not groups:
            raise SystemExit(f"no cached {args.failure!r} groups for {task!r} in {cache}: run benchmarks/ranking.py "
                             f"--cache {cache} --failure {args.failure} (with {task!r} among its tasks) first")
        m = half_means(prior, task, groups).mean(axis=0)
        kind = "held out" if task in held else "trained"
        print(f"{task} ({kind}), {len(groups)} groups: pmi first / second half: expert {m[0]:+.3f} / {m[1]:+.3f}, "
              f"{args.failure} failure {m[2]:+.3f} / {m[3]:+.3f}", flush=True)
        gaps[task.replace("-", "_")] = float(m[1] - m[3])
    for name, v in gaps.items():
        print(f"RESULT second_half_gap_{name} {v:.3f}")
    print(f"RESULT second_half_gap_mean {np.mean(list(gaps.values())):.3f}")


if __name__ == "__main__":
    main()
