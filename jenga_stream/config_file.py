"""Config files: YAML or JSON mappings applied onto the typed frozen config dataclasses.

Used for the generator's config tree (:mod:`jenga_stream.synth.overrides`) and the
selection (:mod:`jenga_stream.selection.files`). Every key must name a field (an
unknown key is refused with its dotted name and the fields that exist) and every value
must fit the field's type; each config then checks its own rules.
"""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any


class ConfigError(ValueError):
    """An override that names no field, or a value the field cannot take."""


def load_mapping(path: Path) -> dict[str, Any]:
    """A YAML (.yaml, .yml) or JSON (.json) file whose top level is a mapping."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: no such config file")
    text = path.read_text()
    try:
        if path.suffix.lower() in (".yaml", ".yml"):
            import yaml

            data = yaml.safe_load(text)
        elif path.suffix.lower() == ".json":
            data = json.loads(text)
        else:
            raise ConfigError(f"{path}: a config file is .yaml, .yml or .json")
    except (ValueError, ImportError) as exc:  # json and yaml errors are ValueErrors
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(f"{path}: not readable as {path.suffix[1:]}: {exc}") from None
    except Exception as exc:  # yaml.YAMLError is no ValueError
        raise ConfigError(f"{path}: not readable as {path.suffix[1:]}: {exc}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: the top level must be a mapping of config fields")
    return data


def named_or_file(spec: str | Path, names: Iterable[str], kind: str) -> Path | None:
    """None when ``spec`` is one of ``names``, else the config file it names; ConfigError
    for a bare word that is neither (``kind`` names what was asked for)."""
    names = list(names)
    if str(spec) in names:
        return None
    path = Path(spec)
    if not path.exists() and path.suffix == "":
        raise ConfigError(
            f"unknown {kind} {str(spec)!r}: name one of {', '.join(names)} or give a "
            ".yaml / .json file"
        )
    return path


def apply_fields(node: Any, overrides: Mapping[str, Any], where: str = "") -> Any:
    """``node`` (a dataclass, nested ones recursed into) with ``overrides`` set, each value
    coerced to its field's type; ConfigError naming the dotted key otherwise."""
    if not isinstance(overrides, Mapping):
        raise ConfigError(f"{where or 'the config'}: expected a mapping of fields")
    hints = typing.get_type_hints(type(node))
    names = [f.name for f in dataclasses.fields(node)]
    changes = {}
    for key, value in overrides.items():
        dotted = f"{where}.{key}" if where else str(key)
        if key not in names:
            raise ConfigError(
                f"unknown config key {dotted!r}; {where or 'the top level'} has: {', '.join(names)}"
            )
        current = getattr(node, key)
        if dataclasses.is_dataclass(current):
            changes[key] = apply_fields(current, value, dotted)
        else:
            changes[key] = _coerce(value, hints[key], dotted, allow_empty=current == ())
    return dataclasses.replace(node, **changes)


def _coerce(value: Any, hint: Any, key: str, *, allow_empty: bool = False) -> Any:
    """``value`` as the field's type (int, float, bool, str, tuples of them); a
    variable-length tuple may be empty only where the field's default is."""
    origin = typing.get_origin(hint)
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{key}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            items = tuple(_coerce(v, args[0], f"{key}[{i}]") for i, v in enumerate(value))
            if not items and not allow_empty:
                raise ConfigError(f"{key}: must not be empty")
            return items
        if len(value) != len(args):
            raise ConfigError(f"{key}: expected {len(args)} values, got {len(value)}")
        pairs = enumerate(zip(value, args, strict=True))
        return tuple(_coerce(v, a, f"{key}[{i}]") for i, (v, a) in pairs)
    if origin in (typing.Union, types.UnionType):
        raise ConfigError(f"{key}: this field cannot be overridden")  # none today
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}: expected a whole number, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{key}: expected a number, got {value!r}")
        if value != value or value in (float("inf"), float("-inf")):
            raise ConfigError(f"{key}: expected a finite number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {value!r}")
        return value
    raise ConfigError(f"{key}: a field of type {hint} cannot be overridden")
