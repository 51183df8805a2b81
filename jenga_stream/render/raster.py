"""Exact amodal silhouettes of a posed mesh, in numpy/OpenCV (no GL).

A pixel belongs to the silhouette when its centre (integer coordinates,
OpenCV convention) lies inside the projected mesh — the same rule a GL
rasteriser applies without multisampling, so these masks agree with
pyrender's label pass. The silhouette is computed on an extended canvas
(``margin`` image sizes on each side, as the BOP toolkit does) so that the
part outside the image is counted too.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from jenga_stream.geometry import project, transform_points

BoolArray = NDArray[np.bool_]
F64 = NDArray[np.float64]


@dataclass(frozen=True)
class Silhouette:
    """A silhouette as a crop: ``mask[r, c]`` is pixel (x0 + c, y0 + r)."""

    x0: int
    y0: int
    mask: BoolArray

    @property
    def count(self) -> int:
        """Pixels in the silhouette, including those outside the image."""
        return int(self.mask.sum())

    def bbox(self) -> tuple[int, int, int, int]:
        """[x, y, w, h] of the silhouette on the extended canvas (may leave the image)."""
        rows = np.flatnonzero(self.mask.any(axis=1))
        cols = np.flatnonzero(self.mask.any(axis=0))
        if rows.size == 0:
            return (-1, -1, -1, -1)
        return (
            self.x0 + int(cols[0]),
            self.y0 + int(rows[0]),
            int(cols[-1] - cols[0] + 1),
            int(rows[-1] - rows[0] + 1),
        )

    def in_image(self, width: int, height: int) -> BoolArray:
        """The part inside a width x height image, as a full-size mask."""
        out = np.zeros((height, width), dtype=bool)
        h, w = self.mask.shape
        xa, ya = max(self.x0, 0), max(self.y0, 0)
        xb, yb = min(self.x0 + w, width), min(self.y0 + h, height)
        if xa < xb and ya < yb:
            out[ya:yb, xa:xb] = self.mask[ya - self.y0 : yb - self.y0, xa - self.x0 : xb - self.x0]
        return out


def _canvas_box(
    uv: np.ndarray, width: int, height: int, margin: float
) -> tuple[int, int, int, int] | None:
    lo_x, lo_y = -margin * width, -margin * height
    hi_x, hi_y = (1 + margin) * width - 1, (1 + margin) * height - 1
    x0 = int(np.ceil(max(uv[:, 0].min(), lo_x)))
    y0 = int(np.ceil(max(uv[:, 1].min(), lo_y)))
    x1 = int(np.floor(min(uv[:, 0].max(), hi_x)))
    y1 = int(np.floor(min(uv[:, 1].max(), hi_y)))
    if x1 < x0 or y1 < y0:
        return None
    return x0, y0, x1, y1


def convex_polygon_mask(polygon: np.ndarray, box: tuple[int, int, int, int]) -> BoolArray:
    """Pixel centres of ``box`` (x0, y0, x1, y1 inclusive) inside a convex polygon."""
    x0, y0, x1, y1 = box
    hull = cv2.convexHull(polygon.astype(np.float32)).reshape(-1, 2).astype(np.float64)
    xs = np.arange(x0, x1 + 1, dtype=np.float64)
    ys = np.arange(y0, y1 + 1, dtype=np.float64)
    inside = np.ones((ys.size, xs.size), dtype=bool)
    n = len(hull)
    area = 0.0
    for i in range(n):
        a, b = hull[i], hull[(i + 1) % n]
        area += a[0] * b[1] - b[0] * a[1]
    sign = 1.0 if area >= 0 else -1.0
    for i in range(n):
        a, b = hull[i], hull[(i + 1) % n]
        ex, ey = b - a
        # cross(edge, p - a) >= 0 for points on the inner side (sign-corrected)
        cross = ex * (ys[:, None] - a[1]) - ey * (xs[None, :] - a[0])
        inside &= sign * cross >= -1e-9
    return inside


def _interval_rows(
    a: np.ndarray, b: np.ndarray, sign: np.ndarray, ys: np.ndarray, x0: np.ndarray, x1: np.ndarray
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """(first, last) x of the pixel centres inside convex polygons, per row.

    Batched over a leading axis: edges ``a -> b`` (B, E, 2) of hulls with orientation
    ``sign`` (B,), rows ``ys`` (B, R), clipped to [x0, x1] (B,). An edge of zero length
    constrains nothing (it pads hulls to a common E). The half-planes bound x to an
    interval: rows x edges work instead of rows x cols x edges.
    """
    s = sign[:, None, None]
    ex, ey = (b - a)[..., 0][:, None, :], (b - a)[..., 1][:, None, :]
    ax, ay = a[..., 0][:, None, :], a[..., 1][:, None, :]
    # inside: s (ex (y - ay) - ey (x - ax)) >= -1e-9  <=>  c x >= rhs, c = -s ey
    c = np.broadcast_to(-s * ey, (*ys.shape, a.shape[1]))
    rhs = -1e-9 - s * ex * (ys[..., None] - ay) - s * ey * ax
    with np.errstate(divide="ignore", invalid="ignore"):
        bound = rhs / c
    lo = np.where(c > 0, bound, -np.inf).max(axis=-1)  # c > 0: x >= bound
    hi = np.where(c < 0, bound, np.inf).min(axis=-1)  # c < 0: x <= bound
    rows_ok = np.all(np.where(c == 0, rhs <= 0, True), axis=-1)
    first = np.maximum(np.ceil(lo - 1e-12), x0[:, None])
    last = np.where(rows_ok, np.minimum(np.floor(hi + 1e-12), x1[:, None]), first - 1)
    return first.astype(np.int64), last.astype(np.int64)


def _hull_edges(polygon: np.ndarray) -> tuple[F64, F64, float]:
    """(edge starts, edge ends, orientation sign) of a point set's convex hull."""
    hull = cv2.convexHull(polygon.astype(np.float32)).reshape(-1, 2).astype(np.float64)
    nxt = np.concatenate([hull[1:], hull[:1]])
    area = float(np.sum(hull[:, 0] * nxt[:, 1] - nxt[:, 0] * hull[:, 1]))
    return hull, nxt, 1.0 if area >= 0 else -1.0


def convex_polygon_rows(
    polygon: np.ndarray, box: tuple[int, int, int, int]
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """Per row of ``box`` (x0, y0, x1, y1 inclusive): (y, first x, last x) of the pixel
    centres inside a convex polygon, the same set as :func:`convex_polygon_mask`; an
    empty row has last < first. (:func:`convex_silhouette_rows_batch` does this for many
    posed meshes at once.)"""
    x0, y0, x1, y1 = box
    a, b, sign = _hull_edges(polygon)
    ys = np.arange(y0, y1 + 1, dtype=np.float64)
    first, last = _interval_rows(
        a[None], b[None], np.array([sign]), ys[None], np.array([x0]), np.array([x1])
    )
    return ys.astype(np.int64), first[0], last[0]


def convex_silhouette_rows_batch(
    vertices: np.ndarray,
    cam_from_objs: np.ndarray,
    camera_matrix: np.ndarray,
    width: int,
    height: int,
    *,
    margin: float = 1.0,
) -> tuple[NDArray[np.bool_], NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """The rows of ``silhouette(..., convex=True)`` for N poses at once, on the extended
    canvas: (in_front (N,), y0 (N,), first (N, R), last (N, R)); row r of pose i is
    image row y0[i] + r, and rows past a pose's own box are empty (last < first).
    ``in_front`` is False where the mesh crosses the camera plane (or the pose is not
    finite); a silhouette that misses the canvas is in front with every row empty."""
    t = np.asarray(cam_from_objs, np.float64).reshape(-1, 4, 4)
    n = len(t)
    pts = np.einsum("nij,vj->nvi", t[:, :3, :3], np.asarray(vertices, np.float64))
    pts += t[:, None, :3, 3]
    valid = np.isfinite(pts).all(axis=(1, 2)) & (pts[..., 2].min(axis=1, initial=np.inf) > 1e-4)
    z = np.where(valid[:, None], pts[..., 2], 1.0)
    k = np.asarray(camera_matrix, np.float64)
    uv = np.stack(
        [k[0, 0] * pts[..., 0] / z + k[0, 2], k[1, 1] * pts[..., 1] / z + k[1, 2]], axis=-1
    )
    uv[~valid] = 0.0
    lo_x, lo_y = -margin * width, -margin * height
    hi_x, hi_y = (1 + margin) * width - 1, (1 + margin) * height - 1
    x0 = np.ceil(np.maximum(uv[..., 0].min(axis=1), lo_x)).astype(np.int64)
    y0 = np.ceil(np.maximum(uv[..., 1].min(axis=1), lo_y)).astype(np.int64)
    x1 = np.floor(np.minimum(uv[..., 0].max(axis=1), hi_x)).astype(np.int64)
    y1 = np.floor(np.minimum(uv[..., 1].max(axis=1), hi_y)).astype(np.int64)
    on_canvas = valid & (x1 >= x0) & (y1 >= y0)
    rows = int((y1 - y0 + 1)[on_canvas].max(initial=0))
    edges = [_hull_edges(uv[i]) for i in range(n)]
    e_max = max((len(e[0]) for e in edges), default=1)
    a = np.zeros((n, e_max, 2))
    b = np.zeros((n, e_max, 2))
    sign = np.ones(n)
    for i, (ai, bi, si) in enumerate(edges):
        a[i], b[i], sign[i] = ai[0], ai[0], si  # padding: zero-length edges
        a[i, : len(ai)], b[i, : len(bi)] = ai, bi
    ys = (y0[:, None] + np.arange(rows)[None]).astype(np.float64)
    first, last = _interval_rows(a, b, sign, ys, x0, x1)
    outside = (np.arange(rows)[None] > (y1 - y0)[:, None]) | ~on_canvas[:, None]
    last[outside] = first[outside] - 1
    return valid, y0, first, last


def convex_polygon_count(polygon: np.ndarray, box: tuple[int, int, int, int]) -> int:
    """``convex_polygon_mask(polygon, box).sum()`` without the mask."""
    _, first, last = convex_polygon_rows(polygon, box)
    return int(np.maximum(last - first + 1, 0).sum())


def silhouette(
    vertices: np.ndarray,
    faces: np.ndarray | None,
    cam_from_obj: np.ndarray,
    camera_matrix: np.ndarray,
    width: int,
    height: int,
    *,
    convex: bool,
    margin: float = 1.0,
) -> Silhouette:
    """Amodal silhouette of a mesh (vertices in metres) at ``cam_from_obj``.

    ``convex=True`` uses the projected convex hull with an exact pixel-centre
    test; otherwise each triangle is filled with OpenCV (sub-pixel precision).
    Every vertex must be in front of the camera.
    """
    pts = transform_points(cam_from_obj, vertices)
    if float(pts[:, 2].min()) <= 1e-4:
        raise ValueError("silhouette: mesh crosses the camera plane; not supported")
    uv = project(camera_matrix, pts)
    box = _canvas_box(uv, width, height, margin)
    if box is None:
        return Silhouette(0, 0, np.zeros((0, 0), dtype=bool))
    x0, y0, x1, y1 = box
    if convex or faces is None:
        return Silhouette(x0, y0, convex_polygon_mask(uv, box))
    shift = 4
    canvas = np.zeros((y1 - y0 + 1, x1 - x0 + 1), dtype=np.uint8)
    tris = np.round((uv[faces] - [x0, y0]) * (1 << shift)).astype(np.int32)
    for tri in tris:
        cv2.fillConvexPoly(canvas, tri, 1, lineType=cv2.LINE_8, shift=shift)
    return Silhouette(x0, y0, canvas.astype(bool))


def convex_silhouette_count(
    vertices: np.ndarray,
    cam_from_obj: np.ndarray,
    camera_matrix: np.ndarray,
    width: int,
    height: int,
    *,
    margin: float = 1.0,
) -> int:
    """``silhouette(..., convex=True).count`` without building the mask."""
    counts = convex_silhouette_counts(
        vertices, np.asarray(cam_from_obj)[None], camera_matrix, width, height, margin=margin
    )
    if not np.isfinite(counts[0]):
        raise ValueError("silhouette: mesh crosses the camera plane; not supported")
    return int(counts[0])


def convex_silhouette_counts(
    vertices: np.ndarray,
    cam_from_objs: np.ndarray,
    camera_matrix: np.ndarray,
    width: int,
    height: int,
    *,
    margin: float = 1.0,
) -> F64:
    """:func:`convex_silhouette_count` of N poses in one batched pass (N,); NaN where the
    mesh crosses the camera plane or the pose is not finite."""
    in_front, _, first, last = convex_silhouette_rows_batch(
        vertices, cam_from_objs, camera_matrix, width, height, margin=margin
    )
    return rows_counts(in_front, first, last)


def rows_counts(
    in_front: NDArray[np.bool_], first: NDArray[np.int64], last: NDArray[np.int64]
) -> F64:
    """Pixels per pose (N,) of :func:`convex_silhouette_rows_batch` rows (or of
    :func:`rows_in_image` rows, for the part in the image); NaN where not in front."""
    counts = np.maximum(last - first + 1, 0).sum(axis=1).astype(np.float64)
    return np.where(in_front, counts, np.nan)


def rows_in_image(
    y0: NDArray[np.int64],
    first: NDArray[np.int64],
    last: NDArray[np.int64],
    width: int,
    height: int,
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """The rows of :func:`convex_silhouette_rows_batch` cut to the image: (ys, first,
    last), each (N, R); rows outside the image are empty (last < first)."""
    ys = y0[:, None] + np.arange(first.shape[1])[None]
    first = np.maximum(first, 0)
    last = np.where((ys >= 0) & (ys < height), np.minimum(last, width - 1), first - 1)
    return ys, first, last


def rows_window(
    ys: NDArray[np.int64], first: NDArray[np.int64], last: NDArray[np.int64]
) -> tuple[tuple[int, int, int, int], BoolArray] | None:
    """One silhouette's in-image rows (a pose's row of :func:`rows_in_image`) as its box
    (x0, y0, x1, y1; exclusive ends) and the silhouette inside it; None when empty."""
    rows = np.flatnonzero(last >= first)
    if rows.size == 0:
        return None
    # a convex silhouette's rows are consecutive
    ya, yb = int(ys[rows[0]]), int(ys[rows[-1]]) + 1
    f, l_ = first[rows[0] : rows[-1] + 1], last[rows[0] : rows[-1] + 1]
    xa, xb = int(f[l_ >= f].min()), int(l_.max()) + 1
    cols = np.arange(xa, xb)
    return (xa, ya, xb, yb), (cols >= f[:, None]) & (cols <= l_[:, None])
