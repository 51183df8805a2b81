"""Small statistics shared by the model-selection rules."""

from __future__ import annotations

import math


def wilson_lower_bound(p: float, n: int, z: float = 1.96) -> float:
    """Wilson score lower bound of a success rate ``p`` seen over ``n`` trials (z 1.96:
    two-sided 95%). A rule that asks for a rate on val asks it of this bound, so that a
    value just over the line on val does not fall under it on a fresh split. 0 for n 0."""
    if n <= 0:
        return 0.0
    centre = p + z * z / (2 * n)
    spread = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return (centre - spread) / (1 + z * z / n)
