"""Does the prior read the instruction, or the scene? Ranking groups rescored under another task's words.

For each pair ``TASK:OTHER`` the cached ranking groups of TASK (``benchmarks/ranking.py --cache``:
expert, purposeful failure, noisy, random from one start state) are scored with `pmi` under
TASK's own instruction and under OTHER's, OTHER being the task that does the opposite to the same
object ("open the drawer" / "close the drawer"). A prior that reads the instruction should find
the expert's motion much less explained by the opposite words; one that reads the task from the
start frame (in Meta-World each task has its own layout and start state: a closed drawer is to be
opened) scores both instructions alike. Per pair it prints the expert's `pmi` under its own words,
how much it drops under the other's (nats per token), the same drop for the purposeful failure,
and expert-over-failure accuracy under each. The default pairs are of three kinds: both tasks
trained, the opposite task held out, and a held-out task under its trained counterpart's words.

    python benchmarks/ranking.py --cache runs/ranking_groups    # builds the groups
    python benchmarks/instruction_swap.py --cache runs/ranking_groups [--model moto-metaworld]
        [--groups 10] [--pairs drawer-open:drawer-close,...]

Ends with ``RESULT instruction_gap_<task>_vs_<other>`` (the expert's drop, one per pair) and
``RESULT instruction_gap_mean`` (their mean).
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from moto_rl.ranking import get_prior, pair_log_likelihoods

SCORED = ("expert", "failed")  # the classes of ranking.py's cached groups this reads
PAIRS = ("drawer-open:drawer-close,plate-slide:plate-slide-back,handle-pull:handle-press,"  # both trained
         "door-open:door-close,window-open:window-close,faucet-open:faucet-close,"  # the opposite held out
         "door-close:door-open,window-close:window-open,faucet-close:faucet-open,"  # held out, trained words
         "button-press-wall:button-press,plate-slide-back-side:plate-slide-back")


def cached_groups(cache: Path, task: str, n: int) -> list[dict[str, np.ndarray]]:
    """The expert and the purposeful failure of the first ``n`` cached groups of ``task``, by seed."""
    paths = sorted(cache.glob(f"{task}_*.npz"), key=lambda p: int(p.stem.rsplit("_", 1)[1]))[:n]
    groups = []
    for p in paths:
        with np.load(p) as z:
            groups.append({c: z[c] for c in SCORED})
    return groups


def swap_gaps(prior, task: str, other: str, groups) -> dict[str, np.ndarray]:
    """Per group: `pmi` (per-token mean) of the expert and the failure under ``task``'s
    instruction and under ``other``'s."""
    texts = [prior.instruction(task), "", prior.instruction(other)]
    out = {k: [] for k in ("expert_own", "expert_other", "failed_own", "failed_other")}
    for g in groups:
        lls = pair_log_likelihoods([g[c] for c in SCORED], texts, prior)
        for name, (ll, _) in zip(SCORED, lls):
            out[f"{name}_own"].append(float((ll[0] - ll[1]).mean()))
            out[f"{name}_other"].append(float((ll[2] - ll[1]).mean()))
    return {k: np.array(v) for k, v in out.items()}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default="moto-metaworld")
    ap.add_argument("--cache", required=True, help="ranking.py's group cache folder")
    ap.add_argument("--groups", type=int, default=10, help="groups per task (the first, by seed)")
    ap.add_argument("--pairs", default=PAIRS, help="TASK:OTHER,... (OTHER's instruction is the swap)")
    args = ap.parse_args()
    pairs = [tuple(p.split(":")) for p in args.pairs.split(",") if p]
    bad = [p for p in pairs if len(p) != 2]
    if bad:
        raise SystemExit(f"--pairs takes TASK:OTHER items, got {[':'.join(p) for p in bad]}")
    cache = Path(args.cache)
    prior = get_prior(args.model)
    unknown = sorted({t for p in pairs for t in p} - set(prior.info.instructions))
    if unknown:
        raise SystemExit(f"the prior has no instruction for {unknown}; it knows {sorted(prior.info.instructions)}")
    held = set(prior.info.heldout_tasks)
    gaps = {}
    for task, other in pairs:
        groups = cached_groups(cache, task, args.groups)
        if not groups:
            raise SystemExit(f"no cached groups for {task!r} in {cache}: run benchmarks/ranking.py --cache {cache} "
                             f"(with {task!r} among its tasks) first")
        r = swap_gaps(prior, task, other, groups)
        gap, f_gap = r["expert_own"] - r["expert_other"], r["failed_own"] - r["failed_other"]
        kinds = "/".join("held out" if t in held else "trained" for t in (task, other))
        print(f"{task} ({kinds}) under {prior.instruction(other)!r} instead of {prior.instruction(task)!r}, "
              f"{len(groups)} groups: expert pmi {r['expert_own'].mean():+.3f} -> {r['expert_other'].mean():+.3f} "
              f"(drop {gap.mean():+.3f}), failure's drop {f_gap.mean():+.3f}; expert over failure "
              f"{np.mean(r['expert_own'] > r['failed_own']):.2f} -> {np.mean(r['expert_other'] > r['failed_other']):.2f}",
              flush=True)
        gaps[f"{task}_vs_{other}".replace("-", "_")] = float(gap.mean())
    for name, v in gaps.items():
        print(f"RESULT instruction_gap_{name} {v:.3f}")
    print(f"RESULT instruction_gap_mean {np.mean(list(gaps.values())):.3f}")


if __name__ == "__main__":
    main()
