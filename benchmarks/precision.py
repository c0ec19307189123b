"""``moto-rl train --precision bf16`` against fp32: the Moto policy's passes that RL pays for,
timed side by side in one process (interleaved, median of ``--reps``), and how far bf16 moves
the actor's mean action.

    python benchmarks/precision.py [--policy DIR] [--threads 1] [--reps 7]

* ``step``: one collection step (batch 1, no grad), what every env step costs;
* ``fwdbwd64``: forward + backward on 64 frames (one SAC actor batch);
* ``fwdbwd100``: forward + backward on 100 frames (one PPO minibatch).

Each case times the policy's raw pass under ``policy_autocast`` at both precisions, whatever its
batch size: that is what the RL actor's ``BF16_MIN_BATCH`` (below it, passes stay fp32) rests on.

Without ``--policy`` a policy is built on the shipped prior (``moto-metaworld``) with a fresh
action head: speed does not depend on the head's weights. bf16 pays off on CPUs with AMX or
AVX512-BF16 (and on GPUs); without them it can be slower, which this benchmark shows.
"""
from __future__ import annotations

import argparse
import statistics
import time

import torch

from moto_rl.agents.modules import NATIVE_BF16_FLAGS, cpu_flags, policy_autocast


def load_policy(path: str):
    from moto_rl.policy import MotoPolicy

    if path:
        return MotoPolicy.from_pretrained(path).eval()
    from moto_rl.prior import MotoPrior

    torch.manual_seed(0)
    prior = MotoPrior.from_pretrained("moto-metaworld")
    return MotoPolicy.from_prior(prior, tasks={"drawer-open": "open the drawer"}).eval()


def describe_cpu() -> str:
    flags = cpu_flags()
    if flags is None:
        return "unknown"
    return ",".join(f for f in (*NATIVE_BF16_FLAGS, "avx512f", "avx2") if f in flags) or "none"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", default="", help="co-fine-tuned policy folder (default: fresh head on the shipped prior)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (RL runs use 1 per process here)")
    ap.add_argument("--reps", type=int, default=7)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    policy = load_policy(args.policy)
    instruction = next(iter(policy.config.tasks.values()), "open the drawer")
    s = policy.config.image_size
    gen = torch.Generator().manual_seed(0)
    frames = {n: torch.randint(0, 256, (n, s, s, 3), dtype=torch.uint8, generator=gen) for n in (1, 64, 100)}

    def loc_scale(precision, n):
        with policy_autocast(policy, precision):
            loc, scale = policy.loc_scale(frames[n], [instruction] * n)
        return loc.float(), scale.float()

    def step(precision):
        with torch.no_grad():
            loc_scale(precision, 1)

    def fwdbwd(n):
        def f(precision):
            policy.zero_grad(set_to_none=True)
            loc, scale = loc_scale(precision, n)
            (loc.square().mean() + scale.mean()).backward()
        return f

    cases = {"step": step, "fwdbwd64": fwdbwd(64), "fwdbwd100": fwdbwd(100)}
    precisions = ("fp32", "bf16")
    times = {(c, p): [] for c in cases for p in precisions}
    for c, f in cases.items():
        for p in precisions:
            f(p)  # warm-up
    for _ in range(args.reps):
        for c, f in cases.items():
            for p in precisions:  # interleaved, so a busy machine slows both alike
                t = time.perf_counter()
                f(p)
                times[(c, p)].append(time.perf_counter() - t)
    with torch.no_grad():
        loc32, _ = loc_scale("fp32", 64)
        loc16, _ = loc_scale("bf16", 64)
    print(f"cpu flags: {describe_cpu()}; torch {torch.__version__}; threads {args.threads}")
    for c in cases:
        m = {p: statistics.median(times[(c, p)]) for p in precisions}
        print(f"{c:10s} fp32 {m['fp32'] * 1e3:8.1f} ms   bf16 {m['bf16'] * 1e3:8.1f} ms   "
              f"speedup {m['fp32'] / m['bf16']:.2f}x")
    speed = {c: statistics.median(times[(c, "fp32")]) / statistics.median(times[(c, "bf16")]) for c in cases}
    print(f"RESULT bf16_speedup_step {speed['step']:.2f}")
    print(f"RESULT bf16_speedup_fwdbwd64 {speed['fwdbwd64']:.2f}")
    print(f"RESULT bf16_speedup_fwdbwd100 {speed['fwdbwd100']:.2f}")
    print(f"RESULT bf16_max_abs_loc_diff {float((loc16 - loc32).abs().max()):.4f}")


if __name__ == "__main__":
    main()
