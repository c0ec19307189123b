"""One config system: dataclasses, YAML presets in ``configs/``, command-line overrides.

Every command has a dataclass config. Values come, in order of precedence, from

1. command-line flags (``--episodes 20``, ``--model.n_layer 4``; nested fields use dots),
2. a YAML preset (``--config collect`` finds ``configs/collect.yaml``; a path works too); without
   ``--config``, the command's own ``configs/<command>.yaml`` when it exists. A preset may start
   from another with ``base: <preset>`` and then list only what it changes (``configs/train/sil.yaml``
   is ``base: train`` plus the self-imitation keys),
3. the dataclass defaults.

Unknown keys are errors that name the key and list the allowed ones. Configs validate themselves in
``__post_init__``.
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import types
import typing
from pathlib import Path
from typing import Any, TypeVar, get_type_hints

import yaml

T = TypeVar("T")
CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"


def config_dir() -> Path:
    """``configs/`` next to the package (editable install) or the installed ``moto_rl.configs``."""
    if CONFIG_DIR.is_dir():
        return CONFIG_DIR
    import moto_rl.configs

    return Path(moto_rl.configs.__file__).resolve().parent


def find_preset(name: str) -> Path:
    p = Path(name)
    if p.suffix in (".yaml", ".yml") and p.is_file():
        return p
    candidate = config_dir() / f"{name}.yaml"
    if candidate.is_file():
        return candidate
    available = sorted(str(q.relative_to(config_dir()).with_suffix("")) for q in config_dir().rglob("*.yaml"))
    raise ValueError(f"config preset {name!r} not found; available presets: {available}")


def _field_types(cls: type) -> dict[str, Any]:
    return get_type_hints(cls)


def _strip_optional(tp: Any) -> Any:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return tp


def _is_dataclass_type(tp: Any) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def from_dict(cls: type[T], data: dict[str, Any], where: str = "") -> T:
    """Build ``cls`` from a nested dict; unknown keys raise ``ValueError`` naming them."""
    if not isinstance(data, dict):
        raise ValueError(f"config {where or cls.__name__} must be a mapping, got {type(data).__name__}")
    hints = _field_types(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = [k for k in data if k not in names]
    if unknown:
        raise ValueError(f"unknown config key(s) {[where + k for k in unknown]}; allowed: {names}")
    kwargs = {}
    for k, v in data.items():
        tp = _strip_optional(hints[k])
        if _is_dataclass_type(tp) and isinstance(v, dict):
            v = from_dict(tp, v, where=f"{where}{k}.")
        elif typing.get_origin(tp) is tuple and isinstance(v, list):
            v = tuple(v)
        kwargs[k] = _coerce(v, tp, where + k)
    return cls(**kwargs)


def _coerce(value: Any, tp: Any, name: str) -> Any:
    """Light coercion of YAML/CLI scalars to the declared type, with an error naming the field."""
    if value is None:
        return None
    if tp is str and not isinstance(value, str):
        return str(value)
    if tp is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if tp is float and isinstance(value, str):
        try:  # YAML 1.1 reads exponents without a dot ("1e-5") as strings
            number = float(value)
        except ValueError:
            number = math.nan
        if math.isfinite(number):  # "nan" / "inf" stay errors, as before this coercion
            return number
    if tp is int and isinstance(value, float) and value.is_integer():
        return int(value)
    if tp in (int, float, bool) and not isinstance(value, tp):
        raise ValueError(f"config field {name!r} must be {tp.__name__}, got {value!r}")
    return value


def to_dict(cfg: Any) -> dict[str, Any]:
    return dataclasses.asdict(cfg)


def _set_path(d: dict[str, Any], dotted: str, value: Any) -> None:
    keys = dotted.split(".")
    for k in keys[:-1]:
        d = d.setdefault(k, {})
        if not isinstance(d, dict):
            raise ValueError(f"cannot set {dotted!r}: {k!r} is not a section")
    d[keys[-1]] = value


def parse_value(text: str) -> Any:
    """Parse a command-line value the way YAML would (``4`` -> int, ``true`` -> bool, ``[1,2]``)."""
    return yaml.safe_load(text) if text != "" else ""


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """``["ppo.lmbda=1.0", "steps=5"]`` -> ``{"ppo.lmbda": 1.0, "steps": 5}`` for :func:`load_config`."""
    out: dict[str, Any] = {}
    for item in items:
        key, eq, value = item.partition("=")
        if not eq or not key:
            raise ValueError(f"a config override takes KEY=VALUE (dotted keys allowed), got {item!r}")
        out[key] = parse_value(value)
    return out


def read_preset(name: str, _seen: tuple[Path, ...] = ()) -> dict[str, Any]:
    """A preset's keys, on top of its ``base:`` preset's (followed recursively; a cycle is an error)."""
    path = find_preset(name).resolve()
    if path in _seen:
        chain = " -> ".join(str(p.name) for p in (*_seen, path))
        raise ValueError(f"config preset {name!r} is its own base: {chain}")
    loaded = yaml.safe_load(path.read_text()) or {}
    if not isinstance(loaded, dict):
        raise ValueError(f"config preset {str(path)!r} must be a mapping of keys, got {type(loaded).__name__}")
    base = loaded.pop("base", None)
    if base is None:
        return loaded
    if not isinstance(base, str):
        raise ValueError(f"'base' in config preset {str(path)!r} names another preset, got {base!r}")
    merged = read_preset(base, (*_seen, path))
    _deep_update(merged, loaded)
    return merged


def load_config(cls: type[T], preset: str | None = None, overrides: dict[str, Any] | None = None) -> T:
    """Defaults <- YAML preset (with its ``base:`` presets under it) <- overrides (dotted keys allowed)."""
    base = to_dict(cls())
    if preset:
        _deep_update(base, read_preset(preset))
    for k, v in (overrides or {}).items():
        _set_path(base, k, v)
    return from_dict(cls, base)


def _deep_update(dst: dict[str, Any], src: dict[str, Any]) -> None:
    for k, v in src.items():
        if isinstance(v, dict) and isinstance(dst.get(k), dict):
            _deep_update(dst[k], v)
        else:
            dst[k] = v


def _flat_fields(cls: type, prefix: str = "") -> list[tuple[str, Any, Any, str]]:
    """(dotted name, type, default, help) for every leaf field of a dataclass."""
    out = []
    hints = _field_types(cls)
    for f in dataclasses.fields(cls):
        tp = _strip_optional(hints[f.name])
        default = f.default if f.default is not dataclasses.MISSING else (
            f.default_factory() if f.default_factory is not dataclasses.MISSING else None)  # type: ignore[misc]
        if _is_dataclass_type(tp):
            out += _flat_fields(tp, prefix + f.name + ".")
        else:
            out.append((prefix + f.name, tp, default, f.metadata.get("help", "")))
    return out


def add_config_arguments(parser: argparse.ArgumentParser, cls: type,
                         positional: tuple[str, ...] = ()) -> None:
    """One ``--flag`` per config field (``snake_case`` or ``kebab-case``), plus ``--config PRESET``."""
    parser.add_argument("--config", default=None, help="YAML preset name in configs/ or a path")
    for name, tp, default, help_ in _flat_fields(cls):
        dest = "cfg__" + name.replace(".", "__")
        shown = f"{help_} (default: {default!r})" if help_ else f"default: {default!r}"
        if name in positional:
            parser.add_argument(dest, metavar=name.upper(), nargs="?", default=argparse.SUPPRESS, help=shown)
            continue
        flags = [f"--{name}"]
        if "_" in name:
            flags.append(f"--{name.replace('_', '-')}")
        parser.add_argument(*flags, dest=dest, default=argparse.SUPPRESS, metavar="V", help=shown)


def config_from_args(cls: type[T], args: argparse.Namespace, default_preset: str | None = None) -> T:
    """``default_preset`` (the command's own ``configs/<command>.yaml``) applies when no ``--config``
    is given."""
    overrides = {}
    for key, value in vars(args).items():
        if key.startswith("cfg__"):
            overrides[key[5:].replace("__", ".")] = parse_value(value) if isinstance(value, str) else value
    preset = getattr(args, "config", None)
    if not preset and default_preset and (config_dir() / f"{default_preset}.yaml").is_file():
        preset = default_preset
    cfg = load_config(cls, preset, overrides)
    if check := getattr(cfg, "check_flags", None):  # flags the config would ignore in this setting
        check(set(overrides))
    return cfg
