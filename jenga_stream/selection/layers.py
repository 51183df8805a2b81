"""A pose moved along its viewing ray to its layer's height: the pose a pick is given.

A brick's pose from its surface codes is good to a couple of millimetres across the
viewing ray and to about 1% along it: the error of a pick's pose is mostly its distance
(on val, picks off by 14 mm along the ray on average, 1.7 mm across it at the median).
The bricks of one layer lie at one height along gravity, and the layer's well-seen
bricks give that height: the median height of the pose hypotheses at least
``min_visibility`` visible within ``window_m`` of the pose (taken twice: around the
pose's own height, then around that median). The pose is scaled along its ray until its
height is the layer's; its image position and rotation stay as they were.

Heights are ``up_cam . t`` (relative to the camera, larger = higher). A pose is left as
it is when its layer has no other well-seen pose, when its ray meets the layer at less
than asin(``MIN_RAY_SINE``) (there a move along the ray barely changes the height, and
the scale would blow up), or when the move would change its distance by more than
``MAX_SCALE`` (a pose that far off belongs to no layer).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]

#: the least |sin| of the angle between a pose's viewing ray and the horizontal
MIN_RAY_SINE = 0.3
#: the largest relative change of a pose's distance
MAX_SCALE = 0.15


def layer_heights(heights: np.ndarray, pool: np.ndarray, window_m: float) -> F64:
    """(N,) each pose's layer height: the median of the ``pool`` heights within
    ``window_m`` of its own (itself counted), then of those within ``window_m`` of that
    median; NaN where the second window holds fewer than two poses or the height is not
    finite."""
    h = np.asarray(heights, dtype=np.float64).reshape(-1)
    n = len(h)
    finite = np.isfinite(h)
    member = (np.asarray(pool, dtype=bool) & finite)[None, :] | np.eye(n, dtype=bool)
    member &= finite[:, None] & finite[None, :]
    centre = h
    out = np.full(n, np.nan)
    rows = np.arange(n)
    for _ in range(2):
        with np.errstate(invalid="ignore"):
            inside = member & (np.abs(h[None, :] - centre[:, None]) < window_m)
        count = inside.sum(axis=1)
        # each row's median over its members: sorted, the others pushed to the end
        ordered = np.sort(np.where(inside, h[None, :], np.inf), axis=1)
        lo, hi = np.maximum(count - 1, 0) // 2, np.maximum(count, 1) // 2
        with np.errstate(invalid="ignore"):
            median = (ordered[rows, lo] + ordered[rows, hi]) / 2.0
        centre = np.where(count > 0, median, h)
        out = np.where(count >= 2, centre, np.nan)
    return np.asarray(np.where(finite, out, np.nan), dtype=np.float64)


def to_layer(translations: np.ndarray, up_cam: np.ndarray, layer: np.ndarray) -> F64:
    """(N, 3) the translations scaled along their rays to the heights ``layer`` (NaN: left
    as they are), each within the module's gates."""
    t = np.asarray(translations, dtype=np.float64).reshape(-1, 3)
    up = np.asarray(up_cam, dtype=np.float64)
    h = t @ up
    dist = np.linalg.norm(t, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.asarray(layer, dtype=np.float64) / h
        steep = np.abs(h) >= MIN_RAY_SINE * dist
    move = np.isfinite(scale) & steep & (np.abs(scale - 1.0) <= MAX_SCALE)
    out = t.copy()
    out[move] *= scale[move, None]
    return out
