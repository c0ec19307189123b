"""SAC on torchrl (``SACLoss`` with twin Q critics, ``SoftUpdate``, a ``ReplayBuffer``), with the
imitation term added to the actor loss of every update.

With ``critic_warmup_batches`` N the first N batches of updates (from the one that finds
``warmup_frames`` in the buffer) train the twin critics and alpha alone; the actor gets only the
imitation term, so it does not follow the Q-gradients of critics that have not yet learnt the
start policy's values.

With ``ref_kl_coeff`` c > 0 every update from then on also pays ``c * KL(policy || start policy)``
on its replay sample (:class:`~moto_rl.agents.anchor.StartPolicyAnchor`, shared with PPO): the
current distribution is the one the actor loss just built, the reference one the frozen start
policy's on the same frames. It bounds how far the actor follows Q where the demos do not reach:
the imitation term's pull vanishes near the demos' actions, while the Q-gradient does not.

With ``credit`` ``group`` (start-state groups, ``--self-imitation-group`` k > 1) the buffer stores,
for every step, its episode's return minus its group's mean return, divided by ``max_steps``: the
critics learn which actions lead to episodes that beat the other tries from the same state, the
comparison grouped self-imitation and PPO's group advantages make, instead of the per-step
MotoReward, which judges single steps less well than whole episodes. The collected batch itself
keeps its rewards (self-imitation and the logs read them)."""
from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDictBase
from torchrl.data import LazyTensorStorage, RandomSampler, ReplayBuffer
from torchrl.objectives import SACLoss, SoftUpdate

from moto_rl.agents.anchor import start_policy_anchor
from moto_rl.agents.config import SACConfig
from moto_rl.agents.groups import GroupedBatches, relative_returns
from moto_rl.agents.imitation import ImitationTerm
from moto_rl.agents.modules import make_qvalue
from moto_rl.agents.updates import MeanMetrics, actor_optimizer, imitation_optimizer, step_with_imitation
from moto_rl.utils.plain_pickle import check_plain_pickle

RL_TERMS = ("loss_actor", "loss_qvalue", "loss_alpha")
CRITIC_TERMS = ("loss_qvalue", "loss_alpha")  # the critic warm-up's: the actor's Q-term left out
STORED_KEYS = ("pixels", "observation", "action", ("next", "pixels"), ("next", "observation"),
               ("next", "reward"), ("next", "done"), ("next", "terminated"), ("next", "truncated"))


class _SACLoss(SACLoss):
    """``SACLoss`` that keeps the actor's (loc, scale) of its last actor loss, with their graph."""

    def actor_loss(self, tensordict):
        out = super().actor_loss(tensordict)
        self.last_loc_scale = tensordict.get("loc"), tensordict.get("scale")
        return out


class SAC(GroupedBatches):
    name = "sac"

    def __init__(self, cfg: SACConfig, actor, policy, state_dim: int, act_dim: int, action_spec,
                 imitation: ImitationTerm):
        self.cfg, self.policy, self.imitation = cfg, policy, imitation
        self.qvalue = make_qvalue(state_dim, act_dim)
        self.loss = _SACLoss(actor, self.qvalue, num_qvalue_nets=2, loss_function="l2", alpha_init=cfg.alpha_init,
                             action_spec=action_spec, delay_qvalue=True)
        self.loss.make_value_estimator(gamma=cfg.gamma)
        self.target = SoftUpdate(self.loss, tau=cfg.tau)
        self.buffer = ReplayBuffer(storage=LazyTensorStorage(cfg.buffer_size), sampler=RandomSampler(),
                                   batch_size=cfg.batch_size)
        q_params = list(self.loss.qvalue_network_params.values(True, True))
        self.actor_opt = actor_optimizer(policy, cfg.lr, cfg.std_lr)
        self.critic_opt = torch.optim.Adam(q_params, lr=cfg.critic_lr)
        self.alpha_opt = torch.optim.Adam([self.loss.log_alpha], lr=cfg.critic_lr)
        self.modules = {"loss": self.loss}
        self.anchor = start_policy_anchor(actor, cfg.ref_kl_coeff)  # before a resume loads weights
        self.optimizers = {"actor": self.actor_opt, "critic": self.critic_opt, "alpha": self.alpha_opt,
                           **imitation_optimizer(policy, cfg)}

    def stored(self, batch: TensorDictBase) -> TensorDictBase:
        """What the buffer keeps of a batch: its frames, with ``credit``'s rewards."""
        frames = batch.reshape(-1).select(*STORED_KEYS)
        if self.cfg.credit == "group":
            max_steps, group = self.group_layout("sac credit")
            frames = frames.clone()
            frames.set(("next", "reward"), relative_returns(frames["next", "reward"], max_steps, group) / max_steps)
        return frames

    def update(self, batch: TensorDictBase, frames: int) -> dict[str, float]:
        cfg = self.cfg
        self.buffer.extend(self.stored(batch))
        if len(self.buffer) < cfg.warmup_frames:
            return {"buffer": float(len(self.buffer))}
        means = MeanMetrics()
        rl_on = not cfg.critic_only(frames)
        for _ in range(cfg.updates_per_batch):
            sample = self.buffer.sample()
            out = self.loss(sample)
            terms = {k: out[k] for k in (RL_TERMS if rl_on else CRITIC_TERMS)}
            if self.anchor is not None and rl_on:
                terms["loss_ref_kl"] = self.anchor.loss(*self.loss.last_loc_scale,
                                                        *self.anchor.reference_loc_scale(sample["pixels"]))
            metrics = step_with_imitation(terms, self.imitation, self.policy, frames, self.optimizers,
                                          cfg.max_grad_norm)
            self.target.step()
            means.add({**metrics, "alpha": float(out["alpha"]), "entropy": float(out["entropy"]),
                       "rl_step_fraction": float(rl_on)})
        return {**means.means(), "buffer": float(len(self.buffer))}

    def extra_save(self, folder: Path) -> None:
        self.buffer.dumps(str(Path(folder) / "replay"))

    def extra_load(self, folder: Path) -> None:
        replay = Path(folder) / "replay"
        for pickled in sorted(replay.rglob("*.pkl")):  # torchrl unpickles its prefetch state: check it first
            check_plain_pickle(pickled)
        self.buffer.loads(str(replay))
