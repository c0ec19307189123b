"""MotoReward overhead: env steps/s of the raw pixel env and of the MotoReward-wrapped env,
for 1 env and for a vector of 8, measured side by side in one run. The headline uses the default
``context="chunked"`` windows (KV-cached); the ``sliding`` windows are measured beside them.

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


class Meter:
    """Steps a (vector) env with random actions; ``run(n)`` adds n env steps to its clock."""

    def __init__(self, env, vector: bool):
        self.env, self.vector = env, vector
        self.rng = np.random.default_rng(0)
        self.steps, self.seconds = 0, 0.0
        env.reset(seed=0)
        self.run(16)  # warm-up (first frames, caches), not counted
        self.steps, self.seconds = 0, 0.0

    def run(self, n: int) -> None:
        shape = self.env.action_space.shape
        t0 = time.perf_counter()
        done = 0
        while done < n:
            out = self.env.step(self.rng.uniform(-1, 1, shape).astype(np.float32))
            done += self.env.num_envs if self.vector else 1
            if not self.vector and (out[2] or out[3]):
                self.env.reset()
        self.seconds += time.perf_counter() - t0
        self.steps += done

    @property
    def rate(self) -> float:
        return self.steps / self.seconds


def interleaved(meters: dict[str, Meter], steps: int, rounds: int) -> dict[str, float]:
    """Round-robin the meters so that load from elsewhere on the machine hits all of them alike."""
    for _ in range(rounds):
        for m in meters.values():
            m.run(steps // rounds)
    return {k: m.rate for k, m in meters.items()}


def scorer_ms_per_pair(prior: MotoPrior, context: str, score: str | None, n_envs: int, pairs: int = 48) -> float:
    """The scorer alone (tokenizer + Moto-GPT): ms per scored pair, episodes of 25 pairs."""
    from moto_rl.reward import MotionScorer

    rng = np.random.default_rng(0)
    s = prior.info.image_size
    keys = rng.integers(0, 255, (26, n_envs, s, s, 3), dtype=np.uint8)
    streams = MotionScorer(prior, score=score, context=context).streams(n_envs, "open the drawer")
    envs = list(range(n_envs))
    t0, done = 0.0, 0
    for it in range(pairs + 4):
        n = it % 25
        if n == 0:
            for e in envs:
                streams.reset(e, keys[0, e])
        if it == 4:  # warm-up
            t0 = time.perf_counter()
        streams.step(envs, list(keys[n + 1]))
        done += it >= 4
    return 1000 * (time.perf_counter() - t0) / (done * n_envs)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default="random-cpu")
    ap.add_argument("--task", default="drawer-open")
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--score", default="", help="conditional | contrast (default: the prior's)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--rounds", type=int, default=4, help="round-robin rounds (load hits every variant alike)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    prior = random_cpu_prior() if args.model == "random-cpu" else MotoPrior.from_pretrained(args.model)
    kw = dict(image_size=prior.info.image_size, camera=prior.info.camera, max_episode_steps=200)
    score = args.score or None
    r = interleaved({
        "raw_1": Meter(E.make(args.task, **kw), False),
        "wrapped_1": Meter(E.MotoReward(E.make(args.task, **kw), model=prior, score=score), False),
        "sliding_1": Meter(E.MotoReward(E.make(args.task, **kw), model=prior, score=score, context="sliding"),
                           False)}, args.steps, args.rounds)
    r.update(interleaved({
        "raw_8": Meter(E.make_vec(args.task, 8, **kw), True),
        "wrapped_8": Meter(E.MotoRewardVector(E.make_vec(args.task, 8, **kw), model=prior, score=score), True),
        "sliding_8": Meter(E.MotoRewardVector(E.make_vec(args.task, 8, **kw), model=prior, score=score,
                                              context="sliding"), True)}, args.steps * 2, args.rounds))
    ms = {f"{c}_{n}": scorer_ms_per_pair(prior, c, score, n) for c in ("chunked", "sliding") for n in (1, 8)}
    for k, v in r.items():
        print(f"  {k:10s} {v:8.1f} env steps/s")
    for k, v in ms.items():
        print(f"  scorer {k:10s} {v:6.2f} ms per scored pair")
    print(f"RESULT raw_steps_per_s_1 {r['raw_1']:.1f}")
    print(f"RESULT wrapped_steps_per_s_1 {r['wrapped_1']:.1f}")
    print(f"RESULT raw_steps_per_s_8 {r['raw_8']:.1f}")
    print(f"RESULT wrapped_steps_per_s_8 {r['wrapped_8']:.1f}")
    print(f"RESULT wrapped_over_raw_1 {r['wrapped_1'] / r['raw_1']:.3f}")
    print(f"RESULT wrapped_over_raw_8 {r['wrapped_8'] / r['raw_8']:.3f}")
    print(f"RESULT sliding_over_raw_1 {r['sliding_1'] / r['raw_1']:.3f}")
    print(f"RESULT sliding_over_raw_8 {r['sliding_8'] / r['raw_8']:.3f}")
    for k, v in ms.items():
        print(f"RESULT scorer_ms_per_pair_{k} {v:.2f}")


if __name__ == "__main__":
    main()
