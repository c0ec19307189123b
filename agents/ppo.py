"""PPO on torchrl (``ClipPPOLoss`` + ``GAE``) with the imitation term added to every minibatch.

With ``critic_warmup_batches`` N the first N batches train the critic alone (the actor still
gets the imitation term): the first batch's advantages would come from a randomly initialised
critic, and PPO's normalised advantages turn that into full-size steps in random directions.

With ``ref_kl_coeff`` c > 0 every minibatch also pays ``c * KL(policy || start policy)`` on its
own frames (the standard guard of RL fine-tuning against a learned reward, as in RLHF): a frozen
copy of the actor as it was when RL began gives each batch's reference action distribution once,
before the epochs, and the current distribution is the one the clipped objective just built.

``advantage_norm`` picks how advantages are scaled: torchrl's per-minibatch standardisation
(``minibatch``, the default), one standardisation over the whole batch (``batch``), or none
(``none``). Standardised advantages make every step full-size whatever the reward says: with a
reward that says nothing (every reward 0) they are the critic's noise scaled to unit size; raw
ones shrink the steps as the return stops varying."""
from __future__ import annotations

import copy

import torch
from tensordict import TensorDictBase
from torch.distributions import Independent, Normal, kl_divergence
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from moto_rl.agents.config import PPOConfig
from moto_rl.agents.imitation import ImitationTerm
from moto_rl.agents.modules import make_value
from moto_rl.agents.updates import MeanMetrics, actor_optimizer, step_with_imitation, trainable


REF_CHUNK = 100  # frames per pass of the frozen reference actor


class _ClipPPOLoss(ClipPPOLoss):
    """``ClipPPOLoss`` that keeps the current policy's distribution of its last call."""

    def _log_weight(self, tensordict, adv_shape):
        out = super()._log_weight(tensordict, adv_shape)
        self.last_dist = out[1]
        return out


def standardise_advantage(batch: TensorDictBase, eps: float = 1e-8) -> None:
    """Mean 0, std 1 over the whole batch, in place (``advantage_norm='batch'``)."""
    adv = batch["advantage"]
    batch.set("advantage", (adv - adv.mean()) / adv.std().clamp_min(eps))


class PPO:
    name = "ppo"

    def __init__(self, cfg: PPOConfig, actor, policy, state_dim: int, act_dim: int, action_spec,
                 imitation: ImitationTerm):
        self.cfg, self.policy, self.imitation = cfg, policy, imitation
        self.critic = make_value(state_dim)
        self.advantage = GAE(gamma=cfg.gamma, lmbda=cfg.lmbda, value_network=self.critic, average_gae=False)
        self.loss = _ClipPPOLoss(actor, self.critic, clip_epsilon=cfg.clip_epsilon, entropy_coeff=cfg.entropy_coeff,
                                critic_coeff=cfg.critic_coeff,
                                normalize_advantage=cfg.advantage_norm == "minibatch",
                                loss_critic_type="smooth_l1")
        self.optimizers = {"actor": actor_optimizer(policy, cfg.lr, cfg.std_lr),
                           "critic": torch.optim.Adam(trainable(self.critic), lr=cfg.critic_lr)}
        self.modules = {"critic": self.critic}
        # built before a resume loads the checkpoint's weights: the start policy, in every run
        self.reference = None
        if cfg.ref_kl_coeff > 0:
            self.reference = copy.deepcopy(actor.module[0].module).eval().requires_grad_(False)

    @torch.no_grad()
    def _reference(self, data: TensorDictBase) -> None:
        pixels = data["pixels"]
        out = [self.reference(pixels[i:i + REF_CHUNK]) for i in range(0, pixels.shape[0], REF_CHUNK)]
        data.set("ref_loc", torch.cat([o[0] for o in out]))
        data.set("ref_scale", torch.cat([o[1] for o in out]))

    def update(self, batch: TensorDictBase, frames: int) -> dict[str, float]:
        cfg = self.cfg
        with torch.no_grad():
            self.advantage(batch)
            if cfg.advantage_norm == "batch":
                standardise_advantage(batch)
        data = batch.reshape(-1)
        warmup = frames <= cfg.critic_warmup_batches * cfg.frames_per_batch
        keys = ("loss_critic",) if warmup else ("loss_objective", "loss_critic", "loss_entropy")
        anchored = self.reference is not None and not warmup
        if anchored:
            self._reference(data)
        means = MeanMetrics()
        for _ in range(cfg.epochs):
            perm = torch.randperm(data.shape[0])
            for s in range(0, data.shape[0], cfg.minibatch_size):
                mb = data[perm[s:s + cfg.minibatch_size]]
                out = self.loss(mb)
                terms = {k: out[k] for k in keys}
                if anchored:
                    ref = Independent(Normal(mb["ref_loc"], mb["ref_scale"]), 1)
                    terms["loss_ref_kl"] = cfg.ref_kl_coeff * kl_divergence(self.loss.last_dist, ref).mean()
                metrics = step_with_imitation(terms, self.imitation, self.policy, frames,
                                              list(self.optimizers.values()), cfg.max_grad_norm)
                # how far each step moves the policy from the one that collected the batch
                moved = {k: float(out[k]) for k in ("clip_fraction", "kl_approx") if k in out.keys()}
                means.add({**metrics, **moved,
                           "entropy": float(out["entropy"]) if "entropy" in out.keys() else 0.0})
        return means.means()

    def extra_save(self, folder) -> None:
        pass

    def extra_load(self, folder) -> None:
        pass
