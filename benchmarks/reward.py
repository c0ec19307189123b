"""MotoReward overhead: env steps/s of the raw pixel env and of the MotoReward-wrapped env,
for 1 env and for a vector of 8, measured side by side in one run.

    python benchmarks/reward.py [--model moto-metaworld] [--steps 400]

Without a shipped/trained prior (``--model random-cpu``), a randomly initialised prior with the
CPU-default sizes is used: speed does not depend on the weights.
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch

import moto_rl.envs as E
from moto_rl.models.gpt import MotoGPT, MotoGPTConfig
from moto_rl.models.tokenizer import LatentMotionTokenizer, TokenizerConfig
from moto_rl.prior import MotoPrior, PriorInfo


def random_cpu_prior() -> MotoPrior:
    torch.manual_seed(0)
    info = PriorInfo(dt=8, image_size=64, camera="corner", instructions={"drawer-open": "open the drawer"})
    return MotoPrior(LatentMotionTokenizer(TokenizerConfig.cpu()).eval(),
                     MotoGPT(MotoGPTConfig.cpu(act_pred=False)).eval(), info).eval()


def rate(env, steps: int, vector: bool) -> float:
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    shape = env.action_space.shape
    for _ in range(16):  # warm-up (first frames, caches)
        env.step(rng.uniform(-1, 1, shape).astype(np.float32))
    t0 = time.perf_counter()
    n = 0
    while n < steps:
        out = env.step(rng.uniform(-1, 1, shape).astype(np.float32))
        n += env.num_envs if vector else 1
        if not vector and (out[2] or out[3]):
            env.reset()
    return n / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default="random-cpu")
    ap.add_argument("--task", default="drawer-open")
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--score", default="", help="conditional | contrast (default: the prior's)")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    prior = random_cpu_prior() if args.model == "random-cpu" else MotoPrior.from_pretrained(args.model)
    kw = dict(image_size=prior.info.image_size, camera=prior.info.camera, max_episode_steps=200)
    score = args.score or None
    r = {}
    r["raw_1"] = rate(E.make(args.task, **kw), args.steps, False)
    r["wrapped_1"] = rate(E.MotoReward(E.make(args.task, **kw), model=prior, score=score), args.steps, False)
    r["raw_8"] = rate(E.make_vec(args.task, 8, **kw), args.steps * 2, True)
    r["wrapped_8"] = rate(E.MotoRewardVector(E.make_vec(args.task, 8, **kw), model=prior, score=score),
                          args.steps * 2, True)
    for k, v in r.items():
        print(f"  {k:10s} {v:8.1f} env steps/s")
    print(f"RESULT raw_steps_per_s_1 {r['raw_1']:.1f}")
    print(f"RESULT wrapped_steps_per_s_1 {r['wrapped_1']:.1f}")
    print(f"RESULT raw_steps_per_s_8 {r['raw_8']:.1f}")
    print(f"RESULT wrapped_steps_per_s_8 {r['wrapped_8']:.1f}")
    print(f"RESULT wrapped_over_raw_1 {r['wrapped_1'] / r['raw_1']:.3f}")
    print(f"RESULT wrapped_over_raw_8 {r['wrapped_8'] / r['raw_8']:.3f}")


if __name__ == "__main__":
    main()
