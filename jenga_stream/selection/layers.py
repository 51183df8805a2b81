"""A pose put on its layer: moved along its viewing ray to the layer's height and turned
to lie flat. The pose a pick is given.

A brick's pose from its surface codes is good to a couple of millimetres across the
viewing ray and to about 1% along it: the error of a pick's pose is mostly its distance
(on val, picks off by 14 mm along the ray on average, 1.7 mm across it at the median).
The bricks of one layer lie at one height along gravity, and the layer's well-seen
bricks give that height: the median height of the pose hypotheses at least
``min_visibility`` visible within ``window_m`` of the pose (taken twice: around the
pose's own height, then around that median). The pose is scaled along its ray until its
height is the layer's; its image position stays as it was. Its rotation is turned to lie
flat (:func:`lie_flat`) when it is tilted by less than a limit.

Heights are ``up_cam . t`` (relative to the camera, larger = higher). A pose's own
height always counts in its layer (so a poorly seen pose beside one well-seen pose moves
halfway to it). A pose is left as it is when its layer has no other well-seen pose,
when its ray meets the layer at less than asin(``MIN_RAY_SINE``) (there a move along the
ray barely changes the height, and the scale would blow up), or when the move would
change its distance by more than ``MAX_SCALE`` (a pose that far off belongs to no layer).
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


def to_layer(translations: np.ndarray, heights: np.ndarray, layer: np.ndarray) -> F64:
    """(N, 3) the translations scaled along their rays from their ``heights`` (``up_cam .
    t`` with a unit ``up_cam``, the values the layers were found in) to the heights
    ``layer`` (NaN: left as they are), each within the module's gates."""
    t = np.asarray(translations, dtype=np.float64).reshape(-1, 3)
    h = np.asarray(heights, dtype=np.float64).reshape(-1)
    dist = np.linalg.norm(t, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.asarray(layer, dtype=np.float64) / h
        steep = np.abs(h) >= MIN_RAY_SINE * dist
    move = np.isfinite(scale) & steep & (np.abs(scale - 1.0) <= MAX_SCALE)
    out = t.copy()
    out[move] *= scale[move, None]
    return out


def lie_flat(rotations: np.ndarray, up_cam: np.ndarray, max_tilt_rad: float) -> F64:
    """(N, 3, 3) the rotations turned, by the least rotation, so that the box axis nearest
    to gravity lies along it, where that axis is less than ``max_tilt_rad`` off: a brick
    in a stack lies flat on its layer, and a pose tilted by a few degrees is a flat
    brick's rotation error (on val 2.6 degrees at the median, 7 at the 90th percentile,
    for picks on bricks whose true tilt is under 1 degree). Its yaw about gravity stays."""
    r = np.asarray(rotations, dtype=np.float64).reshape(-1, 3, 3)
    up = np.asarray(up_cam, dtype=np.float64)
    up = up / np.linalg.norm(up)
    out = r.copy()
    along = np.einsum("nia,i->na", r, up)  # each box axis (a column) along gravity
    finite = np.isfinite(along).all(axis=1)
    a = np.argmax(np.abs(np.where(finite[:, None], along, 0.0)), axis=1)
    idx = np.arange(len(r))
    cos = np.abs(along[idx, a])
    axis = r[idx, :, a] * np.sign(along[idx, a])[:, None]  # the box axis, pointed up
    k = np.cross(axis, up)
    sin = np.linalg.norm(k, axis=1)
    turn = finite & (sin > 1e-12) & (np.arctan2(sin, cos) < max_tilt_rad)
    if not turn.any():
        return out
    k = k[turn] / sin[turn, None]
    s, c = sin[turn], cos[turn]
    cross = np.zeros((len(k), 3, 3))  # [k]x
    cross[:, 0, 1], cross[:, 0, 2], cross[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    cross -= cross.transpose(0, 2, 1)
    rodrigues = np.eye(3) + s[:, None, None] * cross + (1 - c)[:, None, None] * (cross @ cross)
    out[turn] = rodrigues @ r[turn]
    return out
