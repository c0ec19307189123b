"""RL fine-tuning on drawer-open: does Moto's likelihood alone make the co-fine-tuned policy better?

One co-fine-tuned starting policy (``moto-rl finetune-policy`` defaults, 10 demos; ``--set demos=N``
co-fine-tunes it on N and every run imitates those N) is shared by every run. Then, with the same
frame budget, evaluation cadence and seeds:

* ``ppo``     PPO + imitation, MotoReward only (no env reward): ``moto-rl train --algo ppo``;
* ``sac``     SAC + imitation, MotoReward only: ``moto-rl train --algo sac``;
* ``sb3-sac`` stable-baselines3 SAC on the state with the env's dense reward (baseline);
* ``bc``      the imitation-only control: PPO's optimizer steps on the imitation term alone, no
              env steps and no reward (``moto-rl train --algo bc``), so that PPO's gain over it is
              the reward's doing (add it with ``--algos ppo,sac,sb3-sac,bc``);
* ``ppo-env`` the reward's upper bound: PPO + imitation exactly as ``ppo``, rewarded by the env's
              dense reward instead of MotoReward (``moto-rl train --algo ppo --reward env``), so
              that a gap between it and ``ppo`` is the reward's, not the RL's;
* ``ppo-zero`` the no-signal control: PPO + imitation exactly as ``ppo`` with every reward 0
              (``moto-rl train --reward none``): what PPO's updates do to the policy when the
              reward says nothing, so that ``ppo`` below it means MotoReward misleads, level with
              it that MotoReward carries no usable signal;
* ``sil``     reward-filtered self-imitation, MotoReward only: rollouts of the stochastic actor,
              ranked by their MotoReward return, the top ones joining the demos of the same
              imitation-only steps as ``bc`` (``moto-rl train --algo sil``; needs
              ``--set self_imitation_top=...``), so that its gain over ``bc`` is the ranking's.

The pre-RL success is the starting policy's evaluation (first eval of the PPO runs). Runs resume
when the benchmark is restarted (``moto-rl train --resume true``), finished ones are skipped. Ends
with RESULT lines (success at the budget: the last evaluation at or before ``--frames``, mean over
seeds; ``moto_reward_success_at_budget`` is the best of PPO, SAC and sil; ``*_last5_evals`` average
the last five evaluations of each seed, 50 episodes instead of 10); the plot goes to
``OUT/success_vs_frames_<frames>.png``. ``--final-episodes N`` also evaluates the start policy
and every Moto run's final policy (runs that ended at the budget) on N fresh episodes (seeds
100000 on, apart from the training evaluations'), cached beside each run's final and, for the
start, in the start policy's folder (so each seed's ``--out`` shares it): 10-episode evaluations
cannot tell 0.9 from 1.0. The success of the PPO and SAC runs' own (sampled) rollouts is printed
per 10k frames, with RESULT lines for the first and last 10k; for runs with self-imitation
(``--set self_imitation_top=0.25``) also how many rollouts the reward kept and how many of those
really succeeded (``*_self_imitation_kept_success``); and the mean episode return of each run's own
reward over its first and last 5 batches (``*_return_first5_batches``, ``*_return_last5_batches``).

    python benchmarks/train.py [--frames 50000] [--seeds 0,1] [--algos ppo,sac,sb3-sac] [--config train/sil]
        [--eval-every 5000] [--eval-episodes 10] [--threads 1] [--max-steps 200]
        [--set ppo.lmbda=1.0 --set ...]   # any other `moto-rl train` setting, for every run, on top
                                          # of the --config preset's (default: none)
                                          # (action_std: the Moto RL runs only)
        [--final-episodes 50]
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from moto_rl.agents import TrainConfig
from moto_rl.agents.config import EXPLORING_ALGOS
from moto_rl.agents.report import final_eval_cache, fresh_eval, start_eval_cache
from moto_rl.agents.train import prepare_policy
from moto_rl.agents.train import run as train
from moto_rl.config import load_config, parse_overrides, read_preset

NAMES = {"ppo": "ppo_moto", "sac": "sac_moto", "sb3-sac": "sb3_sac_env", "bc": "imitation_only",
         "ppo-env": "ppo_env", "ppo-zero": "ppo_zero", "sil": "sil_moto"}
# what each benchmark algo runs as: (moto-rl train --algo, --reward)
RUNS = {"ppo": ("ppo", "moto"), "sac": ("sac", "moto"), "sb3-sac": ("sb3-sac", "env"), "bc": ("bc", "moto"),
        "ppo-env": ("ppo", "env"), "ppo-zero": ("ppo", "none"), "sil": ("sil", "moto")}
MOTO_RL = ("ppo", "sac", "sil")  # the moto-rl train algos that collect rollouts and are paid by the reward


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="drawer-open")
    ap.add_argument("--frames", type=int, default=50_000)
    ap.add_argument("--seeds", default="0,1")
    ap.add_argument("--algos", default="ppo,sac,sb3-sac")
    ap.add_argument("--eval-every", type=int, default=5000)
    ap.add_argument("--eval-episodes", type=int, default=10)
    ap.add_argument("--policy", default="", help="starting policy; default: fine-tune one into OUT/policy")
    ap.add_argument("--finetune-steps", type=int, default=1500)
    ap.add_argument("--data", default="data/demos")
    ap.add_argument("--out", default="runs/bench_train")
    ap.add_argument("--model", default="moto-metaworld")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--reward-context", default="chunked",
                    help="MotoReward windows (chunked | sliding); runs recorded before 2026-12-13 session 3 used sliding")
    ap.add_argument("--max-steps", type=int, default=200,
                    help="env steps per episode, in training and in evaluation (a divisor of the algorithms' frames_per_batch)")
    ap.add_argument("--config", default="",
                    help="a `moto-rl train` preset under every run (e.g. train/sil); the flags here and --set "
                         "go on top of it; default: none, the config's own defaults")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="any other `moto-rl train` setting for every run, dotted keys allowed "
                         "(e.g. ppo.lmbda=1.0, sac.frames_per_batch=250); repeatable")
    ap.add_argument("--final-episodes", type=int, default=0,
                    help="also evaluate the start policy and each Moto run's final policy on this many fresh episodes")
    ap.add_argument("--report-only", action="store_true",
                    help="train nothing: report the runs that reached the budget, name the others")
    args = ap.parse_args()
    out = Path(args.out)
    policy = args.policy
    sets = parse_overrides(args.set)
    algos = args.algos.split(",")
    unknown = [a for a in algos if a not in RUNS]
    if unknown:  # before any training: a typo must not surface after an hour of the runs before it
        ap.error(f"unknown algo {unknown[0]!r} in --algos; choose from {', '.join(RUNS)}")
    if args.config:
        try:
            read_preset(args.config)
        except ValueError as exc:
            ap.error(str(exc))
    if not policy and not args.report_only:  # the default recipe's co-fine-tuned start, shared by every run
        from moto_rl.prior import MotoPrior

        # co-fine-tuned on the demos the runs imitate (``--set demos=N``)
        demos = {"demos": sets["demos"]} if "demos" in sets else {}
        start = TrainConfig(task=args.task, prior=args.model, demo_data=args.data, finetune_steps=args.finetune_steps,
                            out=str(out), threads=args.threads, progress=False, **demos)
        policy = str(prepare_policy(start, MotoPrior.from_pretrained(args.model)))
    reports: dict[str, list[dict]] = {}
    for algo in algos:
        for seed in [int(s) for s in args.seeds.split(",")]:
            run_dir = out / f"{algo}_seed{seed}"
            rep_path = run_dir / "report.json"
            if rep_path.is_file() and json.loads(rep_path.read_text())["frames"] >= args.frames:
                rep = json.loads(rep_path.read_text())
            elif args.report_only:
                print(f"{algo} seed {seed}: not at {args.frames} frames yet (left out)", flush=True)
                continue
            else:
                run = dict(task=args.task, algo=RUNS[algo][0], reward=RUNS[algo][1],
                           policy=policy, prior=args.model, frames=args.frames, seed=seed,
                           max_steps=args.max_steps, eval_every=args.eval_every, ckpt_every=args.eval_every,
                           eval_episodes=args.eval_episodes, out=str(run_dir),
                           resume=(run_dir / "checkpoints").is_dir(), threads=args.threads,
                           reward_context=args.reward_context, progress=False, demo_data=args.data,
                           final_episodes=0)  # the finals are this script's (--final-episodes)
                # the exploration noise is the Moto actor's: the imitation-only control samples no
                # actions and SB3's SAC has its own actor, so the setting does not reach them
                noiseless = RUNS[algo][0] not in EXPLORING_ALGOS
                own = {k: v for k, v in sets.items() if not (k == "action_std" and noiseless)}
                rep = train(load_config(TrainConfig, args.config or None, overrides={**run, **own}))
            reports.setdefault(algo, []).append(dict(rep, seed=seed))
            print(f"{algo} seed {seed}: {[(e['frames'], e['success_rate']) for e in rep['evals']]}", flush=True)
    # a run extended past this budget (a later, longer benchmark) is read at the budget
    reports = {a: [dict(r, evals=[e for e in r["evals"] if e["frames"] <= args.frames]) for r in reps]
               for a, reps in reports.items()}
    plot(reports, out / f"success_vs_frames_{args.frames}.png", args.task)
    # the Moto start policy's success (the sb3 baseline starts from scratch and has none)
    pre = [r["pre_rl_success"] for a, reps in reports.items() if RUNS[a][0] != "sb3-sac" for r in reps]
    if pre:
        print(f"RESULT pre_rl_success {np.mean(pre):.3f}")
    at_budget = {a: float(np.mean([r["evals"][-1]["success_rate"] for r in reps])) for a, reps in reports.items()}
    # one evaluation is 10 episodes: the mean of the last five per seed is the steadier figure
    last5 = {a: float(np.mean([[e["success_rate"] for e in r["evals"][-5:]] for r in reps]))
             for a, reps in reports.items()}
    for algo, v in at_budget.items():
        print(f"RESULT {NAMES[algo]}_success_at_budget {v:.3f}")
        print(f"RESULT {NAMES[algo]}_success_last5_evals {last5[algo]:.3f}")
    moto = [v for a, v in at_budget.items() if a in MOTO_RL]
    if moto:
        print(f"RESULT moto_reward_success_at_budget {max(moto):.3f}")
    report_sampled(reports, args.frames)
    if args.final_episodes:
        report_final(args, policy or str(out / "policy" / "final"), reports)


def report_sampled(reports: dict, frames: int, block: int = 10_000, batches: int = 5) -> None:
    """The success rate of the RL runs' own rollouts (sampled actions, the episodes the reward
    scores) per ``block`` frames, per seed, from each report's training rows; RESULT lines for the
    first and the last block. The evaluations above measure the deterministic policy instead. Also
    the mean episode return (of the run's own reward, as the run normalised it) over the first and
    the last ``batches`` batches: whether the run climbed its reward. For PPO, the approximate KL
    that each batch's updates moved the policy by (PPO's and the imitation's steps together), in the
    first batch (where the kept set of self-imitation is still empty and the demos are fit, so
    mostly PPO's) and on average."""
    for algo in [a for a, (train_algo, _) in RUNS.items() if train_algo in MOTO_RL]:
        firsts, lasts, kept_rates, ret_first, ret_last, kl_first, kl_mean = [], [], [], [], [], [], []
        for rep in reports.get(algo, []):
            rows = [r for r in rep.get("train", []) if "success_rate" in r and r["frames"] <= frames]
            if not rows:
                continue
            blocks: dict[int, list[float]] = {}
            for r in rows:  # frames (lo, lo + block] fall in block lo // block
                blocks.setdefault((r["frames"] - 1) // block, []).append(r["success_rate"])
            means = [float(np.mean(v)) for _, v in sorted(blocks.items())]
            firsts.append(means[0])
            lasts.append(means[-1])
            print(f"{algo} seed {rep['seed']}: sampled-rollout success per {block // 1000}k frames: "
                  + " ".join(f"{m:.2f}" for m in means))
            returns = [r["episode_return"] for r in rows if "episode_return" in r]
            if len(returns) >= 2 * batches:
                ret_first.append(float(np.mean(returns[:batches])))
                ret_last.append(float(np.mean(returns[-batches:])))
                print(f"{algo} seed {rep['seed']}: episode return, first {batches} batches {ret_first[-1]:.2f}, "
                      f"last {batches} {ret_last[-1]:.2f}")
            kls = [r["approx_kl"] for r in rows if "approx_kl" in r]
            if kls:
                kl_first.append(kls[0])
                kl_mean.append(float(np.mean(kls)))
                print(f"{algo} seed {rep['seed']}: approx. KL per batch, first {kl_first[-1]:.3f}, "
                      f"mean {kl_mean[-1]:.3f}")
            kept = [(r["sil_kept_success"] * r["sil_kept_batch"], r["sil_kept_batch"]) for r in rows
                    if r.get("sil_kept_batch")]
            if kept:  # a self-imitation run: how often the episodes the reward kept really succeeded
                rate = sum(k for k, _ in kept) / sum(n for _, n in kept)
                kept_rates.append(rate)
                print(f"{algo} seed {rep['seed']}: self-imitation kept {sum(n for _, n in kept):.0f} episodes, "
                      f"{rate:.2f} of them successes")
        if firsts:
            print(f"RESULT {NAMES[algo]}_sampled_success_first{block // 1000}k {np.mean(firsts):.3f}")
            print(f"RESULT {NAMES[algo]}_sampled_success_last{block // 1000}k {np.mean(lasts):.3f}")
        if kept_rates:
            print(f"RESULT {NAMES[algo]}_self_imitation_kept_success {np.mean(kept_rates):.3f}")
        if ret_first:
            print(f"RESULT {NAMES[algo]}_return_first{batches}_batches {np.mean(ret_first):.3f}")
            print(f"RESULT {NAMES[algo]}_return_last{batches}_batches {np.mean(ret_last):.3f}")
        if kl_first:
            print(f"RESULT {NAMES[algo]}_kl_first_batch {np.mean(kl_first):.3f}")
            print(f"RESULT {NAMES[algo]}_kl_mean_batch {np.mean(kl_mean):.3f}")


def report_final(args, start_policy: str, reports: dict) -> None:
    import torch

    torch.set_num_threads(args.threads)
    n, out = args.final_episodes, Path(args.out)
    pre = fresh_eval(Path(start_policy), args.task, n, args.max_steps,
                     start_eval_cache(Path(start_policy), args.task, n, args.max_steps, out), None)
    print(f"start policy on {n} fresh episodes: {pre:.3f}", flush=True)
    print(f"RESULT pre_rl_success_{n}ep {pre:.3f}")
    for algo, reps in reports.items():
        if algo == "sb3-sac":
            continue  # its policy is an SB3 MLP on the state, not a Moto policy
        rates = []
        for rep in reps:
            seed = rep["seed"]
            run_dir = out / f"{algo}_seed{seed}"
            if rep["frames"] != args.frames:  # OUT/final is the policy of a longer run
                print(f"{algo} seed {seed}: ran to {rep['frames']} frames, its final policy is not the one at "
                      f"{args.frames} (left out of the {n}-episode evaluation)")
                continue
            rates.append(fresh_eval(run_dir / "final", args.task, n, args.max_steps,
                                    final_eval_cache(run_dir, n, args.max_steps), rep["frames"]))
            print(f"{algo} seed {seed}: final policy on {n} fresh episodes: {rates[-1]:.3f}", flush=True)
        if rates:
            print(f"RESULT {NAMES[algo]}_final_success_{n}ep {np.mean(rates):.3f}")


def plot(reports: dict, path: Path, task: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6))
    for algo, reps in reports.items():
        frames = [e["frames"] for e in reps[0]["evals"]]
        succ = np.array([[e["success_rate"] for e in r["evals"]][:len(frames)] for r in reps])
        train_algo, reward = RUNS[algo]
        kind = ("imitation only, no reward" if train_algo == "bc"
                else "MotoReward ranks, imitation trains" if train_algo == "sil"
                else "env reward" if reward == "env" else "reward 0" if reward == "none" else "MotoReward")
        label = f"{algo} ({kind}, {len(reps)} seeds)"
        ax.plot(frames, succ.mean(0), "o-", label=label)
        ax.fill_between(frames, succ.min(0), succ.max(0), alpha=0.2)
    ax.set(xlabel="env frames", ylabel="eval success rate", ylim=(-0.05, 1.05), title=task)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)


if __name__ == "__main__":
    main()
