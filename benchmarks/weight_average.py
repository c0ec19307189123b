"""Does averaging a run's last checkpoints give a better policy than its last one?

For each run folder (a ``moto-rl train`` / ``benchmarks/train.py`` run) and each k in ``--last``,
the policy weights of the run's newest k checkpoints are averaged uniformly
(``moto_rl.training.checkpoint.average_model_checkpoints``, into ``<run>/average_last<k>``) and
evaluated like a final (deterministic, ``--episodes`` fresh episodes from seed 100000 on, the
runs' ``--max-steps``; cached in ``<run>/average_last<k>_eval_<n>ep_<steps>steps.json``). k = 1 is
the newest checkpoint itself, the run's final (evaluated as ``<run>/final`` into the final's cache,
``final_eval_<n>ep_<steps>steps.json``, which ``benchmarks/train.py --final-episodes`` shares). Checkpoints are what the run kept: pass
``--set ckpt_every=2000 --set keep_checkpoints=25`` to a 50k-frame run to keep one per batch.

The averaged policy is only evaluated, never trained further or used to collect, so a run's
training is the same whether or not this is applied afterwards: per run, k = 1 and k > 1 are a
paired comparison on the same 100 episodes.

    python benchmarks/weight_average.py runs/train/sil_seed0 runs/train/sil_seed1 --last 1,5,10

Ends with ``RESULT weight_average_last<k>_success_<i>`` per run (in the order given) and k, and
``RESULT weight_average_last<k>_mean`` per k over the runs.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from moto_rl.agents.report import eval_tag, final_eval_cache, fresh_eval
from moto_rl.training.checkpoint import average_model_checkpoints, list_checkpoints


def parse_ints(text: str) -> list[int]:
    values = [int(v) for v in text.split(",") if v.strip()]
    if not values or min(values) < 1:
        raise SystemExit(f"--last takes positive checkpoint counts like 1,5,10, got {text!r}")
    return values


def final_frames(run: Path) -> int | None:
    """The frames of the run's ``final`` policy (from its report), None when it has none yet."""
    report = run / "report.json"
    if not (run / "final").is_dir() or not report.is_file():
        return None
    return int(json.loads(report.read_text())["frames"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="+", type=Path, help="run folders (each with checkpoints/ and run_config.json)")
    ap.add_argument("--last", default="1,5,10", help="how many of the newest checkpoints to average")
    ap.add_argument("--episodes", type=int, default=100, help="fresh evaluation episodes per policy")
    ap.add_argument("--max-steps", type=int, default=None, help="episode length (default: the run's max_steps)")
    args = ap.parse_args()
    lasts = parse_ints(args.last)
    table: dict[int, list[float]] = {k: [] for k in lasts}
    for run in args.runs:
        ckpts = list_checkpoints(run)
        if len(ckpts) < max(lasts):
            raise SystemExit(f"{run}: {len(ckpts)} checkpoints, --last asks for up to {max(lasts)} "
                             f"(rerun with --set keep_checkpoints=N to keep more)")
        cfg = json.loads((run / "run_config.json").read_text())
        steps = args.max_steps or int(cfg["max_steps"])
        for k in lasts:
            chosen = ckpts[-k:]
            frames = [int(c.name) for c in chosen]
            if k == 1 and final_frames(run) == frames[-1]:
                # the run's final is its newest checkpoint's model: share the final's cache (benchmarks/train.py's)
                folder, cache, key = run / "final", final_eval_cache(run, args.episodes, steps), frames[-1]
            else:
                folder = chosen[0] / "model" if k == 1 else average_model_checkpoints(chosen, run / f"average_last{k}")
                cache = run / f"average_last{k}_eval_{eval_tag(args.episodes, steps)}.json"
                key = frames[0] * 10**9 + frames[-1]  # a later average over other checkpoints is recomputed
            rate = fresh_eval(folder, cfg["task"], args.episodes, steps, cache, key)
            table[k].append(rate)
            print(f"{run}: last {k} checkpoints (frames {frames[0]}-{frames[-1]}): "
                  f"{rate:.3f} on {args.episodes} fresh episodes", flush=True)
    for k in lasts:
        for i, rate in enumerate(table[k]):
            print(f"RESULT weight_average_last{k}_success_{i} {rate:.3f}")
    for k in lasts:
        print(f"RESULT weight_average_last{k}_mean {np.mean(table[k]):.3f}")


if __name__ == "__main__":
    main()
