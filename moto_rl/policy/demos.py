"""Co-fine-tuning samples from action-labelled episodes.

A sample starts at a stored frame ``i`` (env step ``s = frame_index[i]``) and spans ``steps``
Moto-GPT timesteps of ``dt`` env steps each. Timestep ``t`` carries the motion ids of the frame
pair (``s + t*dt``, ``s + (t+1)*dt``) and the ``chunk`` actions taken from env step
``s + t*dt`` on. Ids or actions past the end of the episode are masked out of the loss.
"""
from __future__ import annotations

import numpy as np
import torch

from moto_rl.data.dataset import frame_stride
from moto_rl.data.format import Episode


class DemoClips:
    def __init__(self, episodes: list[Episode], ids: list[np.ndarray] | None, dt: int, steps: int, chunk: int):
        if not episodes:
            raise ValueError("no demonstration episodes")
        if ids is not None and len(ids) != len(episodes):
            raise ValueError(f"{len(ids)} id arrays for {len(episodes)} episodes")
        act_dims = {ep.actions.shape[1] for ep in episodes}
        if len(act_dims) != 1:
            raise ValueError(f"episodes mix action sizes {sorted(act_dims)}")
        self.act_dim = act_dims.pop()
        self.episodes, self.ids, self.dt, self.steps, self.chunk = episodes, ids, dt, steps, chunk
        self.index = [(e, i) for e, ep in enumerate(episodes) for i in range(len(ep.frames))
                      if ep.frame_index[i] < ep.length]
        if not self.index:
            raise ValueError("no samples: every stored frame is past the last action")

    def __len__(self) -> int:
        return len(self.index)

    def sample(self, n: int, generator: torch.Generator) -> list[int]:
        """``n`` sample indices, uniform over every stored sample."""
        return torch.randint(0, len(self), (n,), generator=generator).tolist()

    def get(self, idx: list[int]) -> dict:
        t_, c, a_dim = self.steps, self.chunk, self.act_dim
        frames, instr = [], []
        ids = np.zeros((len(idx), t_, 8), np.int64)
        latent = np.zeros((len(idx), t_), np.float32)
        actions = np.zeros((len(idx), t_, c, a_dim), np.float32)
        act_mask = np.zeros((len(idx), t_, c), np.float32)
        for b, j in enumerate(idx):
            e, i = self.index[j]
            ep = self.episodes[e]
            frames.append(ep.frames[i])
            instr.append(ep.instruction)
            s0 = int(ep.frame_index[i])
            for t in range(t_):
                start = s0 + t * self.dt
                seg = ep.actions[start:start + c]
                actions[b, t, :len(seg)] = seg
                act_mask[b, t, :len(seg)] = 1.0
            if self.ids is not None:
                k = frame_stride(ep, self.dt)
                a = self.ids[e]
                for t in range(t_):
                    r = i + t * k
                    if r < len(a):
                        ids[b, t], latent[b, t] = a[r], 1.0
                    elif len(a):
                        ids[b, t] = a[-1]
        return {"frames": torch.from_numpy(np.stack(frames)), "instructions": instr,
                "ids": torch.from_numpy(ids), "latent_mask": torch.from_numpy(latent),
                "actions": torch.from_numpy(actions), "action_mask": torch.from_numpy(act_mask)}
