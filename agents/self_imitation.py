"""Self-imitation: the rollouts the reward ranks highest join the imitation term's demos.

MotoReward is a better judge of whole episodes than of single steps: on drawer-open its 125-step
return tells the start policy's successes from its failures (AUC 0.905), while PPO can climb its
per-step terms in the approach to the handle without opening anything (``benchmarks/RESULTS.md``).
Self-imitation (Oh et al. 2018; here in the form of reward-filtered behaviour cloning) uses the
ranking only: every collected episode whose return is among the top ``top`` fraction of the last
``RANK_WINDOW`` episodes' returns is kept, with the actions the stochastic actor took (clipped to
the action space, as the env executed them), and the imitation term trains on the demos and the
kept episodes alike (uniformly over their samples; at most ``keep`` episodes, the oldest dropped).
Selection sees the reward only, never ``success``; the kept episodes' true success rate is logged
(``sil_kept_success``) to show how well the reward filters.
"""
from __future__ import annotations

from typing import Any

import numpy as np
import torch

from moto_rl.data.format import Episode
from moto_rl.policy import DemoClips

RANK_WINDOW = 64  # episodes whose returns set the selection threshold


class SelfImitation:
    def __init__(self, demos: DemoClips, top: float, keep: int, frame_step: int, meta: dict[str, Any],
                 tokenize=None):
        """``demos``: the imitation term's expert clips; ``frame_step``: env steps between stored
        frames (the demos'); ``meta``: task and instruction of the kept episodes; ``tokenize``:
        episodes -> motion ids (the prior's tokenizer), or None when the policy predicts none."""
        if not 0 < top < 1:
            raise ValueError(f"self-imitation top fraction must be in (0, 1), got {top}")
        self.demos, self.top, self.keep, self.frame_step = demos, top, keep, frame_step
        self.meta, self.tokenize = {**meta, "policy": "self", "frame_step": frame_step}, tokenize
        self.returns: list[float] = []
        self.episodes: list[Episode] = []
        self.ids: list[np.ndarray] = []

    def add(self, batch, max_steps: int, low: np.ndarray, high: np.ndarray) -> dict[str, float]:
        """Rank a collected batch of whole episodes (``frames_per_batch = k * max_steps``) and keep
        the best; returns metrics."""
        nxt = batch["next"]
        rets = nxt["reward"].reshape(-1, max_steps).sum(-1).double().numpy()
        self.returns = (self.returns + rets.tolist())[-RANK_WINDOW:]
        threshold = float(np.quantile(self.returns, 1 - self.top))
        chosen = [i for i, r in enumerate(rets) if r >= threshold]
        if chosen:
            pix = batch["pixels"].reshape(len(rets), max_steps, *batch["pixels"].shape[-3:]).numpy()
            last = nxt["pixels"].reshape(pix.shape)[:, -1].numpy()
            act = np.clip(batch["action"].reshape(len(rets), max_steps, -1).numpy(), low, high).astype(np.float32)
            rew = nxt["reward"].reshape(len(rets), max_steps).numpy().astype(np.float32)
            succ = (nxt["success"].reshape(len(rets), max_steps).numpy().astype(bool) if "success" in nxt.keys()
                    else np.zeros((len(rets), max_steps), bool))
            steps = np.arange(0, max_steps + 1, self.frame_step)
            new = [self._episode(np.ascontiguousarray(np.concatenate([pix[i], last[i][None]])[steps]),
                                 steps.astype(np.int32), act[i], rew[i], succ[i]) for i in chosen]
            self.episodes = (self.episodes + new)[-self.keep:]
            if self.tokenize is not None:
                self.ids = (self.ids + self.tokenize(new))[-self.keep:]
        return {"sil_threshold": threshold, "sil_kept_batch": float(len(chosen)),
                "sil_kept_success": float(np.mean([succ[i].any() for i in chosen])) if chosen else 0.0,
                "sil_buffer": float(len(self.episodes))}

    def _episode(self, frames, frame_index, actions, rewards, successes) -> Episode:
        """A kept rollout as an in-memory episode (no simulator states: the imitation term reads none)."""
        return Episode(frames=frames, frame_index=frame_index, actions=actions, rewards=rewards, successes=successes,
                       states=np.zeros((len(actions) + 1, 0), np.float32),
                       meta={**self.meta, "length": len(actions), "success": bool(successes.any())})

    def clips(self) -> DemoClips:
        """The demos and the kept episodes, as one set of imitation clips."""
        if not self.episodes:
            return self.demos
        d = self.demos
        ids = None if d.ids is None else list(d.ids) + self.ids
        return DemoClips(list(d.episodes) + self.episodes, ids, d.dt, d.steps, d.chunk)

    # checkpoints hold tensors and plain lists only (``torch.load(weights_only=True)``)
    def state_dict(self) -> dict[str, Any]:
        eps = self.episodes
        state: dict[str, Any] = {"returns": list(self.returns), "n": len(eps)}
        if eps:
            state.update(frames=torch.from_numpy(np.stack([e.frames for e in eps])),
                         actions=torch.from_numpy(np.stack([e.actions for e in eps])),
                         rewards=torch.from_numpy(np.stack([e.rewards for e in eps])),
                         successes=torch.from_numpy(np.stack([e.successes for e in eps])),
                         frame_index=torch.from_numpy(eps[0].frame_index))
            if self.ids:
                state["ids"] = torch.from_numpy(np.stack(self.ids))
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.returns = [float(r) for r in state["returns"]]
        self.episodes, self.ids = [], []
        for i in range(int(state["n"])):
            self.episodes.append(self._episode(state["frames"][i].numpy(), state["frame_index"].numpy(),
                                               state["actions"][i].numpy(), state["rewards"][i].numpy(),
                                               state["successes"][i].numpy()))
            if "ids" in state:
                self.ids.append(state["ids"][i].numpy())
