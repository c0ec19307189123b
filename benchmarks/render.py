"""Steps per second: raw state stepping, Meta-World's default rendering, moto_rl's pixel env.

All four are measured side by side in one run on the same task with random actions.

    python benchmarks/render.py [--task drawer-open] [--steps 300]
"""
from __future__ import annotations

import argparse
import time

import numpy as np

import moto_rl.envs as E


def _rate(step, n: int) -> float:
    step()  # warm-up: the first frame builds the GL context
    t0 = time.perf_counter()
    for _ in range(n):
        step()
    return n / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--task", default="drawer-open")
    ap.add_argument("--steps", type=int, default=300)
    args = ap.parse_args()
    import gymnasium as gym
    import metaworld  # noqa: F401  (registers Meta-World/MT1)

    spec = E.get_task(args.task)
    rng = np.random.default_rng(0)

    def stepper(env, render: bool):
        env.reset(seed=0)
        count = [0]

        def step():
            count[0] += 1
            _, _, term, trunc, _ = env.step(rng.uniform(-1, 1, 4).astype(np.float32))
            if render:
                env.render()
            if term or trunc or count[0] % 150 == 0:
                env.reset()
        return step

    raw = E.make(args.task, obs_mode="state", max_episode_steps=500)
    default = gym.make("Meta-World/MT1", env_name=spec.env_id, render_mode="rgb_array",
                       camera_name="corner", width=64, height=64, seed=0)
    px64 = E.make(args.task, image_size=64)     # renders inside step (obs["pixels"])
    px128 = E.make(args.task, image_size=128)
    rates = {
        "state": _rate(stepper(raw, False), args.steps * 4),
        "default64": _rate(stepper(default, True), args.steps),
        "pixel64": _rate(stepper(px64, False), args.steps),
        "pixel128": _rate(stepper(px128, False), args.steps),
    }
    print(f"{'env':12s} steps/s")
    for k, v in rates.items():
        print(f"{k:12s} {v:9.1f}")
    print(f"RESULT state_steps_per_s {rates['state']:.1f}")
    print(f"RESULT default64_steps_per_s {rates['default64']:.1f}")
    print(f"RESULT pixel64_steps_per_s {rates['pixel64']:.1f}")
    print(f"RESULT pixel128_steps_per_s {rates['pixel128']:.1f}")
    print(f"RESULT pixel64_over_default {rates['pixel64'] / rates['default64']:.2f}")


if __name__ == "__main__":
    main()
