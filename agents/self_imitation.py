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
(``sil_kept_success``, only for batches that keep an episode) to show how well the reward filters.

Two guards against the first kept rollouts outnumbering a few demos (from a 3-demo start, the
first 4-8 kept episodes pulled success down, ``benchmarks/RESULTS.md``): ``start`` keeps nothing
until that many episodes have been ranked (64 = a threshold from a full window), and
``demo_share`` draws that share of every imitation batch from the demos whatever the number of
kept episodes (0 = uniform over all samples, as above).

With ``group`` = k the training env starts k consecutive episodes from one state (one reset seed,
``moto_rl.agents.environment``) and only the best return of each group can be kept, if it clears
the threshold: best-of-k rejection sampling per start state. Without groups the top of a batch
comes mostly from the start states the policy already solves; with them each state gives at most
one rollout, its best try, so those states can no longer fill the buffer, and a state the
stochastic actor solves once in k tries counts as much as one it always solves.

The threshold is relative: when the policy gets worse, the last window's returns fall and so does
the bar, and the worse policy's failures start to clear it (in the rebuilt 4-seed run of the
two-stage recipe, the two seeds that ended lowest kept most failures exactly when their threshold
had dropped far below its early values, ``benchmarks/RESULTS.md``). With ``floor`` on the
threshold never falls below the one the first ``RANK_WINDOW`` ranked episodes set, the start
policy's rollouts: a rollout is kept only if it ranks among the top of both the recent window and
the start's. Until the window first fills the two cuts are the same. Measured there, it kept one
of the two seeds' buffers free of failures (0.86 -> 0.93) but not the other's, whose failures
scored like its successes (0.71 -> 0.64): it is off by default.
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
                 tokenize=None, start: int = 0, demo_share: float = 0.0, group: int = 1, floor: bool = False):
        """``demos``: the imitation term's expert clips; ``frame_step``: env steps between stored
        frames (the demos'); ``meta``: task and instruction of the kept episodes; ``tokenize``:
        episodes -> motion ids (the prior's tokenizer), or None when the policy predicts none;
        ``start``: episodes ranked before any is kept; ``demo_share``: share of each imitation
        batch drawn from the demos (0 = uniform over demo and kept samples); ``group``: consecutive
        episodes of a batch that share a start state, of which only the best can be kept; ``floor``:
        the threshold never falls below the first ``RANK_WINDOW`` ranked episodes' cut."""
        if not 0 < top < 1:
            raise ValueError(f"self-imitation top fraction must be in (0, 1), got {top}")
        if start < 0:
            raise ValueError(f"self-imitation start must be >= 0 episodes, got {start}")
        if not 0 <= demo_share < 1:
            raise ValueError(f"self-imitation demo share must be in [0, 1), got {demo_share}")
        self.demos, self.top, self.keep, self.frame_step = demos, top, keep, frame_step
        if group < 1:
            raise ValueError(f"self-imitation group must be >= 1 episodes per start state, got {group}")
        self.start, self.demo_share, self.group, self.floor = start, demo_share, group, floor
        self.meta, self.tokenize = {**meta, "policy": "self", "frame_step": frame_step}, tokenize
        self.returns: list[float] = []
        self.ranked = 0  # episodes ranked so far (``returns`` holds the last RANK_WINDOW)
        self.first: list[float] = []  # the first RANK_WINDOW ranked returns (``floor``'s cut)
        self.episodes: list[Episode] = []
        self.ids: list[np.ndarray] = []

    def add(self, batch, max_steps: int, low: np.ndarray, high: np.ndarray) -> dict[str, float]:
        """Rank a collected batch of whole episodes (``frames_per_batch = k * max_steps``) and keep
        the best; returns metrics."""
        nxt = batch["next"]
        rets = nxt["reward"].reshape(-1, max_steps).sum(-1).double().numpy()
        if len(rets) % self.group:  # checked before the ranking window takes the batch in
            raise ValueError(f"a batch of {len(rets)} episodes does not split into groups of {self.group}")
        self.returns = (self.returns + rets.tolist())[-RANK_WINDOW:]
        self.first = (self.first + rets.tolist())[:RANK_WINDOW]
        self.ranked += len(rets)
        threshold = float(np.quantile(self.returns, 1 - self.top))
        metrics = {}
        if self.floor:
            floor = float(np.quantile(self.first, 1 - self.top))
            threshold, metrics["sil_floor"] = max(threshold, floor), floor
        # each group's best episode (group 1: every episode)
        best = np.arange(0, len(rets), self.group) + rets.reshape(-1, self.group).argmax(1)
        chosen = [int(i) for i in best if rets[i] >= threshold] if self.ranked >= self.start else []
        metrics.update(sil_threshold=threshold, sil_kept_batch=float(len(chosen)))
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
            # only here: a batch that keeps nothing has no kept-success rate (a 0 would drag its means down)
            metrics["sil_kept_success"] = float(np.mean([succ[i].any() for i in chosen]))
        metrics["sil_buffer"] = float(len(self.episodes))
        return metrics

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
        clips = (list(d.episodes) + self.episodes, ids, d.dt, d.steps, d.chunk)
        if self.demo_share:
            return SharedClips(*clips, first_episodes=len(d.episodes), first_share=self.demo_share)
        return DemoClips(*clips)

    # checkpoints hold tensors and plain lists only (``torch.load(weights_only=True)``)
    def state_dict(self) -> dict[str, Any]:
        eps = self.episodes
        state: dict[str, Any] = {"returns": list(self.returns), "first": list(self.first), "ranked": self.ranked,
                                 "n": len(eps)}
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
        self.ranked = int(state.get("ranked", len(self.returns)))  # runs saved before it was recorded
        if "first" not in state and self.floor:  # saved before ``floor`` existed: its cut cannot be rebuilt
            raise ValueError("this checkpoint does not hold the first ranked returns that --self-imitation-floor "
                             "needs (saved before the flag existed); resume it without the flag")
        self.first = [float(r) for r in state.get("first", [])]
        self.episodes, self.ids = [], []
        for i in range(int(state["n"])):
            self.episodes.append(self._episode(state["frames"][i].numpy(), state["frame_index"].numpy(),
                                               state["actions"][i].numpy(), state["rewards"][i].numpy(),
                                               state["successes"][i].numpy()))
            if "ids" in state:
                self.ids.append(state["ids"][i].numpy())


class SharedClips(DemoClips):
    """Clips whose first ``first_episodes`` episodes (the demos) fill ``first_share`` of every
    sampled batch (rounded), the others the rest, each part uniform over its own samples."""

    def __init__(self, episodes: list[Episode], ids, dt: int, steps: int, chunk: int, first_episodes: int,
                 first_share: float):
        super().__init__(episodes, ids, dt, steps, chunk)
        self.first_share = first_share
        self.n_first = sum(1 for e, _ in self.index if e < first_episodes)  # ``index`` is in episode order
        if not 0 < self.n_first < len(self):
            raise ValueError(f"shared clips need samples on both sides of episode {first_episodes}: "
                             f"{self.n_first} of {len(self)}")

    def sample(self, n: int, generator: torch.Generator) -> list[int]:
        k = round(self.first_share * n)
        first = torch.randint(0, self.n_first, (k,), generator=generator)
        rest = torch.randint(self.n_first, len(self), (n - k,), generator=generator)
        return torch.cat([first, rest]).tolist()
