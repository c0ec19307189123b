"""Latent Motion Tokenizer: tokenize throughput and held-out reconstruction quality.

    # train (at most --minutes) and evaluate:
    python benchmarks/tokenizer.py --data DIR --out runs/bench_tokenizer --minutes 60
    # evaluate an existing tokenizer folder (save_pretrained) on DIR's held-out episodes:
    python benchmarks/tokenizer.py --data DIR --model runs/bench_tokenizer/final

Ends with RESULT lines: pairs/s at batch 1 and 32, recon_mse_over_copy_mse,
recon_mse_over_shuffled_mse, active_codes (over the held-out pairs).
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from moto_rl.config import load_config, parse_overrides
from moto_rl.data.dataset import FramePairDataset, load_episodes
from moto_rl.models.tokenizer import LatentMotionTokenizer
from moto_rl.training import tokenizer_train as tt


def throughput(model: LatentMotionTokenizer, batch: int, size: int, seconds: float = 5.0) -> float:
    rng = np.random.default_rng(0)
    a = rng.integers(0, 256, (batch, size, size, 3), dtype=np.uint8)
    b = rng.integers(0, 256, (batch, size, size, 3), dtype=np.uint8)
    model.tokenize(a, b)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        model.tokenize(a, b)
        n += batch
    return n / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", required=True)
    ap.add_argument("--model", default="", help="evaluate this tokenizer folder instead of training")
    ap.add_argument("--out", default="runs/bench_tokenizer")
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--dt", type=int, default=8)
    ap.add_argument("--eval-pairs", type=int, default=2048)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--set", nargs="*", default=[], help="extra config overrides key=value")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    if args.model:
        model = LatentMotionTokenizer.from_pretrained(args.model)
        minutes = float("nan")
    else:
        overrides = {"data": args.data, "dt": args.dt, "train.out": args.out, "train.steps": args.steps,
                     "train.max_minutes": args.minutes, "train.threads": args.threads,
                     "train.progress": False, "train.eval_every": 1000, "train.ckpt_every": 250}
        overrides.update(parse_overrides(args.set))
        cfg = load_config(tt.TokenizerTrainConfig, None, overrides)
        t0 = time.time()
        tt.run(cfg)
        minutes = (time.time() - t0) / 60
        model = LatentMotionTokenizer.from_pretrained(f"{args.out}/final")
    model.eval()
    held = load_episodes(args.data, "heldout")
    ds = FramePairDataset(held, args.dt)
    idx = torch.randperm(len(ds), generator=torch.Generator().manual_seed(0))[:args.eval_pairs].tolist()
    m = tt.evaluate_tokenizer(model, ds, idx, torch.device("cpu"))
    size = model.config.image_size
    tp1, tp32 = throughput(model, 1, size), throughput(model, 32, size)
    print(f"held-out pairs {len(idx)} from {len(held)} episodes; training minutes {minutes:.1f}")
    for k, v in m.items():
        print(f"  {k:22s} {v:.5g}")
    print(f"RESULT tokenize_pairs_per_s_b1 {tp1:.1f}")
    print(f"RESULT tokenize_pairs_per_s_b32 {tp32:.1f}")
    print(f"RESULT recon_mse_over_copy_mse {m['recon_over_copy']:.3f}")
    print(f"RESULT recon_mse_over_shuffled_mse {m['recon_over_shuffled']:.3f}")
    print(f"RESULT active_codes {int(m['active_codes'])}")


if __name__ == "__main__":
    main()
