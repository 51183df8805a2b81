"""The selection a command runs: the default, a named one, or a file.

``--selection`` takes a name of :data:`NAMED` or a YAML / JSON file of
:class:`SelectionConfig` fields, e.g.::

    steps: [vision, structural]
    eps_vis: 0.9
    eps_vis_fallback: [0.8]

A ``best.json`` written by ``jenga-stream sweep`` is read as it is (its ``config``
key). Unknown fields and bad values are refused with the field named. A field a file
leaves out takes the default's value: ``tier_m: 0`` ranks the survivors by height alone.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict
from pathlib import Path
from typing import Any

from jenga_stream.config_file import ConfigError, apply_fields, load_mapping, named_or_file
from jenga_stream.selection.select import SelectionConfig

#: Selections chosen by ``jenga-stream sweep`` for a generator preset, as fields that
#: differ from the default. Each was chosen on that preset's val split (docs/benchmark.md).
NAMED: dict[str, dict[str, Any]] = {
    "default": {},
    # `generate --preset paper`: the sweep's choice on that preset's 500-image val split
    # (`generate --out data/paper --split val --images 500 --seed 0 --preset paper`): mAP
    # 0.836 at coverage 0.990, where the default reads 0.824 at 0.952 (95% lower bound
    # 0.930, too few images); paired difference +0.011 (-0.003..+0.027). Its top tier:
    # `sweep --ranking-only` there (AVX-512 BF16, OpenVINO int8): 0.833 against 0.820 by
    # height, paired +0.013 (+0.001..+0.027); and its isolation gap, the same command:
    # 0.852 against 0.833 without the rule, paired +0.019 (+0.005..+0.035)
    "paper": {
        "min_inliers": 100,
        "max_contradicted": 1.0,
        "max_unexplained": 1.0,
        "eps_vis_fallback": [0.8, 0.7, 0.6, 0.5],
        "tier_m": 0.05,
        "tier_key": "detector",
        "isolation_m": 0.02,
    },
}


def selection_from(fields: Mapping[str, Any], where: str = "the selection") -> SelectionConfig:
    """The default config with ``fields`` set, checked; ConfigError naming what is wrong."""
    try:
        cfg = apply_fields(SelectionConfig(), fields)
    except ValueError as exc:  # a ConfigError, or one of SelectionConfig's own rules
        raise ConfigError(f"{where}: {exc}") from None
    thresholds = {"eps_vis": cfg.eps_vis}
    thresholds |= {f"eps_vis_fallback[{i}]": e for i, e in enumerate(cfg.eps_vis_fallback)}
    for name, value in thresholds.items():
        if not 0.0 <= value <= 1.0:
            raise ConfigError(f"{where}: {name} is a visibility ratio in [0, 1], got {value}")
    return cfg


def load_selection(spec: str | Path) -> SelectionConfig:
    """A name of :data:`NAMED`, or a path to a YAML / JSON file (a sweep's best.json too)."""
    path = named_or_file(spec, NAMED, "selection")
    if path is None:
        return selection_from(NAMED[str(spec)], f"selection {spec!r}")
    data = load_mapping(path)
    if isinstance(data.get("config"), Mapping):  # a sweep's best.json
        data = dict(data["config"])
    return selection_from(data, str(path))


def selection_fields(cfg: SelectionConfig) -> dict[str, Any]:
    """The fields of ``cfg`` as plain JSON values (what a file would hold)."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(cfg).items()}
