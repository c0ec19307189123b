"""PPO on torchrl (``ClipPPOLoss`` + ``GAE``) with the imitation term added to every minibatch.

With ``critic_warmup_batches`` N the first N batches train the critic alone (the actor still
gets the imitation term): the first batch's advantages would come from a randomly initialised
critic, and PPO's normalised advantages turn that into full-size steps in random directions."""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from moto_rl.agents.config import PPOConfig
from moto_rl.agents.imitation import ImitationTerm
from moto_rl.agents.modules import make_value
from moto_rl.agents.updates import MeanMetrics, actor_optimizer, step_with_imitation, trainable


class PPO:
    name = "ppo"

    def __init__(self, cfg: PPOConfig, actor, policy, state_dim: int, act_dim: int, action_spec,
                 imitation: ImitationTerm):
        self.cfg, self.policy, self.imitation = cfg, policy, imitation
        self.critic = make_value(state_dim)
        self.advantage = GAE(gamma=cfg.gamma, lmbda=cfg.lmbda, value_network=self.critic, average_gae=False)
        self.loss = ClipPPOLoss(actor, self.critic, clip_epsilon=cfg.clip_epsilon, entropy_coeff=cfg.entropy_coeff,
                                critic_coeff=cfg.critic_coeff, normalize_advantage=True,
                                loss_critic_type="smooth_l1")
        self.optimizers = {"actor": actor_optimizer(policy, cfg.lr, cfg.std_lr),
                           "critic": torch.optim.Adam(trainable(self.critic), lr=cfg.critic_lr)}
        self.modules = {"critic": self.critic}

    def update(self, batch: TensorDictBase, frames: int) -> dict[str, float]:
        cfg = self.cfg
        with torch.no_grad():
            self.advantage(batch)
        data = batch.reshape(-1)
        warmup = frames <= cfg.critic_warmup_batches * cfg.frames_per_batch
        keys = ("loss_critic",) if warmup else ("loss_objective", "loss_critic", "loss_entropy")
        means = MeanMetrics()
        for _ in range(cfg.epochs):
            perm = torch.randperm(data.shape[0])
            for s in range(0, data.shape[0], cfg.minibatch_size):
                out = self.loss(data[perm[s:s + cfg.minibatch_size]])
                terms = {k: out[k] for k in keys}
                metrics = step_with_imitation(terms, self.imitation, self.policy, frames,
                                              list(self.optimizers.values()), cfg.max_grad_norm)
                means.add({**metrics, "entropy": float(out["entropy"]) if "entropy" in out.keys() else 0.0})
        return means.means()

    def extra_save(self, folder) -> None:
        pass

    def extra_load(self, folder) -> None:
        pass
