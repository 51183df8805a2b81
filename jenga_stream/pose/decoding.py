"""Code image -> 2D-3D correspondences -> RANSAC PnP -> pose refined on the inliers.

RoI convention: a square box ``(x0, y0, side)`` in continuous image coordinates
(pixel k spans [k, k + 1]); an output map of ``n x n`` cells covers it, cell
(i, j) centred at (x0 + (j + 0.5) side / n, y0 + (i + 0.5) side / n). OpenCV
pixel-centre coordinates are those minus 0.5 (the half-pixel offset).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from jenga_stream.geometry import make_transform
from jenga_stream.pose.encoding import SurfaceCode

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class RoI:
    x0: float
    y0: float
    side: float

    def cell_centres(self, n: int) -> F64:
        """(n, n, 2) OpenCV pixel coordinates (u, v) of the cell centres."""
        rows, cols = np.divmod(np.arange(n * n), n)
        return cells_uv([self], n, np.zeros(n * n, np.int64), rows, cols).reshape(n, n, 2)

    def window(self, width: int, height: int) -> tuple[int, int, int, int]:
        """(x0, y0, x1, y1), exclusive ends: the pixels of a width x height image the RoI
        touches (empty, x1 <= x0 or y1 <= y0, when it lies outside)."""
        xa, ya = max(int(np.floor(self.x0)), 0), max(int(np.floor(self.y0)), 0)
        xb = min(int(np.ceil(self.x0 + self.side)), width)
        yb = min(int(np.ceil(self.y0 + self.side)), height)
        return xa, ya, xb, yb

    @staticmethod
    def around(xyxy: np.ndarray, *, pad: float = 1.2) -> RoI:
        """The square RoI of a box (ZebraPose: side = pad x the longer box side)."""
        x0, y0, x1, y1 = (float(v) for v in xyxy)
        side = max(x1 - x0, y1 - y0, 2.0) * pad
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        return RoI(cx - side / 2, cy - side / 2, side)


@dataclass(frozen=True)
class PoseEstimate:
    cam_from_obj: F64  # 4x4, metres
    n_correspondences: int
    n_inliers: int
    ok: bool

    @property
    def confidence(self) -> float:
        return self.n_inliers / self.n_correspondences if self.n_correspondences else 0.0


def cells_uv(rois: list[RoI], n: int, which: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> F64:
    """(P, 2) OpenCV pixel coordinates of cells (row, col) of RoIs ``which`` on n x n maps,
    for many RoIs at once (see the RoI convention above)."""
    geo = np.array([(r.x0, r.y0, r.side) for r in rois], np.float64).reshape(-1, 3)[which]
    x0, y0, side = geo[:, 0], geo[:, 1], geo[:, 2]
    # the one formula of a cell's centre (RoI.cell_centres is this over the whole map)
    u = x0 + ((cols + 0.5) * side / n - 0.5)
    v = y0 + ((rows + 0.5) * side / n - 0.5)
    return np.stack([u, v], axis=-1)


def correspondences(
    mask: np.ndarray, codes: np.ndarray, roi: RoI, code: SurfaceCode
) -> tuple[F64, F64]:
    """Masked cells -> (image points (P, 2), model points (P, 3))."""
    n = mask.shape[0]
    uv = roi.cell_centres(n)[mask]
    return uv, code.centres[codes[mask]]


def solve_pnp(
    image_points: F64,
    model_points: F64,
    camera_matrix: F64,
    *,
    max_points: int = 400,
    reprojection_px: float = 3.0,
    iterations: int = 100,
    refine_iterations: int = 20,
    refine_on_all: bool = False,
    seed: int = 0,
) -> PoseEstimate:
    """EPnP inside RANSAC on at most ``max_points`` correspondences, then Levenberg-Marquardt
    on the inliers (at most ``refine_iterations`` steps; it stops earlier once a step
    changes the pose by < 1e-6).

    ``refine_on_all``: the LM step uses the RANSAC pose's inliers among ALL the
    correspondences, not only the subsample. Not the default: on the 1000 val bricks
    of bench/pose_decoding.py it is a wash (ADD-S < 0.1 d 0.825 -> 0.823, AR_MSSD
    0.739 -> 0.742) for 36% more PnP time (docs/pose.md). ``n_inliers`` always counts
    the subsample (<= ``max_points``), so its scale does not depend on the mask size.
    """
    n = len(image_points)
    fail = PoseEstimate(np.eye(4), n, 0, False)
    if n < 6:
        return fail
    all_obj = np.ascontiguousarray(model_points, np.float64)
    all_img = np.ascontiguousarray(image_points, np.float64)
    if n > max_points:  # RANSAC cost is linear in points; a spread subsample loses little
        pick = np.random.default_rng(seed).choice(n, max_points, replace=False)
        obj, img = all_obj[pick], all_img[pick]
    else:
        obj, img = all_obj, all_img
    k = np.asarray(camera_matrix, np.float64)
    ok, rvec, tvec, inliers = cv2.solvePnPRansac(
        obj,
        img,
        k,
        None,
        flags=cv2.SOLVEPNP_EPNP,
        reprojectionError=reprojection_px,
        iterationsCount=iterations,
        confidence=0.999,
    )
    if not ok or inliers is None or len(inliers) < 6:
        return fail
    ref_obj, ref_img = obj[inliers.ravel()], img[inliers.ravel()]
    if refine_on_all and len(all_obj) > len(obj):
        proj, _ = cv2.projectPoints(all_obj, rvec, tvec, k, None)
        near = np.linalg.norm(proj.reshape(-1, 2) - all_img, axis=1) < reprojection_px
        if near.sum() >= len(inliers):
            ref_obj, ref_img = all_obj[near], all_img[near]
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, refine_iterations, 1e-6)
    rvec, tvec = cv2.solvePnPRefineLM(ref_obj, ref_img, k, None, rvec, tvec, criteria)
    if not np.isfinite(tvec).all() or float(tvec[2, 0]) <= 0:
        return fail
    # inliers of the refined pose over the subsample
    proj, _ = cv2.projectPoints(obj, rvec, tvec, k, None)
    n_in = int((np.linalg.norm(proj.reshape(-1, 2) - img, axis=1) < reprojection_px).sum())
    return PoseEstimate(make_transform(cv2.Rodrigues(rvec)[0], tvec.ravel()), len(obj), n_in, True)


def read_codes(
    bit_logits: np.ndarray, bit_margin: float
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """(codes, confident leading bits), each of shape ``bit_logits.shape[:-1]``, of bit
    logits with the bits on the last axis, most significant first.

    A bit is sure when ``|sigmoid(l) - 0.5| >= bit_margin``; the depth is the number of
    sure bits before the first unsure one (all bits when every bit is sure).
    """
    bits = bit_logits.shape[-1]
    # a code is the dot product of its bits with the powers of two, exact in float32 up
    # to 24 bits (~8x cheaper than in int64). einsum, not matmul: a BLAS call this size
    # wakes OpenBLAS's threads, whose spinning then slows the next network by a third
    dtype = np.float32 if bits <= 24 else np.float64
    weights = 2.0 ** np.arange(bits - 1, -1, -1, dtype=dtype)
    codes = np.einsum("...b,b->...", (bit_logits > 0).astype(dtype), weights)
    # |sigmoid(l) - 0.5| >= margin  <=>  |l| >= logit(0.5 + margin)
    thr = float(np.log((0.5 + bit_margin) / (0.5 - bit_margin)))
    unsure = np.einsum("...b,b->...", (np.abs(bit_logits) < thr).astype(dtype), weights)
    # the first unsure bit is the highest set bit of ``unsure``: its bit length is frexp's
    # exponent (0 for 0, every bit sure)
    depth = bits - np.frexp(unsure)[1]
    return codes.astype(np.int64), depth.astype(np.int64)


def level_centres(centres: F64) -> list[F64]:
    """For k = 0..bits: the 3D point of each k-bit prefix group, (2**k, 3).

    The groups are balanced, so a prefix group's point is the plain mean of its
    leaves' points. Level ``bits`` is ``centres`` itself.
    """
    n = len(centres)
    bits = int(np.log2(n))
    if 2**bits != n:
        raise ValueError(f"{n} code centres is not a power of two")
    return [centres.reshape(2**k, 2 ** (bits - k), 3).mean(axis=1) for k in range(bits + 1)]


def prefix_points(codes: np.ndarray, depth: np.ndarray, levels: list[F64]) -> F64:
    """3D points of codes read down to ``depth`` leading bits each (ZebraPose codes are
    hierarchical: a prefix is a coarser group). codes, depth: (M,) ints."""
    bits = len(levels) - 1
    codes, depth = np.asarray(codes, np.int64), np.asarray(depth, np.int64)
    out = np.empty((len(codes), 3))
    for k in np.unique(depth):
        at = depth == k
        out[at] = levels[int(k)][codes[at] >> (bits - int(k))]
    return out
