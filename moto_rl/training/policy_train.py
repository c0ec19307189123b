"""Co-fine-tuning (the paper's Eq. 3): Moto-GPT with action queries on action-labelled demos.

The loss is ``motion_loss_weight * CE(motion tokens) + arm_loss_weight * smoothL1(arm) +
gripper_loss_weight * smoothL1(gripper)``, with the official mask rules: per (sample, timestep),
with probability ``mask_probability`` the action queries may not read that timestep's motion
tokens, so the policy learns both the direct read-out and the read-after-motion paths.

``init`` picks the start: ``prior`` (the pre-trained Moto-GPT, the paper's method), ``scratch``
(same model, random weights) or ``no-motion`` (same backbone without motion tokens, random
weights: the paper's "w/o Motion Token" ablation; it trains on the action loss only).
"""
from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch

from moto_rl.data.format import Episode, EpisodeError, iter_episode_paths, read_episode
from moto_rl.policy import ACTION_MODES, DemoClips, MotoPolicy
from moto_rl.training.gpt_train import tokenize_episodes
from moto_rl.training.trainer import OptimConfig, Trainer, TrainerConfig
from moto_rl.utils.device import resolve_device
from moto_rl.utils.io import atomic_write_text

logger = logging.getLogger(__name__)
INITS = ("prior", "scratch", "no-motion")


@dataclass
class FinetuneConfig:
    task: str = field(default="drawer-open", metadata={"help": "task, or comma-separated tasks (one multi-task policy)"})
    demos: int = field(default=10, metadata={"help": "expert demos per task"})
    val_demos: int = field(default=2, metadata={"help": "extra demos per task for validation (not trained on)"})
    data: str = field(default="data/demos", metadata={"help": "episode folder; missing demos are collected there"})
    demo_policy: str = field(default="expert", metadata={"help": "which recorded policy counts as a demonstrator"})
    prior: str = field(default="moto-metaworld", metadata={"help": "prior name or folder"})
    init: str = field(default="prior", metadata={"help": "prior | scratch | no-motion"})
    steps: int = field(default=2, metadata={"help": "Moto-GPT timesteps per training sample"})
    mask_probability: float = field(default=0.5, metadata={"help": "chance the action queries may not read a timestep's motion tokens"})
    motion_loss_weight: float = 1.0
    arm_loss_weight: float = 100.0
    gripper_loss_weight: float = 1.0
    mode: str = field(default="readout", metadata={"help": "how the policy acts: readout | generate"})
    execute_steps: int = field(default=0, metadata={"help": "actions of a chunk executed before looking again; 0 = half the chunk"})
    eval_episodes: int = field(default=10, metadata={"help": "env episodes evaluated after training (0 = none)"})
    eval_seed: int = field(default=1000, metadata={"help": "first env seed of the evaluation (demos use 0, 1, ...)"})
    max_steps: int = field(default=200, metadata={"help": "env step limit of demos and evaluation"})
    train: TrainerConfig = field(default_factory=lambda: TrainerConfig(out="runs/policy", steps=1500,
                                                                       batch_size=32, eval_every=500,
                                                                       ckpt_every=250))
    optim: OptimConfig = field(default_factory=lambda: OptimConfig(lr=3e-4, warmup_steps=100))

    def __post_init__(self) -> None:
        if self.init not in INITS:
            raise ValueError(f"unknown init {self.init!r}; allowed: {list(INITS)}")
        if self.mode not in ACTION_MODES:
            raise ValueError(f"unknown mode {self.mode!r}; allowed: {list(ACTION_MODES)}")
        if self.mode == "generate" and self.init == "no-motion":
            raise ValueError("mode 'generate' needs motion tokens; init 'no-motion' has none")
        if self.demos < 1:
            raise ValueError(f"demos must be >= 1, got {self.demos}")
        if self.val_demos < 0 or self.eval_episodes < 0:
            raise ValueError("val_demos and eval_episodes must be >= 0")
        if not 0.0 <= self.mask_probability <= 1.0:
            raise ValueError(f"mask_probability must be in [0, 1], got {self.mask_probability}")
        if self.steps < 1:
            raise ValueError(f"steps must be >= 1, got {self.steps}")
        if not self.tasks:
            raise ValueError("--task is empty")

    @property
    def tasks(self) -> list[str]:
        return [t.strip() for t in self.task.split(",") if t.strip()]


def select_demos(data: str | Path, task: str, policy: str, n: int, skip: int = 0) -> list[Episode]:
    """The first ``n`` successful ``policy`` episodes of ``task`` (in seed order), after ``skip``."""
    good: list[Episode] = []
    for p in iter_episode_paths(data, tasks=[task], policies=[policy]):
        try:
            ep = read_episode(p)
        except EpisodeError as exc:
            logger.warning("skipping %s", exc)
            continue
        if not ep.success:
            logger.info("skipping unsuccessful demo %s", p)
            continue
        good.append(ep)
    if len(good) < skip + n:
        raise ValueError(f"{data}/{task}/{policy} holds {len(good)} successful episodes; {skip + n} are "
                         f"needed (collect more with moto-rl collect --task {task} --policy {policy})")
    return good[skip:skip + n]


def build_policy(cfg: FinetuneConfig, instructions: dict[str, str], act_dim: int, prior=None) -> MotoPolicy:
    weights = dict(motion_loss_weight=cfg.motion_loss_weight, arm_loss_weight=cfg.arm_loss_weight,
                   gripper_loss_weight=cfg.gripper_loss_weight,
                   mask_latent_motion_probability=cfg.mask_probability)
    common = dict(mode=cfg.mode, execute_steps=cfg.execute_steps)
    if cfg.init == "prior":
        return MotoPolicy.from_prior(prior, act_dim=act_dim, tasks=instructions, gpt_overrides=weights, **common)
    base = prior.gpt.config
    backbone = dict(n_layer=base.n_layer, n_head=base.n_head, n_embd=base.n_embd, dropout=base.dropout,
                    sequence_length=base.sequence_length, vision=asdict(base.vision),
                    text=asdict(base.text), img_feat_dim=base.img_feat_dim,
                    patch_feat_dim=base.patch_feat_dim, lang_feat_dim=base.lang_feat_dim, **weights)
    policy = MotoPolicy.scratch(act_dim=act_dim, dt=prior.dt, tasks=instructions, motion=cfg.init == "scratch",
                                gpt=backbone, seed=cfg.train.seed, image_size=prior.info.image_size,
                                camera=prior.info.camera, **common)
    return policy


class PolicyTask:
    """Batches of demo clips and the co-fine-tuning loss for the shared :class:`Trainer`."""

    def __init__(self, cfg: FinetuneConfig, train: DemoClips, val: DemoClips | None, device: torch.device):
        self.cfg, self.train, self.val, self.device = cfg, train, val, device

    def batch(self, step: int, generator: torch.Generator) -> dict:
        idx = torch.randint(0, len(self.train), (self.cfg.train.batch_size,), generator=generator).tolist()
        b = self.train.get(idx)
        b["generator"] = generator
        return b

    def loss(self, policy: MotoPolicy, b: dict):
        out = policy.demo_forward(b, b["generator"])
        metrics = {"arm": out.loss_arm.item(), "gripper": out.loss_gripper.item()}
        if out.loss_motion is not None:
            metrics["motion_ce"] = out.loss_motion.item()
        return out.loss, metrics

    def after_step(self, policy, step: int) -> dict[str, float]:
        return {}

    @torch.no_grad()
    def evaluate(self, policy: MotoPolicy) -> dict[str, float]:
        """Validation demos: action error of the direct read-out (first chunk) and motion CE."""
        clips = self.val or self.train
        n = min(len(clips), 512)
        idx = torch.randperm(len(clips), generator=torch.Generator().manual_seed(7))[:n].tolist()
        sums: dict[str, float] = {}
        for s in range(0, n, 64):
            b = clips.get(idx[s:s + 64])
            out = policy.demo_forward(b, mask_probability=1.0)  # read-out: no motion tokens seen
            pred = torch.cat([out.arm_action_preds, out.gripper_action_preds], -1)[:, 0]
            want, m = b["actions"][:, 0].to(self.device), b["action_mask"][:, 0].to(self.device)
            err = ((pred.clamp(-1, 1) - want).abs().mean(-1) * m).sum() / m.sum().clamp_min(1)
            sums["action_l1"] = sums.get("action_l1", 0.0) + float(err) * len(b["frames"])
            if out.loss_motion is not None:
                sums["motion_ce"] = sums.get("motion_ce", 0.0) + out.loss_motion.item() * len(b["frames"])
        return {k: v / n for k, v in sums.items()}


def train_policy(cfg: FinetuneConfig, prior=None) -> MotoPolicy:
    """Fine-tune a policy on demos already in ``cfg.data`` and save it to ``OUT/final``."""
    from moto_rl.prior import MotoPrior

    device = resolve_device(cfg.train.device)
    if cfg.train.threads:
        torch.set_num_threads(cfg.train.threads)
    torch.manual_seed(cfg.train.seed)
    prior = prior if prior is not None else MotoPrior.from_pretrained(cfg.prior)
    train_eps, val_eps = [], []
    for task in cfg.tasks:
        eps = select_demos(cfg.data, task, cfg.demo_policy, cfg.demos + cfg.val_demos)
        train_eps += eps[:cfg.demos]
        val_eps += eps[cfg.demos:]
    instructions = {ep.meta.get("task", ""): ep.instruction for ep in train_eps}
    act_dim = train_eps[0].actions.shape[1]
    policy = build_policy(cfg, instructions, act_dim, prior).to(device)
    pc = policy.config
    with_motion = pc.gpt.latent_motion_pred
    ids_train = tokenize_episodes(prior.tokenizer, train_eps, prior.dt) if with_motion else None
    ids_val = tokenize_episodes(prior.tokenizer, val_eps, prior.dt) if with_motion and val_eps else None
    train = DemoClips(train_eps, ids_train, pc.dt, cfg.steps, pc.chunk_size)
    val = DemoClips(val_eps, ids_val, pc.dt, cfg.steps, pc.chunk_size) if val_eps else None
    logger.info("co-fine-tuning (%s) on %d demos (%d samples) of %s; %d validation demos",
                cfg.init, len(train_eps), len(train), cfg.tasks, len(val_eps))
    trainer = Trainer(policy, PolicyTask(cfg, train, val, device), cfg.train, cfg.optim, run_config=asdict(cfg))
    report = trainer.fit()
    final = Path(cfg.train.out) / "final"
    policy.save_pretrained(final)
    atomic_write_text(final / "training.json", json.dumps({"init": cfg.init, "demos": cfg.demos,
                                                           "tasks": cfg.tasks, "prior": cfg.prior,
                                                           "final": report.get("final", {})}, indent=2))
    return policy
