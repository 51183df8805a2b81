"""Amodal silhouettes at estimated poses and the visibility ratio (SPEC section 6, step 3).

r = |visible mask predicted by the pose network| / |amodal silhouette of the
model at the estimated pose|. The silhouette is an exact pixel-centre raster
of the projected mesh (:mod:`jenga_stream.render.raster`, no GL) on a canvas
three image sizes wide, so the part outside the image is counted: a brick cut
by the image border is partly unseen, exactly as the BOP ``visib_fract``
counts it. Both counts use the same pixel-centre rule.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from jenga_stream.objects import ObjectModel
from jenga_stream.render.raster import Silhouette, convex_silhouette_counts, silhouette

F64 = NDArray[np.float64]


def amodal_silhouette(
    model: ObjectModel, cam_from_obj: np.ndarray, camera_matrix: np.ndarray, width: int, height: int
) -> Silhouette | None:
    """The silhouette, or None when the pose puts part of the object behind the camera."""
    try:
        return silhouette(
            model.vertices,
            None if model.is_convex else np.asarray(model.mesh.faces),
            cam_from_obj,
            camera_matrix,
            width,
            height,
            convex=model.is_convex,
        )
    except ValueError:
        return None


def amodal_counts(
    model: ObjectModel,
    cam_from_objs: np.ndarray,
    camera_matrix: np.ndarray,
    width: int,
    height: int,
) -> F64:
    """Amodal pixel count per pose (N,), NaN where the pose is not in front of the camera."""
    if model.is_convex:  # the counts alone, all poses in one pass: per-row intervals, no mask
        return convex_silhouette_counts(
            model.vertices,
            np.asarray(cam_from_objs).reshape(-1, 4, 4),
            camera_matrix,
            width,
            height,
        )
    out = np.full(len(cam_from_objs), np.nan)
    for i, t in enumerate(cam_from_objs):
        if not np.all(np.isfinite(t)):
            continue
        s = amodal_silhouette(model, t, camera_matrix, width, height)
        if s is not None:
            out[i] = s.count
    return out


def visibility_ratios(visible_counts: np.ndarray, amodal: np.ndarray) -> F64:
    """visible / amodal, clipped to [0, 1]; NaN where the amodal count is unknown or 0.

    The clip absorbs a predicted mask a little larger than the silhouette of a
    slightly wrong pose (the ratio means "fraction seen", never above 1).
    """
    v = np.asarray(visible_counts, dtype=np.float64)
    a = np.asarray(amodal, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(a > 0, v / a, np.nan)
    return np.clip(r, 0.0, 1.0)
