"""``save_pretrained`` / ``from_pretrained`` for every moto_rl model.

A checkpoint folder holds ``config.json`` (the model's dataclass config) and ``model.safetensors``
(its state dict). Nothing is ever unpickled.
"""
from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any, ClassVar, TypeVar

import torch
from torch import nn

from moto_rl.errors import InputError
from moto_rl.utils.io import atomic_save_safetensors, atomic_write_text

CONFIG_NAME = "config.json"
WEIGHTS_NAME = "model.safetensors"

T = TypeVar("T", bound="PretrainedMixin")


def config_to_dict(config: Any) -> dict[str, Any]:
    return dataclasses.asdict(config)


def config_from_dict(cls: type, data: dict[str, Any]) -> Any:
    """Build a (possibly nested) dataclass from a dict, rejecting unknown keys by name."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise InputError(f"unknown {cls.__name__} fields {unknown}; allowed: {sorted(fields)}")
    kwargs = {}
    for name, value in data.items():
        ftype = fields[name].type
        sub = _dataclass_type(ftype)
        if sub is not None and isinstance(value, dict):
            value = config_from_dict(sub, value)
        elif isinstance(value, list) and isinstance(fields[name].default, tuple):
            value = tuple(value)
        kwargs[name] = value
    return cls(**kwargs)


def _dataclass_type(ftype: Any) -> type | None:
    if isinstance(ftype, type) and dataclasses.is_dataclass(ftype):
        return ftype
    return None


class PretrainedMixin:
    """Mixin for ``nn.Module`` models with a dataclass ``config`` attribute.

    Subclasses set ``config_class`` and take the config as the only required constructor argument.
    """

    config_class: ClassVar[type]
    config: Any

    def save_pretrained(self, directory: str | os.PathLike, dtype: torch.dtype | None = None) -> Path:
        """``dtype`` (e.g. ``torch.float16``) stores floating tensors at that precision; loading
        casts them back to the model's dtype."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        assert isinstance(self, nn.Module)
        state = {k: (v.to(dtype) if dtype is not None and v.is_floating_point() else v)
                 for k, v in self.state_dict().items() if not k.startswith(self._skip_prefixes())}
        atomic_save_safetensors(state, directory / WEIGHTS_NAME,
                                metadata={"format": "pt", "model": type(self).__name__})
        atomic_write_text(directory / CONFIG_NAME,
                          json.dumps({"model_type": type(self).__name__, **config_to_dict(self.config)},
                                     indent=2, sort_keys=True))
        return directory

    def param_groups(self, weight_decay: float) -> list[dict[str, Any]]:
        """AdamW groups: decay on trainable tensors with ndim >= 2, none on biases / norms."""
        assert isinstance(self, nn.Module)
        params = [p for p in self.parameters() if p.requires_grad]
        return [{"params": [p for p in params if p.ndim >= 2], "weight_decay": weight_decay},
                {"params": [p for p in params if p.ndim < 2], "weight_decay": 0.0}]

    @classmethod
    def _skip_prefixes(cls) -> tuple[str, ...]:
        """State-dict prefixes not saved (frozen encoders that are rebuilt from their own source)."""
        return ()

    @classmethod
    def from_pretrained(cls: type[T], directory: str | os.PathLike, device: str | torch.device = "cpu",
                        **config_overrides: Any) -> T:
        from safetensors.torch import load_file

        directory = Path(directory)
        cfg_path, w_path = directory / CONFIG_NAME, directory / WEIGHTS_NAME
        for p in (cfg_path, w_path):
            if not p.is_file():
                raise FileNotFoundError(f"{p} not found: a moto_rl checkpoint folder holds "
                                        f"{CONFIG_NAME} and {WEIGHTS_NAME}")
        data = json.loads(cfg_path.read_text())
        model_type = data.pop("model_type", cls.__name__)
        if model_type != cls.__name__:
            raise InputError(f"{directory} holds a {model_type}, not a {cls.__name__}")
        data.update(config_overrides)
        config = config_from_dict(cls.config_class, data)
        model = cls(config)  # type: ignore[call-arg]
        state = load_file(str(w_path))
        load_state_dict_strict(model, state, source=str(w_path), skip_prefixes=cls._skip_prefixes())
        model.to(device)
        model.eval()
        return model


def load_state_dict_strict(model: nn.Module, state: dict[str, torch.Tensor], source: str,
                           skip_prefixes: tuple[str, ...] = ()) -> None:
    """Load ``state`` into ``model``; name every missing or unexpected key and every shape mismatch."""
    own = {k: v for k, v in model.state_dict().items() if not k.startswith(skip_prefixes)}
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    bad_shapes = [f"{k}: checkpoint {tuple(state[k].shape)} vs config {tuple(own[k].shape)}"
                  for k in sorted(set(own) & set(state)) if tuple(own[k].shape) != tuple(state[k].shape)]
    problems = []
    if missing:
        problems.append(f"missing keys {missing}")
    if unexpected:
        problems.append(f"unexpected keys {unexpected}")
    if bad_shapes:
        problems.append("shapes that disagree with the config: " + "; ".join(bad_shapes))
    if problems:
        raise InputError(f"checkpoint {source} does not match its config: " + " | ".join(problems))
    model.load_state_dict(state, strict=False)


def read_official_folder(directory: str | os.PathLike) -> tuple[dict[str, Any], dict[str, torch.Tensor], Path]:
    """An official Moto folder -> (parsed ``config.yaml``, state dict, weights path).

    The weights are read with ``torch.load(weights_only=True)``: tensors only, nothing unpickled.
    """
    import yaml

    directory = Path(directory)
    cfg_path, w_path = directory / "config.yaml", directory / "pytorch_model.bin"
    for p in (cfg_path, w_path):
        if not p.is_file():
            raise FileNotFoundError(f"{p} not found: an official Moto checkpoint folder holds "
                                    f"config.yaml and pytorch_model.bin")
    raw = yaml.safe_load(cfg_path.read_text())
    if not isinstance(raw, dict):
        raise InputError(f"{cfg_path} is not a yaml mapping")
    return raw, torch.load(w_path, map_location="cpu", weights_only=True), w_path
