"""PPO on torchrl (``ClipPPOLoss`` + ``GAE``) with the imitation term added to every minibatch.

With ``critic_warmup_batches`` N the first N batches train the critic alone (the actor still
gets the imitation term): the first batch's advantages would come from a randomly initialised
critic, and PPO's normalised advantages turn that into full-size steps in random directions.

With ``ref_kl_coeff`` c > 0 every minibatch also pays ``c * KL(policy || start policy)`` on its
own frames (:class:`~moto_rl.agents.anchor.StartPolicyAnchor`): the frozen start policy gives each
batch's reference action distribution once, before the epochs, and the current distribution is
the one the clipped objective just built.

With ``target_kl`` k > 0 a batch's RL steps stop once a minibatch's approximate KL to the
collecting policy exceeds 1.5 k (Stable-Baselines3's and Spinning Up's early stop); its remaining
steps train the critic and the imitation term only, so imitation keeps its number of steps.

``advantage_norm`` picks how advantages are scaled: torchrl's per-minibatch standardisation
(``minibatch``, the default), one standardisation over the whole batch (``batch``), or none
(``none``). Standardised advantages make every step full-size whatever the reward says: with a
reward that says nothing (every reward 0) they are the critic's noise scaled to unit size; raw
ones shrink the steps as the return stops varying.

``advantage`` picks the estimator: the critic's GAE (``gae``, the default) or, with start-state
groups (``--self-imitation-group`` k > 1: k consecutive episodes start from one state), ``group``:
every step of an episode gets its return minus the mean return of its group, as GRPO (Shao et
al. 2024) and RLOO do without a critic. MotoReward judges whole episodes better than single steps,
and self-imitation's groups compare tries from the same state; group advantages give PPO's
gradient the same comparison. ``advantage_norm`` then scales them as it scales GAE's (``batch``:
groups whose tries all scored alike get small steps, ``minibatch`` rescales every minibatch).
The critic still trains on GAE's value targets; the actor never reads it. Measured on
drawer-open (``benchmarks/RESULTS.md``): at PPO's default lr, imitation in the same Adam, it did
not help (0.56 where GAE gave 0.70 and sil alone 0.97); at lr 3e-6 with the imitation term on its
own Adam (``imitation_lr`` 3e-5, preset ``configs/train/ppo_sil.yaml``) it gave 0.96 / 0.91 /
0.85 / 0.97 / 0.80 / 0.64 over seeds 0-5 from a 0.84 start (mean 0.855), where GAE gave the same
mean and sil alone 0.918."""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from moto_rl.agents.anchor import start_policy_anchor
from moto_rl.agents.config import PPOConfig
from moto_rl.agents.groups import GroupedBatches, relative_returns
from moto_rl.agents.imitation import ImitationTerm
from moto_rl.agents.modules import make_value
from moto_rl.agents.updates import (MeanMetrics, actor_optimizer, imitation_optimizer, step_with_imitation,
                                   trainable)


RL_TERMS = ("loss_objective", "loss_critic", "loss_entropy")
KL_STOP = 1.5  # target_kl's tolerance, as in Stable-Baselines3 and Spinning Up


class _ClipPPOLoss(ClipPPOLoss):
    """``ClipPPOLoss`` that keeps the current policy's distribution of its last call and the KL
    from the collecting policy, estimated as Stable-Baselines3 does (``(r - 1) - log r``, never
    negative, where torchrl's ``kl_approx`` is the mean log-ratio, which can be)."""

    def _log_weight(self, tensordict, adv_shape):
        out = super()._log_weight(tensordict, adv_shape)
        self.last_dist = out[1]
        with torch.no_grad():
            self.last_approx_kl = float(torch.mean(torch.expm1(out[0]) - out[0]))
        return out


def group_advantage(batch: TensorDictBase, max_steps: int, group: int) -> None:
    """Every frame's advantage := its episode's return minus its group's mean return, in place."""
    rel = relative_returns(batch["next", "reward"], max_steps, group)
    batch.set("advantage", rel.reshape(batch["advantage"].shape).to(batch["advantage"].dtype))


def standardise_advantage(batch: TensorDictBase, eps: float = 1e-8) -> None:
    """Mean 0, std 1 over the whole batch, in place (``advantage_norm='batch'``)."""
    adv = batch["advantage"]
    batch.set("advantage", (adv - adv.mean()) / adv.std().clamp_min(eps))


class PPO(GroupedBatches):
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
                           "critic": torch.optim.Adam(trainable(self.critic), lr=cfg.critic_lr),
                           **imitation_optimizer(policy, cfg)}
        self.modules = {"critic": self.critic}
        self.anchor = start_policy_anchor(actor, cfg.ref_kl_coeff)  # before a resume loads weights

    def update(self, batch: TensorDictBase, frames: int) -> dict[str, float]:
        cfg = self.cfg
        with torch.no_grad():
            self.advantage(batch)  # GAE: the critic's value targets, and the advantages unless ``group``
            if cfg.advantage == "group":
                group_advantage(batch, *self.group_layout("ppo advantage"))
            if cfg.advantage_norm == "batch":
                standardise_advantage(batch)
        data = batch.reshape(-1)
        warmup = cfg.critic_only(frames)
        anchored = self.anchor is not None and not warmup
        if anchored:
            ref_loc, ref_scale = self.anchor.reference_loc_scale(data["pixels"])
            data.set("ref_loc", ref_loc)
            data.set("ref_scale", ref_scale)
        means = MeanMetrics()
        rl_on = not warmup
        for _ in range(cfg.epochs):
            perm = torch.randperm(data.shape[0])
            for s in range(0, data.shape[0], cfg.minibatch_size):
                mb = data[perm[s:s + cfg.minibatch_size]]
                out = self.loss(mb)
                approx_kl = self.loss.last_approx_kl
                if rl_on and cfg.target_kl and approx_kl > KL_STOP * cfg.target_kl:
                    rl_on = False  # this batch's remaining steps: critic and imitation only
                terms = {k: out[k] for k in (RL_TERMS if rl_on else ("loss_critic",))}
                if anchored and rl_on:
                    dist = self.loss.last_dist.base_dist
                    terms["loss_ref_kl"] = self.anchor.loss(dist.loc, dist.scale, mb["ref_loc"], mb["ref_scale"])
                metrics = step_with_imitation(terms, self.imitation, self.policy, frames, self.optimizers,
                                              cfg.max_grad_norm)
                # how far each step moves the policy from the one that collected the batch
                means.add({**metrics, "approx_kl": approx_kl, "clip_fraction": float(out["clip_fraction"]),
                           "rl_step_fraction": float(rl_on),
                           "entropy": float(out["entropy"]) if "entropy" in out.keys() else 0.0})
        return means.means()

    def extra_save(self, folder) -> None:
        pass

    def extra_load(self, folder) -> None:
        pass
