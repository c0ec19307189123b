"""How far did RL fine-tuning move the policy from where it started?

On frames the start policy itself visited (a ``reward_alignment.py --cache`` file of its sampled
rollouts), compares each given policy's action distribution with the start policy's: the mean
absolute difference of the mean actions per action dimension, and KL(policy || start) per frame
(mean and median). Imitation alone moves a policy little; PPO's updates move it further whether
or not the reward says anything, which is what ``--ppo.ref-kl-coeff`` limits.

    python benchmarks/policy_drift.py --start runs/policy --frames runs/alignment/drawer-open_5000_125_std0.1.npz \
        --policies runs/train/ppo_seed0/final,runs/train/bc_seed0/final [--action-std 0.1] [--every 5]

Ends with ``RESULT drift_mean_abs_dmu_<i> <x>`` and ``RESULT drift_kl_mean_<i> <x>`` per policy, in the
order given.
"""
from __future__ import annotations

import argparse

import numpy as np
import torch
from torch.distributions import Independent, Normal, kl_divergence

from moto_rl.envs.evaluate import policy_instruction
from moto_rl.policy import MotoPolicy


def mean_actions(policy: MotoPolicy, frames: np.ndarray, text: str, chunk: int = 50):
    """(N, A) mean actions and (A,) std of ``policy`` on uint8 frames (N, H, W, 3)."""
    locs, scale = [], None
    with torch.no_grad():
        for i in range(0, len(frames), chunk):
            loc, scale = policy.loc_scale(frames[i:i + chunk], [text] * len(frames[i:i + chunk]))
            locs.append(loc)
    return torch.cat(locs), scale[0]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--start", required=True, help="the policy RL started from (a MotoPolicy folder)")
    ap.add_argument("--frames", required=True, help="a reward_alignment.py cache file of the start's rollouts")
    ap.add_argument("--policies", required=True, help="comma-separated policy folders to compare with the start")
    ap.add_argument("--task", default="drawer-open")
    ap.add_argument("--episodes", type=int, default=10, help="how many cached episodes to take frames from")
    ap.add_argument("--every", type=int, default=5, help="take every k-th frame of each episode")
    ap.add_argument("--action-std", type=float, default=0.1,
                    help="the start policy's std, as RL's --action-std set it (0 = the folder's)")
    args = ap.parse_args()
    if args.every < 1 or args.episodes < 1:
        ap.error(f"--every and --episodes must be >= 1, got {args.every} and {args.episodes}")
    torch.set_num_threads(1)
    cache = np.load(args.frames)
    n = int(len(cache["success"]))
    if args.episodes > n:
        ap.error(f"{args.frames} holds {n} episodes, fewer than --episodes {args.episodes}")
    step = n // args.episodes  # spread over the cache
    frames = np.concatenate([cache[f"frames_{i}"][::args.every] for i in range(0, step * args.episodes, step)])
    start = MotoPolicy.from_pretrained(args.start).eval()
    if args.action_std:
        start.set_std(args.action_std)
    text = policy_instruction(start, args.task)
    loc0, std0 = mean_actions(start, frames, text)
    print(f"{len(frames)} frames from {args.episodes} of the start's episodes; start std {std0.tolist()}")
    for i, path in enumerate(filter(None, args.policies.split(","))):
        loc, std = mean_actions(MotoPolicy.from_pretrained(path).eval(), frames, text)
        dmu = loc - loc0
        kl = kl_divergence(Independent(Normal(loc, std), 1), Independent(Normal(loc0, std0), 1))
        print(f"{path}: std {[round(float(s), 3) for s in std]}, mean |d mean action| {float(dmu.abs().mean()):.4f}, "
              f"KL(policy || start) mean {float(kl.mean()):.3f} median {float(kl.median()):.3f}")
        print(f"RESULT drift_mean_abs_dmu_{i} {float(dmu.abs().mean()):.4f}")
        print(f"RESULT drift_kl_mean_{i} {float(kl.mean()):.3f}")


if __name__ == "__main__":
    main()
