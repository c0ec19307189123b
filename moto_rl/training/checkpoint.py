"""Training checkpoints: ``<run>/checkpoints/<step>/`` written atomically, resumable exactly.

A checkpoint folder holds the model (``model/`` via ``save_pretrained``: config.json +
model.safetensors) and ``state.pt`` with the optimizer, scheduler, step and RNG states: tensors,
numbers and strings only, so it loads with ``torch.load(weights_only=True)``.
"""
from __future__ import annotations

import logging
import os
import random
import shutil
import tempfile
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

logger = logging.getLogger(__name__)


def rng_state() -> dict[str, Any]:
    np_state = np.random.get_state()
    return {"torch": torch.get_rng_state(), "python": list(random.getstate()[1]),
            "python_version": random.getstate()[0], "python_gauss": random.getstate()[2],
            "numpy_keys": torch.from_numpy(np_state[1].astype(np.int64)), "numpy_pos": int(np_state[2]),
            "numpy_has_gauss": int(np_state[3]), "numpy_gauss": float(np_state[4])}


def set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    random.setstate((state["python_version"], tuple(state["python"]), state["python_gauss"]))
    np.random.set_state(("MT19937", state["numpy_keys"].numpy().astype(np.uint32), state["numpy_pos"],
                         state["numpy_has_gauss"], state["numpy_gauss"]))


def write_folder_atomically(folder: Path, write: Callable[[Path], None]) -> Path:
    """``write(tmp)`` fills a temporary folder beside ``folder``, which then replaces ``folder`` by a
    rename: readers see the old folder or the new one, never a half-written one."""
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=folder.parent, prefix=f".{folder.name}."))
    try:
        write(tmp)
        if folder.exists():
            shutil.rmtree(folder)
        os.replace(tmp, folder)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return folder


def save_checkpoint(run_dir: Path, step: int, model, state: dict[str, Any], keep: int = 2,
                    extra: Callable[[Path], None] | None = None) -> Path:
    """Write ``checkpoints/<step>`` via a temporary folder + rename; keep the newest ``keep``.
    ``extra(folder)`` may write more files (a replay buffer) before the rename."""
    def write(tmp: Path) -> None:
        model.save_pretrained(tmp / "model")
        torch.save(state, tmp / "state.pt")
        if extra is not None:
            extra(tmp)

    final = write_folder_atomically(run_dir / "checkpoints" / f"{step:08d}", write)
    for old in list_checkpoints(run_dir)[:-keep]:
        shutil.rmtree(old, ignore_errors=True)
    return final


def list_checkpoints(run_dir: Path) -> list[Path]:
    root = Path(run_dir) / "checkpoints"
    if not root.is_dir():
        return []
    return sorted(p for p in root.iterdir() if p.is_dir() and p.name.isdigit() and (p / "state.pt").is_file())


def latest_checkpoint(run_dir: Path) -> Path | None:
    ckpts = list_checkpoints(run_dir)
    return ckpts[-1] if ckpts else None


def load_state(ckpt: Path) -> dict[str, Any]:
    return torch.load(ckpt / "state.pt", map_location="cpu", weights_only=True)


def refuse_to_overwrite(run_dir: Path) -> None:
    """A fresh run must not write over another run's checkpoints."""
    if latest_checkpoint(run_dir) is not None:
        raise ValueError(f"{run_dir} already holds checkpoints: pass --resume true to continue "
                         f"or choose another --out")


def load_model_weights(model, ckpt: Path) -> None:
    """Load ``ckpt/model`` (written by ``save_pretrained``) into ``model``, strictly."""
    from safetensors.torch import load_file

    from moto_rl.models.pretrained import load_state_dict_strict

    load_state_dict_strict(model, load_file(str(ckpt / "model" / "model.safetensors")),
                           source=str(ckpt), skip_prefixes=model._skip_prefixes())


def average_model_checkpoints(ckpts: list[Path], out: Path) -> Path:
    """The uniform average of the models in ``ckpts`` (each ``<ckpt>/model``, one architecture),
    written to ``out`` as a ``save_pretrained`` folder: every floating-point tensor is the mean over
    the checkpoints (computed in float64, stored in its own dtype); every other tensor (counters,
    integer buffers) must be equal in all of them and is copied. Checkpoint weight averaging in the
    manner of SWA / "model soups": the mean of late iterates of one run, whose noise it averages
    away. Written atomically; returns ``out``."""
    from safetensors.torch import load_file, save_file

    if not ckpts:
        raise ValueError("average_model_checkpoints needs at least one checkpoint, got none")
    folders = [Path(c) / "model" for c in ckpts]
    for f in folders:
        if not (f / "model.safetensors").is_file():
            raise ValueError(f"{f}: no model.safetensors (expected a checkpoint folder written by save_checkpoint)")
    config = (folders[0] / "config.json").read_text()
    for f in folders[1:]:
        if (f / "config.json").read_text() != config:
            raise ValueError(f"{f}/config.json differs from {folders[0]}/config.json: only checkpoints of one "
                             f"model can be averaged")
    states = [load_file(str(f / "model.safetensors")) for f in folders]
    keys = set(states[0])
    for f, s in zip(folders[1:], states[1:]):
        if set(s) != keys:
            raise ValueError(f"{f}: its tensors differ from {folders[0]}'s "
                             f"(missing {sorted(keys - set(s))[:3]}, extra {sorted(set(s) - keys)[:3]})")
    mean: dict[str, torch.Tensor] = {}
    for k, t in states[0].items():
        if t.is_floating_point():
            mean[k] = (sum(s[k].double() for s in states) / len(states)).to(t.dtype)
        else:
            for f, s in zip(folders[1:], states[1:]):
                if not torch.equal(s[k], t):
                    raise ValueError(f"{f}: non-float tensor {k} differs from {folders[0]}'s; cannot average")
            mean[k] = t.clone()

    def write(tmp: Path) -> None:
        save_file(mean, str(tmp / "model.safetensors"))
        (tmp / "config.json").write_text(config)

    return write_folder_atomically(Path(out), write)
