"""RL fine-tuning of the co-fine-tuned Moto policy (PPO / SAC on torchrl, plus an imitation loss).

``moto-rl train --task drawer-open`` runs :func:`moto_rl.agents.train.run`.
"""
from moto_rl.agents.config import ALGOS, REWARDS, ImitationConfig, PPOConfig, SACConfig, TrainConfig

__all__ = ["ALGOS", "REWARDS", "ImitationConfig", "PPOConfig", "SACConfig", "TrainConfig"]
