"""Symmetry-aware targets: of the symmetric equivalents R @ S of a GT rotation, train on
the one closest to the identity (so the four poses of a brick share one code image)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]


def canonical_rotation(rotation: F64, symmetries: F64) -> tuple[F64, int]:
    """(R @ S*, index of S*) with S* = argmax trace(R @ S), i.e. the smallest rotation angle.

    Ties (two equivalents equally close to the identity) are broken by the matrix
    entries, not by the symmetry's index, so every equivalent of R gives the same result.
    """
    rs = np.einsum("ij,sjk->sik", rotation, symmetries[:, :3, :3])
    traces = np.trace(rs, axis1=1, axis2=2)
    tied = np.flatnonzero(traces >= traces.max() - 1e-9)
    flat = np.round(rs[tied].reshape(len(tied), -1), 9)
    best = int(tied[np.lexsort(flat.T[::-1])[-1]])
    return rs[best], best


def canonical_pose(cam_from_obj: F64, symmetries: F64) -> F64:
    """Canonical equivalent of a 4x4 pose: T @ S* (S* may carry a translation)."""
    _, k = canonical_rotation(cam_from_obj[:3, :3], symmetries)
    return cam_from_obj @ symmetries[k]
