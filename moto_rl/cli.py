"""The ``moto-rl`` command. Each subcommand is a thin shell over an importable ``run(cfg)``."""
from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from typing import Callable

from moto_rl.config import add_config_arguments, config_from_args
from moto_rl.errors import InputError

# name -> (module, config class, run function, help, positional fields)
COMMANDS: dict[str, tuple[str, str, str, str, tuple[str, ...]]] = {
    "collect": ("moto_rl.envs.collect", "CollectConfig", "run", "record episodes of registered tasks", ()),
    "pretrain-tokenizer": ("moto_rl.training.tokenizer_train", "TokenizerTrainConfig", "run",
                           "train the Latent Motion Tokenizer on episode folders", ()),
    "pretrain-gpt": ("moto_rl.training.gpt_train", "GPTTrainConfig", "run",
                     "train Moto-GPT on episodes tokenised by a trained tokenizer", ()),
    "pretrain": ("moto_rl.commands.pretrain", "PretrainConfig", "run",
                 "collect, train the tokenizer and Moto-GPT, and package a prior (resumable)", ()),
    "rank": ("moto_rl.commands.rank", "RankConfig", "run",
             "score and sort recorded trajectories by Moto likelihood (table, JSON, plot)", ("dir",)),
    "imagine": ("moto_rl.commands.imagine", "ImagineConfig", "run",
                "generate motion tokens with Moto-GPT and decode them into a GIF", ()),
    "finetune-policy": ("moto_rl.commands.finetune_policy", "FinetuneConfig", "run",
                        "co-fine-tune the prior into a policy on expert demos, then evaluate it", ()),
    "eval": ("moto_rl.commands.eval_policy", "EvalConfig", "run",
             "success rate, episode length and a GIF of a policy on a task", ()),
    "train": ("moto_rl.agents.train", "TrainConfig", "run",
              "RL fine-tuning (PPO / SAC + imitation) of the co-fine-tuned policy with MotoReward", ()),
}


def _tasks_command(argv: list[str]) -> int:
    from moto_rl.envs.registry import TASKS

    parser = argparse.ArgumentParser(prog="moto-rl tasks", description="list the supported tasks")
    parser.add_argument("--suite", choices=["metaworld", "dmc"], default=None)
    args = parser.parse_args(argv)
    for name, spec in TASKS.items():
        if args.suite in (None, spec.suite):
            print(f"{name:28s} {spec.suite:10s} {spec.instruction}")
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    names = ["tasks", *COMMANDS]
    if not argv or argv[0] in ("-h", "--help"):
        print("usage: moto-rl {" + ",".join(names) + "} [options]\n")
        print(f"  {'tasks':20s} list the supported tasks")
        for name, (_, _, _, help_, _) in COMMANDS.items():
            print(f"  {name:20s} {help_}")
        return 0
    cmd, rest = argv[0], argv[1:]
    if cmd == "tasks":
        return _tasks_command(rest)
    if cmd not in COMMANDS:
        import difflib

        close = difflib.get_close_matches(cmd, names, n=3)
        print(f"moto-rl: unknown command {cmd!r}; allowed: {names}" + (f" (did you mean {close[0]!r}?)" if close else ""),
              file=sys.stderr)
        return 2
    module_name, cfg_name, fn_name, help_, positional = COMMANDS[cmd]
    module = importlib.import_module(module_name)
    cfg_cls = getattr(module, cfg_name)
    run: Callable = getattr(module, fn_name)
    parser = argparse.ArgumentParser(prog=f"moto-rl {cmd}", description=help_)
    add_config_arguments(parser, cfg_cls, positional=positional)
    args = parser.parse_args(rest)
    try:
        cfg = config_from_args(cfg_cls, args, default_preset=cmd)
    except ValueError as exc:
        parser.error(str(exc))
    try:
        run(cfg)
    except (InputError, FileNotFoundError) as exc:  # bad input found once the run looks at it
        if os.environ.get("MOTO_RL_TRACEBACK", "") not in ("", "0"):
            raise
        print(f"moto-rl {cmd}: error: {exc}\n(set MOTO_RL_TRACEBACK=1 to see where it was raised)", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
