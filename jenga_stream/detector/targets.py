"""CenterNet training targets from boxes (numpy), in output-grid units.

Heatmap: a Gaussian per box centre, or per anchor point (detector/anchors.py; radius
from the CenterNet rule, min IoU 0.7); size and offset (anchor cell -> box centre)
regressed at that cell. Ignore boxes (visible fraction too
small, or mostly cropped away) zero the heatmap loss weight inside them except at
real peaks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

F32 = NDArray[np.float32]


@dataclass(frozen=True)
class Targets:
    heatmap: F32  # (1, h, w) in [0, 1], 1 at centres
    weight: F32  # (1, h, w) heatmap loss weight (0 in ignore regions)
    index: NDArray[np.int64]  # (K,) flat centre cell indices
    size: F32  # (K, 2) box w, h in grid units
    offset: F32  # (K, 2) centre - cell


def gaussian_radius(h: float, w: float, min_overlap: float = 0.7) -> float:
    """CenterNet's radius: the largest corner shift that keeps IoU >= min_overlap."""
    a1, b1 = 1.0, h + w
    c1 = w * h * (1 - min_overlap) / (1 + min_overlap)
    r1 = (b1 + np.sqrt(b1**2 - 4 * a1 * c1)) / 2
    a2, b2 = 4.0, 2 * (h + w)
    c2 = (1 - min_overlap) * w * h
    r2 = (b2 + np.sqrt(b2**2 - 4 * a2 * c2)) / 2
    a3, b3 = 4 * min_overlap, -2 * min_overlap * (h + w)
    c3 = (min_overlap - 1) * w * h
    r3 = (b3 + np.sqrt(b3**2 - 4 * a3 * c3)) / 2
    return float(min(r1, r2, r3))


def make_targets(
    boxes: np.ndarray,
    ignore: np.ndarray,
    grid_w: int,
    grid_h: int,
    stride: int,
    anchors: np.ndarray | None = None,
) -> Targets:
    """``boxes``/``ignore``: (N, 4) xyxy in network-input pixels. ``anchors``: (N, 2)
    points in the same pixels where each box's peak goes (NaN, or not given: the box
    centre); the offset target then runs from the anchor cell to the box centre."""
    heat = np.zeros((grid_h, grid_w), np.float32)
    weight = np.ones((grid_h, grid_w), np.float32)
    for x0, y0, x1, y1 in np.asarray(ignore, np.float64).reshape(-1, 4) / stride:
        weight[
            max(int(y0), 0) : max(int(np.ceil(y1)), 0), max(int(x0), 0) : max(int(np.ceil(x1)), 0)
        ] = 0
    idx, size, off = [], [], []
    ys, xs = np.mgrid[0:grid_h, 0:grid_w]
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4) / stride
    points = (
        np.full((len(boxes), 2), np.nan)
        if anchors is None
        else np.asarray(anchors, np.float64).reshape(-1, 2) / stride
    )
    for (x0, y0, x1, y1), (ax, ay) in zip(boxes, points, strict=True):
        w, h = x1 - x0, y1 - y0
        if w <= 0 or h <= 0:
            continue
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        ix, iy = (int(cx), int(cy)) if np.isnan(ax) else (int(ax), int(ay))
        if not (0 <= ix < grid_w and 0 <= iy < grid_h):
            continue
        sigma = max(0.0, gaussian_radius(h, w)) * 2 / 6 + 1e-3
        r = int(3 * sigma) + 1
        ya, yb, xa, xb = (
            max(iy - r, 0),
            min(iy + r + 1, grid_h),
            max(ix - r, 0),
            min(ix + r + 1, grid_w),
        )
        g = np.exp(-((xs[ya:yb, xa:xb] - ix) ** 2 + (ys[ya:yb, xa:xb] - iy) ** 2) / (2 * sigma**2))
        heat[ya:yb, xa:xb] = np.maximum(heat[ya:yb, xa:xb], g.astype(np.float32))
        heat[iy, ix] = 1.0
        idx.append(iy * grid_w + ix)
        size.append((w, h))
        off.append((cx - ix, cy - iy))
    weight = np.maximum(weight, (heat == 1.0).astype(np.float32))
    return Targets(
        heat[None],
        weight[None],
        np.asarray(idx, np.int64),
        np.asarray(size, np.float32).reshape(-1, 2),
        np.asarray(off, np.float32).reshape(-1, 2),
    )
