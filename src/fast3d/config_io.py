"""Config dataclasses <-> plain dicts (for the YAML / JSON saved beside every run).

Every stage's config is a frozen dataclass (CONVENTIONS.md, rule 4). :func:`config_to_dict` turns
one (nested dataclasses included) into plain dicts and lists, ready for ``yaml.safe_dump``;
:func:`config_from_dict` builds it back from a (possibly partial) dict, checking every value
against the field's type annotation and rejecting unknown keys with a one-line
:class:`~fast3d.errors.ConfigError` that names the key path.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from typing import Literal

from .errors import ConfigError


def config_to_dict(cfg) -> dict:
    """A plain dict (lists for tuples) of a config dataclass."""
    def conv(v):
        if dataclasses.is_dataclass(v):
            return {f.name: conv(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, (tuple, list)):
            return [conv(x) for x in v]
        return v
    return conv(cfg)


def _coerce(tp, v, where: str):
    """``v`` checked against (and converted to) the annotation ``tp``."""
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        return config_from_dict(tp, v, where)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return None if v is None else _coerce(args[0], v, where)
    if origin is tuple:
        if not isinstance(v, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {v!r}")
        args = typing.get_args(tp)
        inner = args[0] if len(args) == 2 and args[1] is Ellipsis else None
        return tuple(_coerce(inner or args[i], x, f"{where}[{i}]") for i, x in enumerate(v))
    if origin is Literal:
        if v not in typing.get_args(tp):
            raise ConfigError(f"{where}: {v!r} is not one of {typing.get_args(tp)}")
        return v
    if tp is float and isinstance(v, (int, float)) and not isinstance(v, bool):
        return float(v)
    if tp in (int, bool, str) and not isinstance(v, tp):
        raise ConfigError(f"{where}: expected {tp.__name__}, got {v!r}")
    return v


def config_from_dict(cls, d: dict, where: str = "config"):
    """Build config dataclass ``cls`` from a (possibly partial) dict; unknown keys are errors."""
    if not isinstance(d, dict):
        raise ConfigError(f"{where}: expected a mapping for {cls.__name__}, got {type(d).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(d) - names
    if unknown:
        raise ConfigError(f"{where}: unknown {cls.__name__} keys {sorted(unknown)}")
    return cls(**{k: _coerce(hints[k], v, f"{where}.{k}") for k, v in d.items()})


def merge_dicts(base: dict, over: dict) -> dict:
    """``base`` with ``over``'s keys replaced, recursively for nested mappings."""
    out = dict(base)
    for k, v in over.items():
        out[k] = merge_dicts(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def load_preset_file(path, cls, presets: dict, default: str):
    """Config ``cls`` from a YAML file whose keys override the preset named by its ``preset`` key
    (``default`` when absent): a partial file changes only what it names."""
    from pathlib import Path

    import yaml
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: neither a preset ({sorted(presets)}) nor a config file")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({str(exc).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at top level")
    data = dict(data)
    data.pop("schema_version", None)
    preset = data.get("preset", default)
    if "preset" not in {f.name for f in dataclasses.fields(cls)}:
        data.pop("preset", None)
    if preset not in presets:
        raise ConfigError(f"{path}: unknown preset {preset!r}; known: {sorted(presets)}")
    return config_from_dict(cls, merge_dicts(config_to_dict(presets[preset]), data), str(path))
