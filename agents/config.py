"""Configs of ``moto-rl train``: the run, the imitation term, PPO and SAC.

Budgets count env frames. Training episodes have a fixed length (``max_steps``; success does not
end them) and every collection batch holds whole episodes (``frames_per_batch`` is a multiple of
``max_steps``), so each batch starts from fresh resets and a checkpoint taken between batches
resumes the run exactly.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

ALGOS = ("ppo", "sac", "sb3-sac", "bc", "sil")
EXPLORING_ALGOS = ("ppo", "sac", "sil")  # they sample the Moto actor, so its noise (action_std) applies
REWARDS = ("moto", "env", "moto+success", "none")
MOTO_REWARDS = ("moto", "moto+success")  # the rewards MotoReward computes
REWARD_CAPS = ("none", "demos")
REWARD_SPANS = ("all", "last")
PRECISIONS = ("fp32", "bf16")
BC_SCHEDULES = ("constant", "linear", "exp")
ADVANTAGE_NORMS = ("minibatch", "batch", "none")
ADVANTAGES = ("gae", "group")
SAC_CREDITS = ("step", "group")
RESET_SEED_STRIDE = 1_000_000  # training episode i of run seed s starts from env seed s * 1e6 + i
# What a run config written before a setting existed ran with, where that differs from the setting's
# default: a resume compares the missing key as this value (and refuses the new default, naming it).
# Top-level settings only (a nested dataclass's missing keys compare as their defaults).
LEGACY_SETTINGS = {"reset_seed_stride": 1}
STD_LR_HELP = ("learning rate of the action std (the policy's log_std); 0 = the policy's lr. At the "
               "fine-tuning lr the std hardly moves in a run, so exploration noise stays at its initial value")


@dataclass
class ImitationConfig:
    """The imitation term on demos: ``w(t) * (arm + gripper loss) + motion_weight * motion CE``
    (built from ``TrainConfig``'s ``bc_*``, ``motion_weight``, ``demos`` and ``demo_data`` flags).

    ``w`` starts at ``weight`` and follows ``schedule`` to ``final`` over ``decay_frames`` env
    frames (``exp``: geometric). ``weight = 0`` and ``motion_weight = 0`` turn it off (pure RL).
    """

    weight: float = field(default=1.0, metadata={"help": "imitation (action) loss weight at the start"})
    final: float = field(default=0.1, metadata={"help": "weight at the end of the decay"})
    schedule: str = field(default="linear", metadata={"help": "constant | linear | exp"})
    decay_frames: int = field(default=50_000, metadata={"help": "env frames over which the weight decays"})
    motion_weight: float = field(default=0.1, metadata={"help": "weight of the co-fine-tuning motion-token loss"})
    batch_size: int = 32
    demos: int = field(default=10, metadata={"help": "expert demos of the task used by the term"})
    data: str = field(default="data/demos", metadata={"help": "demo folder (missing demos are collected)"})

    def __post_init__(self) -> None:
        if self.schedule not in BC_SCHEDULES:
            raise ValueError(f"unknown bc schedule {self.schedule!r}; allowed: {list(BC_SCHEDULES)}")
        for name in ("weight", "final", "motion_weight"):
            if getattr(self, name) < 0:
                raise ValueError(f"bc {name} must be >= 0, got {getattr(self, name)}")
        if self.schedule == "exp" and (self.weight > 0) != (self.final > 0):
            raise ValueError("the exp schedule needs weight and final both > 0 (or both 0)")
        if self.decay_frames < 1 or self.batch_size < 1 or self.demos < 1:
            raise ValueError("bc decay_frames, batch_size and demos must be >= 1")

    def weight_at(self, frames: int) -> float:
        if self.schedule == "constant" or self.weight == self.final:
            return self.weight
        p = min(1.0, frames / self.decay_frames)
        if self.schedule == "linear":
            return self.weight + (self.final - self.weight) * p
        return self.weight * (self.final / self.weight) ** p

    @property
    def active(self) -> bool:
        return self.weight > 0 or self.final > 0 or self.motion_weight > 0


@dataclass
class OptimConfig:
    """The optimiser settings PPO and SAC share, checked in one place."""

    frames_per_batch: int = 1000
    gamma: float = 0.99
    lr: float = field(default=3e-5, metadata={"help": "policy learning rate"})
    std_lr: float = field(default=0.0, metadata={"help": STD_LR_HELP})
    critic_lr: float = 3e-4
    max_grad_norm: float = 1.0
    critic_warmup_batches: int = field(default=0, metadata={"help": "the first N batches of updates train the "
                                                                    "critic only (the actor gets just the imitation "
                                                                    "term): an untrained critic's advantages or "
                                                                    "Q-gradients are noise"})
    imitation_lr: float = field(default=0.0, metadata={"help": "learning rate of a second Adam that steps the "
                                                               "actor on the imitation term alone, after each RL "
                                                               "step at lr; 0 = the imitation term joins the RL loss "
                                                               "in one Adam at lr. Adam's step does not scale with a "
                                                               "term's weight: this sets how far each moves the "
                                                               "policy. bc and sil train at it instead of lr"})
    ref_kl_coeff: float = field(default=0.0, metadata={"help": "weight of KL(policy || the policy RL started "
                                                               "from) on each update's own frames: an anchor "
                                                               "against drift where the demos are not; 0 = off"})

    @property
    def name(self) -> str:
        """``ppo`` or ``sac``: the prefix of these settings' flags."""
        return type(self).__name__.removesuffix("Config").lower()

    def __post_init__(self) -> None:
        name = self.name
        if self.critic_warmup_batches < 0:
            raise ValueError(f"{name} critic_warmup_batches must be >= 0, got {self.critic_warmup_batches}")
        if self.ref_kl_coeff < 0:
            raise ValueError(f"{name} ref_kl_coeff must be >= 0, got {self.ref_kl_coeff}")
        if self.imitation_lr < 0:
            raise ValueError(f"{name} imitation_lr must be >= 0, got {self.imitation_lr}")
        if self.std_lr < 0:
            raise ValueError(f"{name} std_lr must be >= 0, got {self.std_lr}")
        for key in ("lr", "critic_lr", "max_grad_norm"):
            if getattr(self, key) <= 0:
                raise ValueError(f"{name} {key} must be > 0, got {getattr(self, key)}")
        if not 0 < self.gamma <= 1:
            raise ValueError(f"{name} gamma must be in (0, 1], got {self.gamma}")

    @property
    def first_update_frames(self) -> int:
        """Env frames collected when the first update runs: after the first batch."""
        return self.frames_per_batch

    def critic_only(self, frames: int) -> bool:
        """Whether the update after ``frames`` env frames (this batch's included) is one of the
        first ``critic_warmup_batches``, which train the critic alone."""
        return frames < self.first_update_frames + self.critic_warmup_batches * self.frames_per_batch


@dataclass
class PPOConfig(OptimConfig):
    epochs: int = 4
    minibatch_size: int = 100
    clip_epsilon: float = 0.2
    lmbda: float = 0.95
    entropy_coeff: float = 1e-3
    critic_coeff: float = 0.5
    target_kl: float = field(default=0.0, metadata={"help": "stop a batch's RL steps once a minibatch's "
                                                             "approximate KL to the collecting policy exceeds "
                                                             "1.5 x this (the critic and the imitation term "
                                                             "keep their steps); 0 = off"})
    advantage: str = field(default="gae", metadata={"help": "how advantages are estimated: 'gae' (the critic's "
                                                         "GAE) or 'group' (each episode's return minus the "
                                                         "mean return of its start-state group, for every "
                                                         "step of it; the critic still trains but the actor "
                                                         "never reads it; needs --self-imitation-group > 1)"})
    advantage_norm: str = field(default="minibatch", metadata={"help": "how advantages are scaled: 'minibatch' "
                                                                   "(torchrl's default: mean 0, std 1 per "
                                                                   "minibatch), 'batch' (once over the whole "
                                                                   "batch) or 'none' (raw: steps scale with how "
                                                                   "much the return varies)"})

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.target_kl < 0:
            raise ValueError(f"ppo target_kl must be >= 0, got {self.target_kl}")
        if self.advantage not in ADVANTAGES:
            raise ValueError(f"ppo advantage must be one of {ADVANTAGES}, got {self.advantage!r}")
        if self.advantage_norm not in ADVANTAGE_NORMS:
            raise ValueError(f"ppo advantage_norm must be one of {ADVANTAGE_NORMS}, got {self.advantage_norm!r}")
        if self.minibatch_size < 1 or self.epochs < 1 or self.frames_per_batch < 1:
            raise ValueError("ppo frames_per_batch, epochs and minibatch_size must be >= 1")
        if self.frames_per_batch % self.minibatch_size:
            raise ValueError(f"ppo frames_per_batch ({self.frames_per_batch}) must be a multiple of "
                             f"minibatch_size ({self.minibatch_size})")


@dataclass
class SACConfig(OptimConfig):
    frames_per_batch: int = 200
    updates_per_batch: int = 50
    warmup_frames: int = field(default=1000, metadata={"help": "frames collected before the first update"})
    buffer_size: int = 100_000
    batch_size: int = 64
    tau: float = 0.005
    alpha_init: float = 0.02
    credit: str = field(default="step", metadata={"help": "what the critics learn from: 'step' (each step's "
                                                       "reward as collected) or 'group' (every step of an "
                                                       "episode gets its return minus the mean return of its "
                                                       "start-state group, divided by max_steps, so an "
                                                       "episode's steps sum to how much better it did than the "
                                                       "other tries from its state; needs "
                                                       "--self-imitation-group > 1)"})

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.credit not in SAC_CREDITS:
            raise ValueError(f"sac credit must be one of {SAC_CREDITS}, got {self.credit!r}")
        if min(self.frames_per_batch, self.updates_per_batch, self.buffer_size, self.batch_size) < 1:
            raise ValueError("sac frames_per_batch, updates_per_batch, buffer_size and batch_size must be >= 1")
        if not 0 < self.tau <= 1:
            raise ValueError(f"sac tau must be in (0, 1], got {self.tau}")

    @property
    def first_update_frames(self) -> int:
        """Updates wait for ``warmup_frames`` in the buffer: the first batch that gets there."""
        return max(1, -(-self.warmup_frames // self.frames_per_batch)) * self.frames_per_batch


@dataclass
class TrainConfig:
    task: str = field(default="drawer-open", metadata={"help": "Meta-World or dm_control task"})
    algo: str = field(default="ppo", metadata={"help": "ppo | sac | sb3-sac | bc (imitation-only control) | "
                                                   "sil (reward-filtered self-imitation, no RL gradient)"})
    reward: str = field(default="moto", metadata={"help": "moto | env | moto+success | none (a control: every "
                                                         "reward 0, so PPO's updates carry no signal)"})
    policy: str = field(default="", metadata={"help": "co-fine-tuned policy folder; empty = fine-tune one first (OUT/policy)"})
    prior: str = field(default="moto-metaworld", metadata={"help": "prior name or folder (reward and fine-tuning)"})
    frames: int = field(default=50_000, metadata={"help": "env frames of RL"})
    max_steps: int = field(default=200, metadata={"help": "env steps per training episode"})
    success_bonus: float = field(default=1.0, metadata={"help": "reward per successful step with --reward moto+success"})
    reward_context: str = field(default="chunked", metadata={"help": "MotoReward windows: chunked (KV-cached, the ranker's) | sliding"})
    reward_cap: str = field(default="none", metadata={"help": "none | demos: cap each pair's MotoReward at the "
                                                             "demos' mean value for that pair position (a guard "
                                                             "against reward hacking)"})
    reward_span: str = field(default="all", metadata={"help": "all | last: only the pairs of the episode's last "
                                                              "chunked window (the GPT's sequence_length pairs) "
                                                              "pay MotoReward, where a fixed-length episode shows "
                                                              "whether the task got done; the earlier pairs are "
                                                              "scored for context and pay 0"})
    eval_every: int = field(default=5000, metadata={"help": "env frames between evaluations"})
    eval_episodes: int = 10
    eval_seed: int = field(default=1000, metadata={"help": "env seed of the first evaluation episode"})
    final_episodes: int = field(default=0, metadata={"help": "after training, the start and the final policy on this "
                                                             "many fresh episodes (seeds 100000 on), into report.json; "
                                                             "0 = skip"})
    ckpt_every: int = field(default=5000, metadata={"help": "env frames between checkpoints"})
    keep_checkpoints: int = 2
    out: str = field(default="runs/train", metadata={"help": "run folder"})
    seed: int = 0
    reset_seed_stride: int = field(default=RESET_SEED_STRIDE, metadata={
        "help": "training episode i of seed s starts from env seed s * stride + i (one seed per group with "
                "self-imitation groups), so different seeds train on disjoint start states; 1 reproduces runs "
                "recorded before this setting existed, whose seeds s and s + 1 shared all but one start state"})
    resume: bool = field(default=False, metadata={"help": "continue the run in OUT from its newest checkpoint"})
    wandb: bool = field(default=False, metadata={"help": "also log to wandb (offline unless WANDB_MODE says otherwise)"})
    threads: int = field(default=0, metadata={"help": "torch threads; 0 = torch's default"})
    progress: bool = True
    precision: str = field(default="fp32", metadata={"help": "fp32 | bf16: bf16 autocast for the Moto policy's batched "
                                                             "passes (updates, SAC targets; faster on CPUs with AMX or "
                                                             "AVX512-BF16 and on GPUs); one-frame collection steps, "
                                                             "MotoReward, critics and evaluation stay fp32"})
    finetune_steps: int = field(default=1500, metadata={"help": "co-fine-tuning steps when no --policy is given"})
    bc_weight: float = field(default=1.0, metadata={"help": "imitation (action) loss weight at the start; 0 with --bc-final 0 = pure RL"})
    bc_final: float = field(default=0.1, metadata={"help": "imitation weight at the end of the decay"})
    bc_schedule: str = field(default="linear", metadata={"help": "constant | linear | exp"})
    bc_decay_frames: int = field(default=50_000, metadata={"help": "env frames over which the imitation weight decays"})
    motion_weight: float = field(default=0.1, metadata={"help": "weight of the co-fine-tuning motion-token loss on demos"})
    bc_batch_size: int = field(default=32, metadata={"help": "demo samples per imitation batch"})
    demos: int = field(default=10, metadata={"help": "expert demos of the task (imitation and co-fine-tuning)"})
    demo_data: str = field(default="data/demos", metadata={"help": "demo folder (missing demos are collected)"})
    self_imitation_top: float = field(default=0.0, metadata={"help": "self-imitation: rollouts whose reward return is in "
                                                                     "this top fraction of the last 64 join the "
                                                                     "imitation term's demos; 0 = off"})
    self_imitation_keep: int = field(default=32, metadata={"help": "self-imitation: most rollouts kept (oldest dropped)"})
    self_imitation_start: int = field(default=0, metadata={"help": "self-imitation: episodes ranked before any is "
                                                                   "kept (64 = a threshold from a full ranking "
                                                                   "window); 0 = from the first batch"})
    self_imitation_demo_share: float = field(default=0.0, metadata={"help": "self-imitation: share of each imitation "
                                                                            "batch drawn from the demos once rollouts "
                                                                            "are kept; 0 = uniform over demo and "
                                                                            "kept samples"})
    self_imitation_group: int = field(default=1, metadata={"help": "self-imitation: consecutive training episodes "
                                                                   "that start from one state (one reset seed); "
                                                                   "only each group's best return can be kept, so "
                                                                   "no start state gives more than one; "
                                                                   "1 = every episode its own state"})
    self_imitation_floor: bool = field(default=False, metadata={"help": "self-imitation: the cut never falls below "
                                                                        "the one the first 64 ranked episodes set "
                                                                        "(the start policy's rollouts), so a policy "
                                                                        "that gets worse cannot lower the bar to its "
                                                                        "own failures"})
    action_std: float = field(default=0.0, metadata={"help": "exploration noise at the start of RL: the Gaussian actor's "
                                                             "std per action dimension (the policy's log_std is set "
                                                             "to its log); 0 = keep the policy's (0.3 after "
                                                             "co-fine-tuning). ppo, sac and sil only: bc and "
                                                             "sb3-sac ignore the preset's value, and refuse the flag"})
    critic_time: bool = field(default=False, metadata={"help": "the critics also read the fraction of the episode "
                                                               "left (fixed-length episodes: the return-to-go "
                                                               "depends on it); the policy never sees it"})
    ppo: PPOConfig = field(default_factory=PPOConfig)
    sac: SACConfig = field(default_factory=SACConfig)

    def __post_init__(self) -> None:
        from moto_rl.models.gpt.configuration import _as_config

        from moto_rl.reward import CONTEXTS

        if self.reward_context not in CONTEXTS:
            raise ValueError(f"unknown reward_context {self.reward_context!r}; allowed: {list(CONTEXTS)}")
        if self.reward_cap not in REWARD_CAPS:
            raise ValueError(f"unknown reward_cap {self.reward_cap!r}; allowed: {list(REWARD_CAPS)}")
        moto_rl_run = self.reward in MOTO_REWARDS and self.algo not in ("bc", "sb3-sac")  # RL paid by MotoReward
        if self.reward_cap != "none" and not moto_rl_run:
            raise ValueError(f"--reward_cap {self.reward_cap} caps MotoReward: it needs --reward moto or moto+success "
                             f"and --algo ppo, sac or sil (got --reward {self.reward} --algo {self.algo})")
        if self.reward_span not in REWARD_SPANS:
            raise ValueError(f"unknown reward_span {self.reward_span!r}; allowed: {list(REWARD_SPANS)}")
        if self.reward_span != "all" and not moto_rl_run:
            raise ValueError(f"--reward_span {self.reward_span} picks the pairs MotoReward pays: it needs --reward "
                             f"moto or moto+success and --algo ppo, sac or sil (got --reward {self.reward} "
                             f"--algo {self.algo})")
        _ = self.imitation  # builds (and so validates) the imitation config from the bc_* fields
        self.ppo = _as_config(self.ppo, PPOConfig, "ppo")
        self.sac = _as_config(self.sac, SACConfig, "sac")
        if self.algo not in ALGOS:
            raise ValueError(f"unknown algo {self.algo!r}; allowed: {list(ALGOS)}")
        if self.reward not in REWARDS:
            raise ValueError(f"unknown reward {self.reward!r}; allowed: {list(REWARDS)}")
        if self.precision not in PRECISIONS:
            raise ValueError(f"unknown precision {self.precision!r}; allowed: {list(PRECISIONS)}")
        if self.algo == "sb3-sac" and self.reward != "env":
            raise ValueError("the sb3-sac baseline learns from the env reward: pass --reward env")
        if self.algo in ("bc", "sil") and not self.imitation.active:
            raise ValueError(f"--algo {self.algo} trains on the imitation term alone: give it a weight "
                             "(--bc-weight > 0)")
        if self.optim.imitation_lr and not self.imitation.active:
            raise ValueError(f"--{self.optim.name}.imitation_lr {self.optim.imitation_lr} steps the imitation term, "
                             "which is off: give it a weight (--bc-weight > 0) or leave imitation_lr at 0")
        if self.algo == "sil" and not self.self_imitation_top:
            raise ValueError("--algo sil imitates the rollouts the reward ranks highest: say which share with "
                             "--self-imitation-top (e.g. 0.25)")
        if self.algo == "sil" and self.reward == "none":
            raise ValueError("--algo sil ranks rollouts by their reward: --reward none gives it nothing to rank; "
                             f"allowed: {[r for r in REWARDS if r != 'none']}")
        if not 0 <= self.self_imitation_top < 1:
            raise ValueError(f"self_imitation_top must be in [0, 1), got {self.self_imitation_top}")
        if self.self_imitation_top and self.algo not in ("ppo", "sac", "sil"):
            raise ValueError(f"self-imitation learns from rollouts: use --algo ppo, sac or sil, not {self.algo}")
        if self.self_imitation_top and not self.imitation.active:
            raise ValueError("self-imitation trains through the imitation term: give it a weight (--bc-weight > 0)")
        if self.self_imitation_start < 0:
            raise ValueError(f"self_imitation_start must be >= 0 episodes, got {self.self_imitation_start}")
        if not 0 <= self.self_imitation_demo_share < 1:
            raise ValueError(f"self_imitation_demo_share must be in [0, 1), got {self.self_imitation_demo_share}")
        if self.reset_seed_stride < 1:
            raise ValueError(f"reset_seed_stride must be >= 1, got {self.reset_seed_stride}")
        last_reset = self.seed * self.reset_seed_stride + self.frames // max(self.max_steps, 1)
        if self.seed < 0 or last_reset >= 2**31:  # env seeds must fit numpy's RandomState (dm_control)
            raise ValueError(f"seed {self.seed} with reset_seed_stride {self.reset_seed_stride} gives reset seeds up to "
                             f"{last_reset}; allowed: 0 <= seed * stride + frames / max_steps < 2**31")
        if self.self_imitation_group < 1:
            raise ValueError(f"self_imitation_group must be >= 1 episodes per start state, got "
                             f"{self.self_imitation_group}")
        if ((self.self_imitation_start or self.self_imitation_demo_share or self.self_imitation_group > 1
             or self.self_imitation_floor)
                and not self.self_imitation_top):
            raise ValueError("self_imitation_start, self_imitation_demo_share, self_imitation_group and "
                             "self_imitation_floor shape self-imitation: turn it on with --self-imitation-top")
        for algo, setting, value in (("ppo", "advantage", self.ppo.advantage), ("sac", "credit", self.sac.credit)):
            if value == "group" and (self.algo != algo or self.self_imitation_group < 2):
                raise ValueError(f"{algo} {setting} 'group' compares the tries of one start state: it needs --algo "
                                 f"{algo} and --self-imitation-group >= 2 (got --algo {self.algo}, "
                                 f"--self-imitation-group {self.self_imitation_group})")
        for name in ("frames", "max_steps", "eval_every", "ckpt_every", "keep_checkpoints", "self_imitation_keep"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.action_std < 0:
            raise ValueError(f"action_std must be > 0 (or 0 to keep the policy's), got {self.action_std}")
        for name in ("eval_episodes", "final_episodes"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        fpb = self.frames_per_batch
        if fpb % self.max_steps:
            raise ValueError(f"{self.algo} frames_per_batch ({fpb}) must be a multiple of max_steps "
                             f"({self.max_steps}) so every batch holds whole episodes")
        if (fpb // self.max_steps) % self.self_imitation_group:
            raise ValueError(f"self_imitation_group ({self.self_imitation_group}) must divide the episodes per "
                             f"batch ({fpb // self.max_steps} = frames_per_batch {fpb} / max_steps "
                             f"{self.max_steps}) so every batch holds whole groups")
        for name in ("eval_every", "ckpt_every"):
            if getattr(self, name) % fpb:
                raise ValueError(f"{name} ({getattr(self, name)}) must be a multiple of the {self.algo} "
                                 f"frames_per_batch ({fpb})")

    @property
    def compares_groups(self) -> bool:
        """Whether the RL update compares each start state's tries (``--ppo.advantage group`` or
        ``--sac.credit group``), so it must know the batches' group layout."""
        return ((self.algo == "ppo" and self.ppo.advantage == "group")
                or (self.algo == "sac" and self.sac.credit == "group"))

    @property
    def explores(self) -> bool:
        """Whether the run samples the Moto actor, so that ``action_std`` applies."""
        return self.algo in EXPLORING_ALGOS

    def check_flags(self, flags: set[str]) -> None:
        """Refuse flags this run would ignore. Presets may set them for other algos
        (``configs/train.yaml`` sets ``action_std`` for ppo, sac and sil), a flag naming one is a
        mistake; called by the CLI with the fields given as flags."""
        if "action_std" in flags and self.action_std and not self.explores:
            raise ValueError(f"action_std sets the Moto actor's exploration noise: use --algo ppo, sac or sil, "
                             f"not {self.algo}")

    @property
    def imitation(self) -> ImitationConfig:
        return ImitationConfig(weight=self.bc_weight, final=self.bc_final, schedule=self.bc_schedule,
                               decay_frames=self.bc_decay_frames, motion_weight=self.motion_weight,
                               batch_size=self.bc_batch_size, demos=self.demos, data=self.demo_data)

    @property
    def optim(self) -> OptimConfig:
        """The optimiser settings the algorithm's updates run on: SAC's for sac, PPO's otherwise (bc and
        sil follow PPO's update schedule)."""
        return self.sac if self.algo == "sac" else self.ppo

    @property
    def frames_per_batch(self) -> int:
        return self.sac.frames_per_batch if self.algo in ("sac", "sb3-sac") else self.ppo.frames_per_batch


# Fields that only steer how a run is carried out; the others define the experiment.
RUN_CONTROL = ("frames", "resume", "progress", "threads", "wandb", "out", "keep_checkpoints", "final_episodes")


def uses_prior(cfg: TrainConfig) -> bool:
    """Whether the run depends on the prior: MotoReward, or co-fine-tuning the start policy from it."""
    if cfg.algo == "sb3-sac":
        return False
    return (cfg.reward in MOTO_REWARDS and cfg.algo != "bc") or not cfg.policy


def prior_sha256(name_or_path: str) -> str:
    """SHA-256 of the prior's ``prior.json``, which holds its weights' checksums and score settings:
    the identity of the reward model, whatever name or folder it is loaded by."""
    from moto_rl.prior import PRIOR_FILE, resolve_prior_path, sha256

    return sha256(resolve_prior_path(name_or_path) / PRIOR_FILE)


def check_run_config(cfg: TrainConfig, run_dir: Path) -> None:
    """Write ``run_dir/run_config.json`` on a run's first start; on a resume, refuse a config that
    changes the experiment (anything but the run-control fields), naming what differs.

    The prior is compared by content (``prior_sha256``), not by name: a copy of the same prior in
    another folder resumes, the shipped name after the shipped prior was replaced does not."""
    import json
    from dataclasses import asdict

    path = run_dir / "run_config.json"
    now = json.loads(json.dumps(asdict(cfg)))
    if uses_prior(cfg):
        now["prior_sha256"] = prior_sha256(cfg.prior)
    if path.is_file():
        before = json.loads(path.read_text())
        # a setting added after the run started compares as its default, which keeps the old behaviour,
        # or as what the run ran with where a new default changed it (LEGACY_SETTINGS)
        defaults = json.loads(json.dumps(asdict(type(cfg)())))
        for k, v in defaults.items():
            if k not in before:
                before[k] = LEGACY_SETTINGS.get(k, v)
            elif isinstance(v, dict) and isinstance(before[k], dict):
                before[k] = {**v, **before[k]}
        same_prior = "prior_sha256" in before and before.get("prior_sha256") == now.get("prior_sha256")
        skip = set(RUN_CONTROL) | ({"prior"} if same_prior else set())
        if "prior_sha256" not in before:  # a run config written before prior identities were recorded
            skip.add("prior_sha256")
        diff = {k: (before.get(k), now.get(k)) for k in sorted(set(before) | set(now))
                if k not in skip and before.get(k) != now.get(k)}
        if diff:
            lines = ", ".join(f"{k}: {a!r} -> {b!r}" for k, (a, b) in diff.items())
            raise ValueError(f"{run_dir} was started with another config ({lines}); resume with the same "
                             f"settings or start a new run (--out)")
    run_dir.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(now, indent=2))
    tmp.replace(path)
