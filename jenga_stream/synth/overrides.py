"""Describe a cell: overrides of the generator's config tree, from a preset or a file.

An override is a nested mapping that mirrors :class:`~jenga_stream.synth.config.GeneratorConfig`
(``stack``, ``camera``, ``imu``, ``scene``, ``sensor``), e.g. in YAML::

    camera:
      distance_range_m: [1.2, 2.5]
      elevation_range_deg: [20, 60]
    scene:
      ambient_range: [0.05, 0.2]

Every key must name a field (an unknown key is refused with its dotted name and the
fields that exist), every value must fit the field's type (a range is two numbers, low
first; a probability lies in [0, 1]), and the result is checked as a whole (the layout
weights match the layouts, the principal point lies in the image). The overrides a
split was made with are recorded with it (``generation_config.json``), and the same
overrides and seed write the same split.
"""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from jenga_stream.synth.config import GeneratorConfig
from jenga_stream.synth.stacks import LAYOUTS


class ConfigError(ValueError):
    """An override that names no field, or a value the field cannot take."""


def load_overrides(path: Path) -> dict[str, Any]:
    """A YAML (.yaml, .yml) or JSON (.json) file of overrides, as a mapping."""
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
        raise ConfigError(f"{path}: the top level must be a mapping of config sections")
    return data


def apply_overrides(config: GeneratorConfig, overrides: Mapping[str, Any]) -> GeneratorConfig:
    """``config`` with ``overrides`` applied (see the module docstring), checked."""
    out = _apply(config, overrides, "")
    check(out)
    return out


def merge(base: Mapping[str, Any], extra: Mapping[str, Any]) -> dict[str, Any]:
    """Two override trees as one; ``extra`` wins where both set a field."""
    out = dict(base)
    for key, value in extra.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = merge(out[key], value)
        else:
            out[key] = value
    return out


def _apply(node: Any, overrides: Mapping[str, Any], where: str) -> Any:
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
            changes[key] = _apply(current, value, dotted)
        else:
            changes[key] = _coerce(value, hints[key], dotted)
    return dataclasses.replace(node, **changes)


def _coerce(value: Any, hint: Any, key: str) -> Any:
    """``value`` as the field's type (int, float, bool, str, tuples of them)."""
    origin = typing.get_origin(hint)
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{key}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            items = tuple(_coerce(v, args[0], f"{key}[{i}]") for i, v in enumerate(value))
            if not items:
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


def check(config: GeneratorConfig) -> None:
    """The whole tree's own rules; ConfigError naming the first field that breaks one."""
    for section in dataclasses.fields(config):
        node = getattr(config, section.name)
        for f in dataclasses.fields(node):
            key, value = f"{section.name}.{f.name}", getattr(node, f.name)
            if f.name.startswith("p_") and not 0.0 <= value <= 1.0:
                raise ConfigError(f"{key}: a probability must lie in [0, 1], got {value}")
            if f.name.endswith("_range") or f.name.endswith(("_range_m", "_range_deg")):
                lo, hi = value
                if lo > hi:
                    raise ConfigError(f"{key}: the low end comes first, got {list(value)}")
                if lo < 0 and not f.name.startswith("roll"):
                    raise ConfigError(f"{key}: must not be negative, got {list(value)}")
            signed = f.name.startswith("cam_t")  # an extrinsic offset has a sign
            scalar = isinstance(value, float) and f.name.endswith(("_std", "_m", "_rad"))
            if scalar and not signed and value < 0:
                raise ConfigError(f"{key}: must not be negative, got {value}")
    s, c, sc = config.stack, config.camera, config.scene
    unknown = [name for name in s.layouts if name not in LAYOUTS]
    if unknown:
        raise ConfigError(f"stack.layouts: unknown layout {unknown[0]!r}; choose from {LAYOUTS}")
    if len(s.layout_weights) != len(s.layouts) or min(s.layout_weights) < 0:
        raise ConfigError("stack.layout_weights: one non-negative weight per layout")
    if sum(s.layout_weights) <= 0:
        raise ConfigError("stack.layout_weights: at least one weight must be positive")
    if s.bricks_range[0] < 1 or s.layers_range[0] < 1 or s.max_stacks < 1:
        raise ConfigError("stack: bricks_range, layers_range and max_stacks start at 1")
    if s.units_range[0] < 1:
        raise ConfigError("stack.units_range: at least one unit along each side")
    if c.width < 16 or c.height < 16 or c.fx <= 0 or c.fy <= 0:
        raise ConfigError("camera: width and height at least 16 px, fx and fy positive")
    if not (0 < c.cx < c.width and 0 < c.cy < c.height):
        raise ConfigError(
            f"camera.cx, camera.cy: the principal point lies outside the image "
            f"({c.cx}, {c.cy} in {c.width}x{c.height})"
        )
    if c.elevation_range_deg[1] > 90:
        raise ConfigError("camera.elevation_range_deg: at most 90 (the upper hemisphere)")
    if c.views_per_scene < 1:
        raise ConfigError("camera.views_per_scene: at least 1")
    q = config.sensor.jpeg_quality_range
    if not (q[0] >= 1 and q[1] <= 100):
        raise ConfigError(f"sensor.jpeg_quality_range: within 1..100, got {list(q)}")
    if config.sensor.exposure_range[0] <= 0:
        raise ConfigError("sensor.exposure_range: a gain above 0")
    if sc.n_lights_range[0] < 1 or sc.brick_materials < 1:
        raise ConfigError("scene: n_lights_range and brick_materials start at 1")
