"""Co-fine-tuned Moto policy vs the same backbone without motion tokens, against the number of demos.

For every (task, demos, variant) this runs ``moto-rl finetune-policy`` with one recipe (same
steps, lr, batch, seed) and evaluates the policy on fresh env seeds (1000, 1001, ...):

* ``moto``       init from the prior (pre-trained Moto-GPT), co-fine-tuned with Eq. 3;
* ``no_motion``  the paper's "w/o Motion Token" ablation: the same backbone from scratch, no
                 motion tokens in the sequence, action loss only.

Results accumulate in ``OUT/results.json`` (a rerun skips finished runs, so a killed benchmark
resumes), a plot goes to ``OUT/policy_vs_demos.png``, and the last lines are RESULT lines.

    python benchmarks/policy.py [--steps 600] [--episodes 20] [--demos 5,10,25]
        [--tasks drawer-open,door-open,button-press-topdown] [--other-demos 10]
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from moto_rl.commands.finetune_policy import run as finetune
from moto_rl.training.policy_train import FinetuneConfig
from moto_rl.training.trainer import OptimConfig, TrainerConfig

VARIANTS = {"moto": "prior", "no_motion": "no-motion"}


def plan(tasks: list[str], demos: list[int], other_demos: list[int]) -> list[tuple[str, int, str]]:
    runs = []
    for task in tasks:
        for n in (demos if task == tasks[0] else other_demos):
            for v in VARIANTS:
                runs.append((task, n, v))
    # headline first: the first task at 10 demos (or the middle count)
    head = 10 if 10 in demos else demos[len(demos) // 2]
    return sorted(runs, key=lambda r: not (r[0] == tasks[0] and r[1] == head))  # stable sort


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", default="drawer-open,door-open,button-press-topdown")
    ap.add_argument("--demos", default="5,10,25", help="demo counts for the first task")
    ap.add_argument("--other-demos", default="10", help="demo counts for the other tasks")
    ap.add_argument("--steps", type=int, default=600)
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--data", default="data/demos")
    ap.add_argument("--out", default="runs/bench_policy")
    ap.add_argument("--model", default="moto-metaworld")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    tasks = [t for t in args.tasks.split(",") if t]
    demos = [int(x) for x in args.demos.split(",")]
    other = [int(x) for x in args.other_demos.split(",")]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    res_path = out / "results.json"
    results = json.loads(res_path.read_text()) if res_path.exists() else {}
    for task, n, variant in plan(tasks, demos, other):
        key = f"{task}/{n}/{variant}"
        if key in results:
            continue
        t0 = time.time()
        cfg = FinetuneConfig(task=task, demos=n, data=args.data, prior=args.model, init=VARIANTS[variant],
                             eval_episodes=args.episodes,
                             train=TrainerConfig(out=str(out / task / f"{n}demos_{variant}"), steps=args.steps,
                                                 batch_size=32, eval_every=max(1, args.steps // 3),
                                                 ckpt_every=max(1, args.steps // 3), seed=args.seed,
                                                 threads=args.threads, resume=True, progress=False),
                             optim=OptimConfig(lr=3e-4, warmup_steps=100))
        summary = finetune(cfg)[task]
        results[key] = {"success_rate": summary["success_rate"], "mean_length": summary["mean_length"],
                        "minutes": (time.time() - t0) / 60}
        res_path.write_text(json.dumps(results, indent=2))
        print(f"{key}: success {summary['success_rate']:.2f} ({(time.time() - t0) / 60:.1f} min)", flush=True)
    plot(results, out / "policy_vs_demos.png")
    for key, r in sorted(results.items()):
        task, n, variant = key.split("/")
        suffix = "" if variant == "moto" else f"_{variant}"
        print(f"RESULT {task.replace('-', '_')}_success_{n}demos{suffix} {r['success_rate']:.3f}")


def plot(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = sorted({k.split("/")[0] for k in results})
    fig, axes = plt.subplots(1, len(tasks), figsize=(4 * len(tasks), 3.2), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        for variant, style in (("moto", "o-"), ("no_motion", "s--")):
            pts = sorted((int(k.split("/")[1]), r["success_rate"]) for k, r in results.items()
                         if k.startswith(task + "/") and k.endswith("/" + variant))
            if pts:
                ax.plot(*zip(*pts), style, label=variant)
        ax.set(title=task, xlabel="demos", ylabel="success rate", ylim=(-0.05, 1.05))
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)


if __name__ == "__main__":
    main()
