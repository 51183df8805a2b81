"""Ground-truth graspability of each brick: the paper's KD-tree / IoU rule (SPEC section 5).

For brick i (world frame, z up) take the axis-aligned box B_i of its posed
model-bbox corners, centre c_i, size s_i. For each direction d in
(+x, -x, +y, -y, +z, -z), shift B_i by s_i along d; the direction has a
neighbour when the shifted box overlaps (positive IoU) the box of another
brick near the shifted centre. The brick is graspable when at least 4
directions are missing, or exactly 3 with +z missing, one of +-x missing and
one of +-y missing. The floor and clutter are not neighbours.

Quirk kept on purpose (benchmark labels mean what the paper's mean): the
lower of two lone stacked bricks misses 5 directions and so is graspable.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from jenga_stream.geometry import transform_points

#: Direction order used in :attr:`Graspability.missing`.
DIRECTIONS = ("+x", "-x", "+y", "-y", "+z", "-z")
_UNIT = np.array(
    [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=np.float64
)

#: Overlap (metres, per axis) below which two boxes only touch: absorbs float noise.
TOUCH_TOL_M = 1e-6


@dataclass(frozen=True)
class Graspability:
    graspable: NDArray[np.bool_]  # (N,)
    missing: NDArray[np.bool_]  # (N, 6) True where that direction has no neighbour

    @property
    def n_missing(self) -> NDArray[np.int64]:
        return self.missing.sum(axis=1)


def aabbs(world_from_objs: np.ndarray, corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) world AABBs, each (N, 3), of the posed bbox corners (8, 3)."""
    pts = np.stack([transform_points(t, corners) for t in world_from_objs])
    return pts.min(axis=1), pts.max(axis=1)


def rule(missing: np.ndarray) -> np.ndarray:
    """The graspability decision from the (N, 6) missing-neighbour table."""
    m = np.asarray(missing, dtype=bool)
    count = m.sum(axis=1)
    three_ok = m[:, 4] & (m[:, 0] | m[:, 1]) & (m[:, 2] | m[:, 3])
    return (count >= 4) | ((count == 3) & three_ok)


def missing_neighbours(
    lo: np.ndarray, hi: np.ndarray, *, touch_tol: float = TOUCH_TOL_M
) -> np.ndarray:
    """The (N, 6) missing-neighbour table of N axis-aligned boxes ``(lo, hi)``.

    Direction d of box i has a neighbour when box i shifted by its own size
    along d overlaps another box by more than ``touch_tol`` on every axis.
    """
    n = len(lo)
    missing = np.ones((n, 6), dtype=bool)
    if n == 0:
        return missing
    centre, size = (lo + hi) / 2.0, hi - lo
    tree = cKDTree(centre)
    # any box overlapping a shifted box has its centre within this radius of it
    radius = float(np.linalg.norm(size, axis=1).max())
    for d, unit in enumerate(_UNIT):
        shift = size * unit
        s_lo, s_hi = lo + shift, hi + shift
        for i, near in enumerate(tree.query_ball_point(centre + shift, r=radius)):
            others = np.array([j for j in near if j != i], dtype=np.int64)
            if others.size == 0:
                continue
            overlap = np.minimum(s_hi[i], hi[others]) - np.maximum(s_lo[i], lo[others])
            if np.any(np.all(overlap > touch_tol, axis=1)):
                missing[i, d] = False
    return missing


def graspability(world_from_objs: np.ndarray, corners: np.ndarray) -> Graspability:
    """Apply the rule to N bricks given their ``world_from_obj`` (N, 4, 4)."""
    poses = np.asarray(world_from_objs, dtype=np.float64).reshape(-1, 4, 4)
    if len(poses) == 0:
        return Graspability(np.zeros(0, bool), np.zeros((0, 6), bool))
    missing = missing_neighbours(*aabbs(poses, corners))
    return Graspability(rule(missing), missing)
