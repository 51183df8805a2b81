"""Named descriptions of a cell, as overrides of the generator's defaults (synth/overrides.py).

- ``default``: the benchmark's own scenes (``GeneratorConfig()``).
- ``paper``: scenes as hard as the paper's (docs/dataset.md, "The paper preset"):
  pallets of 3 x 3 brick units, 5-8 layers, partly emptied top layers, cameras on a
  sphere around the stack. Its values were calibrated by measurement, so that the random
  baseline and the all-poses row read as the paper's (0.15-0.22); docs/benchmark.md has
  the figures and the commands.
"""

from __future__ import annotations

from typing import Any

PRESETS: dict[str, dict[str, Any]] = {
    "default": {},
    "paper": {
        "stack": {
            "layouts": ["units"],
            "layout_weights": [1.0],
            "units_range": [1, 2],  # 3x3, 3x6 or 6x6 bricks a layer
            "layers_range": [5, 8],
            "bricks_range": [45, 300],
            "max_stacks": 1,
            "p_partial_top": 0.9,  # pallets being picked: the top layer partly emptied
            "p_missing": 0.6,
            "p_across": 0.1,
            "p_pallet": 0.7,
        },
        "camera": {
            "distance_range_m": [1.2, 2.5],
            "elevation_range_deg": [25.0, 60.0],
            "roll_range_deg": [-20.0, 20.0],
        },
    },
}


def preset(name: str) -> dict[str, Any]:
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose from {', '.join(PRESETS)}")
    return PRESETS[name]
