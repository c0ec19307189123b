"""``moto-rl imagine --task drawer-open --steps K --out rollout.gif``: watch what Moto imagines.

The first frame comes from ``moto_rl.envs.make(task).reset(seed)``; Moto-GPT generates motion
tokens for the task's instruction and the decoder renders each next frame from the previous one.
``--from-video DEMO`` (an ``.npy`` of env-rate frames or an episode ``.npz``) transfers the demo's
motion onto the new first frame instead. The GIF holds the first frame and the imagined ones.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from moto_rl.data.format import read_episode
from moto_rl.imagination import imagine, transfer
from moto_rl.ranking import get_prior

logger = logging.getLogger(__name__)


@dataclass
class ImagineConfig:
    task: str = "drawer-open"
    steps: int = field(default=8, metadata={"help": "frame pairs to imagine"})
    out: str = "rollout.gif"
    model: str = "moto-metaworld"
    seed: int = 0
    instruction: str = ""
    temperature: float = 1.0
    top_k: int = 20
    greedy: bool = False
    from_video: str = field(default="", metadata={"help": "demo to transfer (.npy frames or episode .npz)"})
    scale: int = field(default=3, metadata={"help": "GIF upscaling factor"})

    def __post_init__(self) -> None:
        if self.steps < 1:
            raise ValueError(f"steps must be >= 1, got {self.steps}")
        if not self.out.endswith(".gif"):
            raise ValueError(f"--out must end in .gif, got {self.out!r}")


def write_gif(path: Path, frames: np.ndarray, scale: int, fps: int = 4) -> None:
    import imageio.v2 as imageio

    big = frames.repeat(scale, axis=1).repeat(scale, axis=2)
    path.parent.mkdir(parents=True, exist_ok=True)
    imageio.mimsave(path, list(big), duration=1.0 / fps, loop=0)


def run(cfg: ImagineConfig) -> Path:
    import moto_rl.envs as E

    prior = get_prior(cfg.model)
    env = E.make(cfg.task, image_size=prior.info.image_size, camera=prior.info.camera)
    first = env.reset(seed=cfg.seed)[0]["pixels"]
    env.close()
    if cfg.from_video:
        p = Path(cfg.from_video)
        demo = read_episode(p).frames if p.suffix == ".npz" else np.load(p, allow_pickle=False)
        if p.suffix == ".npz":  # stored every frame_step env steps: back to env rate for transfer
            step = int(read_episode(p).meta.get("frame_step", 1))
            demo = np.repeat(demo, step, axis=0)
        frames, ids = transfer(prior, demo, first)
    else:
        instruction = prior.instruction(cfg.task, cfg.instruction or None)
        frames, ids = imagine(prior, first, instruction, cfg.steps, temperature=cfg.temperature,
                              top_k=cfg.top_k or None, greedy=cfg.greedy, seed=cfg.seed)
    out = Path(cfg.out)
    write_gif(out, frames, cfg.scale)
    print(f"wrote {out}: {len(frames)} frames ({len(ids)} imagined pairs, dt={prior.dt} env steps each)")
    return out
