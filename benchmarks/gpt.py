"""Moto-GPT: scoring throughput, generation speed with and without the KV cache, held-out top-k.

    python benchmarks/gpt.py                                   # speed only (CPU default config)
    python benchmarks/gpt.py --data DIR --tokenizer TOK [--gpt GPT | --minutes 10]

With ``--data`` and ``--tokenizer`` it also reports held-out top-1/5/10 motion-token accuracy of
``--gpt`` (a trained folder), or of a model trained here for ``--minutes``.
Ends with RESULT lines: log_prob sequences/s at batch 1 and 32, generation tokens/s cached and
uncached, kv_cache_speedup, and (with data) heldout_top5.
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from moto_rl.models.gpt import MotoGPT, MotoGPTConfig


def _rate(fn, per_call: int, seconds: float) -> float:
    fn()
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        fn()
        n += per_call
    return n / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--gpt", default="")
    ap.add_argument("--tokenizer", default="")
    ap.add_argument("--data", default="")
    ap.add_argument("--dt", type=int, default=8)
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--seconds", type=float, default=5.0, help="per speed measurement")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    model = MotoGPT.from_pretrained(args.gpt) if args.gpt else MotoGPT(MotoGPTConfig.cpu(act_pred=False))
    model.eval()
    cfg = model.config
    size = cfg.vision.image_size
    T = cfg.sequence_length
    rng = np.random.default_rng(0)
    instr = "open the drawer"

    def inputs(b):
        frames = rng.integers(0, 256, (b, size, size, 3), dtype=np.uint8)
        ids = torch.from_numpy(rng.integers(0, cfg.codebook_size, (b, T, 8)))
        return frames, ids

    results = {}
    for b in (1, 32):
        frames, ids = inputs(b)
        results[f"logprob_seqs_per_s_b{b}"] = _rate(lambda: model.log_prob(frames, [instr] * b, ids), b, args.seconds)
    frames, _ = inputs(1)
    steps = T
    tokens = steps * 8
    g = lambda cache: model.generate(frames, [instr], steps=steps, use_cache=cache,  # noqa: E731
                                     generator=torch.Generator().manual_seed(0))
    results["gen_tokens_per_s_cache"] = _rate(lambda: g(True), tokens, args.seconds)
    results["gen_tokens_per_s_nocache"] = _rate(lambda: g(False), tokens, args.seconds)
    results["kv_cache_speedup"] = results["gen_tokens_per_s_cache"] / results["gen_tokens_per_s_nocache"]

    if args.data and args.tokenizer:
        from moto_rl.config import load_config
        from moto_rl.data.dataset import load_episodes
        from moto_rl.models.tokenizer import LatentMotionTokenizer
        from moto_rl.training import gpt_train as gt

        if not args.gpt:
            out = "runs/bench_gpt"
            cfg_t = load_config(gt.GPTTrainConfig, None, {
                "data": args.data, "tokenizer": args.tokenizer, "dt": args.dt, "train.out": out,
                "train.steps": 100000, "train.max_minutes": args.minutes, "train.threads": args.threads,
                "train.progress": False, "train.eval_every": 100000})
            gt.run(cfg_t)
            model = MotoGPT.from_pretrained(f"{out}/final")
        tok = LatentMotionTokenizer.from_pretrained(args.tokenizer)
        held = load_episodes(args.data, "heldout")
        clips = gt.TokenizedClips(held, gt.tokenize_episodes(tok, held, args.dt), args.dt, model.config.sequence_length)
        task = gt.GPTTask.__new__(gt.GPTTask)
        task.held, task.device = clips, torch.device("cpu")
        task.eval_index = torch.randperm(len(clips), generator=torch.Generator().manual_seed(0))[:1024].tolist()
        m = task.evaluate(model)
        print("held-out:", {k: round(v, 4) for k, v in m.items()})
        results["heldout_top1"], results["heldout_top5"], results["heldout_top10"] = m["top1"], m["top5"], m["top10"]
    for k, v in results.items():
        print(f"RESULT {k} {v:.4g}")


if __name__ == "__main__":
    main()
