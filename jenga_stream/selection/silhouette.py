"""Amodal silhouettes at estimated poses and the visibility ratio (SPEC section 6, step 3).

r = |visible mask predicted by the pose network| / |amodal silhouette of the
model at the estimated pose|. The silhouette is an exact pixel-centre raster
of the projected mesh (:mod:`jenga_stream.render.raster`, no GL) on a canvas
three image sizes wide, so the part outside the image is counted: a brick cut
by the image border is partly unseen, exactly as the BOP ``visib_fract``
counts it. Both counts use the same pixel-centre rule.

A pose is contradicted where its silhouette lies on another brick's predicted
visible mask although that brick's pose is farther from the camera: had the
pose been right, it would hide the other brick there. On val, a pose with a
fifth or more of its silhouette contradicted is usually a wrong one placed in
front of the stack (docs/benchmark.md), and the highest such outlier is what a
pure height ranking picks. And a pose fits its own mask badly when much of the
mask lies outside its silhouette ("unexplained"): rotated or shifted off the brick
the network segmented.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from jenga_stream.objects import ObjectModel
from jenga_stream.pose.masks import RoiMasks
from jenga_stream.render.raster import (
    Silhouette,
    convex_silhouette_rows_batch,
    rows_counts,
    rows_in_image,
    rows_window,
    silhouette,
)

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


Rows = tuple[NDArray[np.bool_], NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]


def silhouette_rows(
    model: ObjectModel,
    cam_from_objs: np.ndarray,
    camera_matrix: np.ndarray,
    width: int,
    height: int,
) -> Rows | None:
    """All poses' silhouette rows in one pass (``convex_silhouette_rows_batch``), to share
    between :func:`amodal_counts` and :func:`mask_disagreement`; None for a non-convex
    model (they raster each pose themselves)."""
    if not model.is_convex:
        return None
    t = np.asarray(cam_from_objs, np.float64).reshape(-1, 4, 4)
    finite = np.asarray(np.isfinite(t).all(axis=(1, 2)), dtype=bool)
    valid, y0, first, last = convex_silhouette_rows_batch(
        model.vertices, np.where(finite[:, None, None], t, np.eye(4)), camera_matrix, width, height
    )
    return valid & finite, y0, first, last


def amodal_counts(
    model: ObjectModel,
    cam_from_objs: np.ndarray,
    camera_matrix: np.ndarray,
    width: int,
    height: int,
    *,
    rows: Rows | None = None,
) -> F64:
    """Amodal pixel count per pose (N,), NaN where the pose is not in front of the camera.
    ``rows``: :func:`silhouette_rows` of the same poses, if already made."""
    if model.is_convex:  # the counts alone, all poses in one pass: per-row intervals, no mask
        made = (
            rows
            if rows is not None
            else silhouette_rows(model, cam_from_objs, camera_matrix, width, height)
        )
        assert made is not None  # a convex model has rows
        in_front, _, first, last = made
        return rows_counts(in_front, first, last)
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


def mask_disagreement(
    model: ObjectModel,
    cam_from_objs: np.ndarray,
    masks: RoiMasks,
    camera_matrix: np.ndarray,
    *,
    use: NDArray[np.bool_] | None = None,
    margin_m: float = 0.0,
    rows: Rows | None = None,
    areas: np.ndarray | None = None,
) -> tuple[F64, F64]:
    """How far each pose (N,) disagrees with the predicted visible masks, in pixels:

    - contradicted: pixels of its silhouette, in the image and outside its own mask,
      that belong to another pose's mask whose centre is more than ``margin_m`` farther
      along the optical axis (the nearest mask at a pixel decides);
    - unexplained: pixels of its own mask outside its silhouette.

    NaN where the pose is not used (``use``, default: all finite) or not in front.
    ``rows``: :func:`silhouette_rows` of the same poses, ``areas``: ``masks.areas()``,
    if already made."""
    t = np.asarray(cam_from_objs, np.float64).reshape(-1, 4, 4)
    n = len(t)
    contradicted, unexplained = np.full(n, np.nan), np.full(n, np.nan)
    if n == 0:
        return contradicted, unexplained
    w, h = masks.size
    usable = np.asarray(np.isfinite(t).all(axis=(1, 2)), dtype=bool)
    if use is not None:
        usable &= np.asarray(use, dtype=bool)
    z = t[:, 2, 3]
    # the depth of the nearest pose whose mask covers each pixel (inf: no mask)
    nearest = np.full((h, w), np.inf, np.float32)
    if areas is None:
        areas = masks.areas()
    for i in np.flatnonzero(usable):
        xa, ya, xb, yb = masks.windows[i]
        if masks.crops[i].size:
            part = nearest[ya:yb, xa:xb]  # a view: written in place
            np.minimum(part, np.float32(z[i]), out=part, where=masks.crops[i])

    def behind(i: int, ya: int, yb: int, xa: int, xb: int) -> np.ndarray:
        """Pixels of the window on a mask whose pose is farther than pose i's."""
        near = nearest[ya:yb, xa:xb]
        mine = masks.in_window(i, (xa, ya, xb, yb))
        return np.asarray((near > z[i] + margin_m) & np.isfinite(near) & ~mine)

    if not model.is_convex:  # the general raster, one pose at a time
        for i in np.flatnonzero(usable):
            sil = amodal_silhouette(model, t[i], camera_matrix, w, h)
            if sil is not None:
                inside = sil.in_image(w, h)
                contradicted[i] = np.count_nonzero(inside & behind(int(i), 0, h, 0, w))
                unexplained[i] = areas[i] - np.count_nonzero(inside & masks.full(i))
        return contradicted, unexplained
    made = rows if rows is not None else silhouette_rows(model, t, camera_matrix, w, h)
    assert made is not None  # a convex model has rows
    in_front, y0, first, last = made
    ys, first, last = rows_in_image(y0, first, last, w, h)
    for i in np.flatnonzero(in_front & usable):
        got = rows_window(ys[i], first[i], last[i])
        if got is None:  # nothing of it in the image
            contradicted[i], unexplained[i] = 0, areas[i]
            continue
        (xa, ya, xb, yb), inside = got
        contradicted[i] = np.count_nonzero(inside & behind(int(i), ya, yb, xa, xb))
        unexplained[i] = areas[i] - np.count_nonzero(inside & masks.in_window(i, (xa, ya, xb, yb)))
    return contradicted, unexplained
