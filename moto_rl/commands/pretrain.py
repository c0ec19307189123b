"""``moto-rl pretrain``: collect -> tokenizer -> Moto-GPT -> a packaged prior, resumable by stage.

Each stage leaves ``DIR/<stage>/DONE`` when it has finished; a rerun skips finished stages and
resumes an interrupted training stage from its newest checkpoint (collection resumes by itself:
existing episodes are skipped). The recipe (``configs/pretrain/<suite>.yaml``) names the tasks,
episodes per task and policy, the frame step, the held-out tasks and the training budgets.
"""
from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass, field
from pathlib import Path

from moto_rl.envs.collect import CollectConfig
from moto_rl.envs.collect import run as collect
from moto_rl.envs.registry import get_task, list_tasks
from moto_rl.models.gpt import MotoGPT
from moto_rl.models.tokenizer import LatentMotionTokenizer
from moto_rl.prior import MotoPrior, PriorInfo
from moto_rl.training import gpt_train, tokenizer_train
from moto_rl.utils.io import atomic_write_text

logger = logging.getLogger(__name__)
STAGES = ("collect", "tokenizer", "gpt", "package")


@dataclass
class PretrainConfig:
    suite: str = field(default="metaworld", metadata={"help": "metaworld | dmc"})
    out: str = field(default="runs/pretrain", metadata={"help": "pipeline folder"})
    data: str = field(default="", metadata={"help": "episode folder; default OUT/data"})
    tasks: str = field(default="all", metadata={"help": "tasks to collect ('all' = the suite's tasks)"})
    heldout_tasks: str = field(default="", metadata={"help": "comma-separated tasks kept out of all training"})
    policies: str = field(default="expert:25,noisy:10,random:5", metadata={"help": "policy:episodes per task"})
    stop_after: str = field(default="package", metadata={"help": "last stage to run"})
    collect: CollectConfig = field(default_factory=lambda: CollectConfig(progress=True))
    tokenizer: tokenizer_train.TokenizerTrainConfig = field(default_factory=tokenizer_train.TokenizerTrainConfig)
    gpt: gpt_train.GPTTrainConfig = field(default_factory=gpt_train.GPTTrainConfig)
    score: str = field(default="pmi", metadata={"help": "the prior's ranking score"})
    reward_score: str = field(default="contrast", metadata={"help": "the prior's MotoReward score"})
    contrast_weight: float = 1.0

    def __post_init__(self) -> None:
        if self.suite not in ("metaworld", "dmc"):
            raise ValueError(f"unknown suite {self.suite!r}; allowed: ['metaworld', 'dmc']")
        from moto_rl.ranking import SCORES
        from moto_rl.reward import REWARD_SCORES

        if self.score not in SCORES:
            raise ValueError(f"unknown score {self.score!r}; allowed: {list(SCORES)}")
        if self.reward_score not in REWARD_SCORES:
            raise ValueError(f"unknown reward_score {self.reward_score!r}; allowed: {list(REWARD_SCORES)}")
        if self.stop_after not in STAGES:
            raise ValueError(f"unknown stage {self.stop_after!r}; allowed: {list(STAGES)}")
        for item in self.policy_plan:
            if item[1] < 1:
                raise ValueError(f"episodes per task must be >= 1 in --policies, got {item}")

    @property
    def policy_plan(self) -> list[tuple[str, int]]:
        out = []
        for part in self.policies.split(","):
            name, _, n = part.strip().partition(":")
            if not n:
                raise ValueError(f"--policies entries are policy:episodes, got {part!r}")
            out.append((name, int(n)))
        return out

    @property
    def task_names(self) -> list[str]:
        if self.tasks in ("all", self.suite):
            return list_tasks(self.suite)
        return [get_task(t.strip()).name for t in self.tasks.split(",") if t.strip()]

    @property
    def heldout(self) -> list[str]:
        return [get_task(t.strip()).name for t in self.heldout_tasks.split(",") if t.strip()]


def _done(stage_dir: Path) -> bool:
    return (stage_dir / "DONE").is_file()


def _collect_plan(stage_dir: Path) -> dict:
    """The plan a finished collect stage recorded in its DONE file."""
    return json.loads((stage_dir / "DONE").read_text())


def _mark(stage_dir: Path, info: dict) -> None:
    atomic_write_text(stage_dir / "DONE", json.dumps(info, indent=2, default=str))


def _train_stage(name: str, stage_dir: Path, cfg, train_fn) -> bool:
    """Run (or resume) one training stage into ``stage_dir``; True once it has reached its steps."""
    if _done(stage_dir):
        return True
    cfg.train.out, cfg.train.resume = str(stage_dir), True
    if not train_fn(cfg)["finished"]:
        logger.info("%s stopped early (max_minutes); rerun the same command to continue", name)
        return False
    _mark(stage_dir, {"steps": cfg.train.steps})
    return True


def run(cfg: PretrainConfig) -> Path:
    out = Path(cfg.out)
    data = Path(cfg.data or out / "data")
    tasks = cfg.task_names
    heldout = cfg.heldout
    train_tasks = [t for t in tasks if t not in heldout]
    last = STAGES.index(cfg.stop_after)
    logger.info("pretrain %s: %d tasks (%d held out: %s) -> %s", cfg.suite, len(tasks), len(heldout), heldout, out)

    # 1. collect (held-out tasks are collected too: the ranking benchmark and evals use them). Done
    # means done for this plan: a rerun with more episodes collects what is missing (collect skips
    # episodes already on disk), while finished training stages stay as they are.
    stage = out / "collect"
    plan = {"data": str(data), "policies": cfg.policies, "tasks": tasks}
    if not _done(stage) or _collect_plan(stage) != plan:
        for policy, n in cfg.policy_plan:
            c = CollectConfig(**{**asdict(cfg.collect), "task": ",".join(tasks), "policy": policy,
                                 "episodes": n, "out": str(data)})
            collect(c)
        _mark(stage, plan)
    if last == 0:
        return out

    # 2. tokenizer, 3. gpt: trained on the training tasks only
    tok_dir, gpt_dir = out / "tokenizer", out / "gpt"
    t = cfg.tokenizer
    t.data, t.tasks, t.exclude_tasks = str(data), ",".join(train_tasks), ",".join(heldout)
    if not _train_stage("tokenizer", tok_dir, t, tokenizer_train.run):
        return out
    if last == 1:
        return out
    g = cfg.gpt
    g.data, g.tasks, g.exclude_tasks = str(data), ",".join(train_tasks), ",".join(heldout)
    g.tokenizer, g.dt = str(tok_dir / "final"), cfg.tokenizer.dt
    if not _train_stage("Moto-GPT", gpt_dir, g, gpt_train.run):
        return out
    if last == 2:
        return out

    # 4. package: one folder that MotoPrior.from_pretrained reads
    pkg = out / "prior"
    tok = LatentMotionTokenizer.from_pretrained(tok_dir / "final")
    gpt = MotoGPT.from_pretrained(gpt_dir / "final")
    info = PriorInfo(dt=cfg.tokenizer.dt, image_size=tok.config.image_size,
                     camera=cfg.collect.camera or ("corner" if cfg.suite == "metaworld" else "0"),
                     suite=cfg.suite, instructions={t: get_task(t).instruction for t in tasks},
                     heldout_tasks=heldout, score=cfg.score, reward_score=cfg.reward_score,
                     contrast_weight=cfg.contrast_weight,
                     recipe={"tasks": tasks, "policies": cfg.policies, "frame_step": cfg.collect.frame_step,
                             "tokenizer_steps": cfg.tokenizer.train.steps, "gpt_steps": cfg.gpt.train.steps,
                             "gpt_instruct": cfg.gpt.instruct, "gpt_paraphrases": cfg.gpt.paraphrases})
    MotoPrior(tok, gpt, info).save_pretrained(pkg)
    _mark(pkg, {"prior": str(pkg)})
    logger.info("prior written to %s", pkg)
    return pkg
