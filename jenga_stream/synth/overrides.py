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
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from jenga_stream.config_file import ConfigError, apply_fields, load_mapping
from jenga_stream.synth.config import GeneratorConfig
from jenga_stream.synth.stacks import LAYOUTS

__all__ = ["ConfigError", "apply_overrides", "check", "load_overrides", "merge"]


def load_overrides(path: Path) -> dict[str, Any]:
    """A YAML (.yaml, .yml) or JSON (.json) file of overrides, as a mapping."""
    return load_mapping(path)


def apply_overrides(config: GeneratorConfig, overrides: Mapping[str, Any]) -> GeneratorConfig:
    """``config`` with ``overrides`` applied (see the module docstring), checked."""
    out = apply_fields(config, overrides)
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
