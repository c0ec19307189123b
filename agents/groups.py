"""Start-state groups: ``group`` consecutive training episodes from one reset seed
(``--self-imitation-group`` k > 1), compared with each other rather than against a critic.

Batches hold whole episodes of ``max_steps`` frames in order (``TrainConfig`` checks that every
batch holds whole groups), so a batch's frames reshape to (groups, group, max_steps)."""
from __future__ import annotations

import torch


def relative_returns(reward: torch.Tensor, max_steps: int, group: int) -> torch.Tensor:
    """For every frame: its episode's return minus the mean return of its group, in ``reward``'s
    shape (GRPO's and RLOO's baseline: the other tries from the same state, no critic)."""
    per_step = reward.reshape(-1, group, max_steps)
    ret = per_step.sum(-1)
    rel = (ret - ret.mean(-1, keepdim=True)).unsqueeze(-1).expand(per_step.shape)
    return rel.reshape(reward.shape)


class GroupedBatches:
    """What an RL update that compares start-state groups needs to know: the batches' layout."""

    groups: tuple[int, int] | None = None  # (max_steps, group)

    def use_groups(self, max_steps: int, group: int) -> None:
        """Batches come as groups of ``group`` episodes of ``max_steps`` frames from one start state."""
        self.groups = (max_steps, group)

    def group_layout(self, setting: str) -> tuple[int, int]:
        """(max_steps, group), or a clear error naming ``setting`` if the run never said."""
        if self.groups is None:
            raise RuntimeError(f"{setting} 'group' needs use_groups(max_steps, group) before updates")
        return self.groups
