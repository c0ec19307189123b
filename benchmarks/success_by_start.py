"""Where on a Meta-World task's start distribution do Moto policies succeed and fail?

Each policy folder is evaluated like a final (deterministic, ``--episodes`` fresh episodes from
seed 100000 on, ``--max-steps``), one success per episode, and every episode's start state is
read back for its object's x position (the simulator state at reset, ``state[4]``: the first
object, drawer-open's handle). Success is printed per x bin (``--bins``) and as one line per policy
with the episodes sorted by x. All policies run the same episodes, so bins compare paired: one
policy's gain in a bin against another's loss in the next says that fine-tuning moved where the
policy succeeds, not only how often.

The per-episode successes come from the caches ``moto_rl.agents.report.fresh_eval`` keeps: the
start cache in the policy's own folder, ``fresh_eval_<task>_<n>ep_<steps>steps.json`` (written by
the start's evaluation in ``benchmarks/train.py`` and ``moto-rl train --final-episodes``), and for a
run's final (``RUN/final`` beside ``RUN/report.json``) ``RUN/final_eval_<n>ep_<steps>steps.json``,
which ``benchmarks/train.py --final-episodes`` shares and where a missing one is written. A policy
already evaluated in either is not run again.

    python benchmarks/success_by_start.py START/final RUN0/final RUN1/final --task drawer-open \\
        --episodes 100 --max-steps 125

Ends with ``RESULT success_by_start_<i>_bin<j> <rate>`` per policy i (in the order given) and bin j
(from the lowest x), and ``RESULT success_by_start_<i> <rate>`` over all episodes.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from moto_rl.agents.report import (FRESH_EVAL_SEED, cached_fresh_eval, final_eval_cache, fresh_eval_key,
                                   fresh_eval_record, start_eval_cache)
from moto_rl.envs import get_task, make

OBJECT_X = 4  # Meta-World's state: hand xyz (0-2), gripper (3), first object xyz (4-6), ...


def start_positions(task: str, episodes: int) -> np.ndarray:
    """The first object's x at reset of episodes ``FRESH_EVAL_SEED, FRESH_EVAL_SEED + 1, ...``."""
    env = make(task, image_size=32, max_episode_steps=1)
    try:
        xs = []
        for e in range(episodes):
            env.reset(seed=FRESH_EVAL_SEED + e)
            xs.append(float(env.unwrapped.state[OBJECT_X]))
        return np.array(xs)
    finally:
        env.close()


def cached_successes(policy: Path, task: str, episodes: int, max_steps: int) -> np.ndarray:
    """From the first valid cache of: the start cache in the policy's folder; for a run's final, the
    run's final cache (where a missing evaluation goes, so ``benchmarks/train.py`` reads it too)."""
    caches = [(start_eval_cache(policy, task, episodes, max_steps, policy.parent), None)]
    report = policy.parent / "report.json"
    if policy.name == "final" and report.is_file():  # a run's final (perhaps also another run's start)
        frames = int(json.loads(report.read_text())["frames"])
        caches.append((final_eval_cache(policy.parent, episodes, max_steps), frames))
    key = fresh_eval_key(policy, task, episodes, max_steps)  # hashes the weights once; frames varies below
    for cache, frames in caches:
        if (old := cached_fresh_eval(cache, {**key, "frames": frames})):
            return np.array(old["successes"], bool)
    cache, frames = caches[-1]
    record = fresh_eval_record(policy, task, episodes, max_steps, cache, frames, key={**key, "frames": frames})
    return np.array(record["successes"], bool)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("policies", nargs="+", type=Path, help="Moto policy folders (a start, runs' finals)")
    ap.add_argument("--task", default="drawer-open")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--max-steps", type=int, default=125)
    ap.add_argument("--bins", type=int, default=4, help="equal-width x bins over the episodes' range")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    if get_task(args.task).suite != "metaworld":
        ap.error(f"--task {args.task!r} is a {get_task(args.task).suite} task; start positions are read "
                 f"from Meta-World's object state only")
    if args.episodes < 1 or args.bins < 1:
        ap.error(f"--episodes and --bins must be >= 1, got {args.episodes} and {args.bins}")
    missing = [str(p) for p in args.policies if not (p / "config.json").is_file()]
    if missing:
        ap.error(f"not a policy folder (no config.json): {', '.join(missing)}")
    import torch

    torch.set_num_threads(args.threads)
    xs = start_positions(args.task, args.episodes)
    edges = np.linspace(xs.min(), xs.max(), args.bins + 1)
    which = np.clip(np.searchsorted(edges, xs, side="right") - 1, 0, args.bins - 1)
    order = np.argsort(xs, kind="stable")
    print(f"{args.task}: {args.episodes} fresh episodes, object x bins "
          + ", ".join(f"[{lo:+.3f}, {hi:+.3f}]: {int((which == j).sum())}"
                      for j, (lo, hi) in enumerate(zip(edges[:-1], edges[1:]))))
    results = []
    for i, policy in enumerate(args.policies):
        ok = cached_successes(policy, args.task, args.episodes, args.max_steps)
        per_bin = [float(ok[which == j].mean()) if (which == j).any() else float("nan") for j in range(args.bins)]
        results.append((ok, per_bin))
        print(f"{i} {policy}: {ok.mean():.2f} overall, per bin " + " ".join(f"{r:.2f}" for r in per_bin))
        print(f"  by x: {''.join('1' if s else '.' for s in ok[order])}")
    for i, (ok, per_bin) in enumerate(results):
        for j, rate in enumerate(per_bin):
            print(f"RESULT success_by_start_{i}_bin{j} {rate:.3f}")
        print(f"RESULT success_by_start_{i} {ok.mean():.3f}")


if __name__ == "__main__":
    main()
