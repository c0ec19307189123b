"""The imitation term shared by PPO and SAC: the co-fine-tuning loss on demos, re-weighted.

``loss = w(frames) * (arm_loss_weight * arm + gripper_loss_weight * gripper) + motion_weight * motion CE``

with ``w`` from :class:`~moto_rl.agents.config.ImitationConfig`. It uses the same clips, masks
and loss weights as ``moto-rl finetune-policy``; its sampler has its own generator, saved with
the run, so a resumed run draws the same demo batches.
"""
from __future__ import annotations

import torch

from moto_rl.agents.config import ImitationConfig
from moto_rl.agents.modules import policy_autocast
from moto_rl.policy import DemoClips, MotoPolicy


class ImitationTerm:
    def __init__(self, cfg: ImitationConfig, clips: DemoClips | None, seed: int, precision: str = "fp32"):
        if cfg.active and clips is None:
            raise ValueError("the imitation term is on but no demos were given")
        self.cfg, self.clips, self.precision = cfg, clips, precision
        self.generator = torch.Generator().manual_seed(seed + 12345)

    def loss(self, policy: MotoPolicy, frames: int) -> tuple[torch.Tensor | None, dict[str, float]]:
        """One demo batch -> (weighted loss or None when off, metrics)."""
        w, mw = self.cfg.weight_at(frames), self.cfg.motion_weight
        if self.clips is None or (w == 0 and mw == 0):
            return None, {"bc_weight": w}
        idx = self.clips.sample(self.cfg.batch_size, self.generator)
        with policy_autocast(policy, self.precision):
            out = policy.demo_forward(self.clips.get(idx), self.generator)
        c = policy.gpt.config
        action = c.arm_loss_weight * out.loss_arm.float() + c.gripper_loss_weight * out.loss_gripper.float()
        total = w * action
        metrics = {"bc_weight": w, "bc_action": action.item()}
        if out.loss_motion is not None and mw > 0:
            total = total + mw * out.loss_motion.float()
            metrics["bc_motion_ce"] = out.loss_motion.item()
        return total, metrics

    def state_dict(self) -> dict:
        return {"generator": self.generator.get_state()}

    def load_state_dict(self, state: dict) -> None:
        self.generator.set_state(state["generator"])
