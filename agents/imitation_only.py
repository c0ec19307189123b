"""Imitation without an RL gradient: the imitation-only control (``--algo bc``) and reward-filtered
self-imitation (``--algo sil``), both on PPO's update schedule with the RL loss left out.

Each "batch" of ``ppo.frames_per_batch`` frames makes as many optimizer steps as a PPO batch does
(``epochs * frames_per_batch / minibatch_size``), each on the imitation term alone, with PPO's
policy learning rate (its ``imitation_lr`` where that is set) and the same imitation weight
schedule over frames. No env is stepped: the frames are virtual, so that evaluations line up with
the PPO runs. What PPO + imitation gains over this control is what the reward added.

``--algo sil`` does step the env: it collects whole episodes with the stochastic actor like PPO,
and the reward's only role is to rank them. The episodes whose return is in the top fraction
(``--self-imitation-top``) join the demos (``moto_rl.agents.self_imitation``), and the same
imitation-only steps train on both: reward-filtered behaviour cloning, the policy-improvement step
of expert iteration and of RAFT/ReST-style fine-tuning. It has no critic and no policy gradient,
so MotoReward's per-step terms, which PPO and SAC can climb without opening anything, never reach
the policy; only its ranking of whole episodes does.
"""
from __future__ import annotations

from moto_rl.agents.config import PPOConfig
from moto_rl.agents.imitation import ImitationTerm
from moto_rl.agents.updates import MeanMetrics, actor_optimizer, step_with_imitation


class ImitationOnly:
    name = "bc"
    collects = False  # the loop advances the frame counter without stepping the env

    def __init__(self, cfg: PPOConfig, actor, policy, state_dim: int, act_dim: int, action_spec,
                 imitation: ImitationTerm):
        self.cfg, self.policy, self.imitation = cfg, policy, imitation
        # at PPO's imitation_lr where it is set: the imitation steps of PPO + imitation at that setting
        self.optimizers = {"actor": actor_optimizer(policy, cfg.imitation_lr or cfg.lr, cfg.std_lr)}
        self.modules: dict = {}

    @property
    def steps_per_batch(self) -> int:
        return self.cfg.epochs * (self.cfg.frames_per_batch // self.cfg.minibatch_size)

    def update(self, batch, frames: int) -> dict[str, float]:
        means = MeanMetrics()
        for _ in range(self.steps_per_batch):
            means.add(step_with_imitation({}, self.imitation, self.policy, frames, self.optimizers,
                                          self.cfg.max_grad_norm))
        return means.means()

    def extra_save(self, folder) -> None:
        pass

    def extra_load(self, folder) -> None:
        pass


class FilteredImitation(ImitationOnly):
    name = "sil"
    collects = True  # rollouts are ranked by the reward, the best join the imitation term's clips
