"""Depth along the viewing ray from the area of the predicted visible mask.

Why: on the val split, most pose misses of well-visible bricks have the rotation
and the image position right and the distance wrong by 1-4% (small, distant
bricks; docs/pose.md). PnP gets the scale from a few boundary cells, while the
visible mask is predicted well (IoU ~0.96) and its area fixes the scale too:
a silhouette's area goes as 1/z^2.

For pose i with translation t, let S be its amodal silhouette at t, and V the
part of S inside the image and not covered by another RoI's predicted mask
(modal masks are exclusive: a pixel of S in mask j is j's, so j is in front
there). If the predicted mask M_i covers ``c |V|`` at the true depth (``c`` is
the mask's own shrinkage, measured on val), the depth that explains it is
``z sqrt(c |V| / |M_i|)``. We move part way, in log depth:

    t <- t * q^(-alpha / 2),  q = |M_i| / (c |V|)

(scaling t moves the brick along the ray through its centre; its image position
stays). Only when V is at least ``min_free`` of S: a brick mostly hidden by
something that is not a predicted mask, or by the image border, would read as
too far. And only when the step is small (``max_step``): a large disagreement
comes from something else. One step: V hardly changes with the small correction.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from jenga_stream.objects import ObjectModel
from jenga_stream.pose.masks import RoiMasks
from jenga_stream.render.raster import (
    convex_silhouette_rows_batch,
    rows_in_image,
    rows_window,
    silhouette,
)

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class AreaDepthConfig:
    """Defaults chosen on val with ``python bench/pose_depth.py`` (docs/pose.md)."""

    enabled: bool = True
    mask_to_silhouette: float = 0.99  # c: predicted mask area / true visible area
    weight: float = 0.75  # alpha: the share of the log-depth correction applied
    min_free: float = 0.85  # the least share of S that is in the image and unoccluded
    min_pixels: int = 20  # smaller masks or visible parts say nothing about scale
    # |log scale| above this: the mask and PnP disagree for a reason other than scale (an
    # occluder that is no predicted mask, a bad mask): keep the PnP depth ("skip") or
    # apply the step clipped to the limit ("clip")
    max_step: float = 0.05
    beyond: Literal["skip", "clip"] = "skip"


def depth_scales(
    model: ObjectModel,
    cam_from_obj: F64,
    ok: NDArray[np.bool_],
    masks: RoiMasks,
    camera_matrix: F64,
    config: AreaDepthConfig,
) -> F64:
    """The factor (N,) by which each pose's translation is scaled; 1 where no correction
    applies (pose failed, too occluded, too small, or the correction is disabled)."""
    n = len(cam_from_obj)
    scales = np.ones(n)
    if not config.enabled or n == 0:
        return scales
    w, h = masks.size
    # how many predicted masks cover each pixel: "another mask" is count > own
    count = np.zeros((h, w), np.uint8)
    areas = np.zeros(n, np.int64)
    for i, ((xa, ya, xb, yb), part) in enumerate(zip(masks.windows, masks.crops, strict=True)):
        if part.size:
            count[ya:yb, xa:xb] += part
            areas[i] = np.count_nonzero(part)
    usable = ok & (areas >= config.min_pixels) & np.isfinite(cam_from_obj).all(axis=(1, 2))
    free, total = free_pixels(model, cam_from_obj, usable, masks, count, camera_matrix)
    for j in np.flatnonzero(usable):
        if free[j] < config.min_pixels or free[j] < config.min_free * total[j]:
            continue
        q = areas[j] / (config.mask_to_silhouette * free[j])
        step = -config.weight / 2 * float(np.log(q))
        if abs(step) > config.max_step:
            if config.beyond == "skip":
                continue
            step = float(np.clip(step, -config.max_step, config.max_step))
        scales[j] = float(np.exp(step))
    return scales


def free_pixels(
    model: ObjectModel,
    cam_from_obj: F64,
    use: NDArray[np.bool_],
    masks: RoiMasks,
    count: np.ndarray,
    camera_matrix: F64,
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Per pose i with ``use[i]``: (pixels of its silhouette that are in the image and in
    no mask but its own (``count`` > ``masks[i]``), all its pixels on the extended
    canvas); (0, 0) elsewhere and where the pose is behind the camera."""
    n = len(cam_from_obj)
    h, w = count.shape
    free, total = np.zeros(n, np.int64), np.zeros(n, np.int64)
    if not model.is_convex:  # the general raster, one pose at a time
        faces = np.asarray(model.mesh.faces)
        for i in np.flatnonzero(use):
            try:
                sil = silhouette(
                    model.vertices, faces, cam_from_obj[i], camera_matrix, w, h, convex=False
                )
            except ValueError:
                continue
            free[i] = int((sil.in_image(w, h) & ~(count > masks.full(i))).sum())
            total[i] = sil.count
        return free, total
    poses = np.where(use[:, None, None], cam_from_obj, np.eye(4))
    valid, y0, first, last = convex_silhouette_rows_batch(
        model.vertices, poses, camera_matrix, w, h
    )
    valid &= use
    total[:] = np.where(valid, np.maximum(last - first + 1, 0).sum(axis=1), 0)
    ys, first, last = rows_in_image(y0, first, last, w, h)
    for i in np.flatnonzero(valid):
        got = rows_window(ys[i], first[i], last[i])
        if got is None:  # nothing of it in the image
            continue
        (xa, ya, xb, yb), inside = got
        blocked = count[ya:yb, xa:xb] > masks.in_window(i, (xa, ya, xb, yb))
        free[i] = np.count_nonzero(inside & ~blocked)
    return free, total
