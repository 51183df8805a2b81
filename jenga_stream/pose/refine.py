"""Poses refined on points with covariances: Gauss-Newton on whitened reprojection residuals.

Each point's covariance (object frame) is projected into the image at the current pose,
plus the image-space variance of its cell; the residuals are whitened by the inverse
Cholesky factor of that 2x2 covariance, gated, Huber-weighted, and the pose is stepped on
SE(3) (left-multiplied exponential). All RoIs of a frame are solved at once, padded to
the longest; the per-point work is float32, the 6x6 solves and the poses float64. The
soft decoding (:mod:`jenga_stream.pose.soft`) gives the points and sets the knobs.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from jenga_stream.pose.soft import SoftRefineConfig

F64 = NDArray[np.float64]


def _hat(v: F64) -> F64:
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def _exp_so3(w: F64) -> F64:
    """Rodrigues' formula, batched: (n, 3) -> (n, 3, 3)."""
    theta = np.linalg.norm(w, axis=1)
    small = theta < 1e-9
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0, np.sin(safe) / safe)
    b = np.where(small, 0.5, (1 - np.cos(safe)) / safe**2)
    k = _hat(w)
    return np.eye(3) + a[:, None, None] * k + b[:, None, None] * (k @ k)


def refine_poses(
    uv: F64,
    points: np.ndarray,
    covariances: np.ndarray,
    roi_of: NDArray[np.int64],
    cam_from_obj: F64,
    ok: NDArray[np.bool_],
    camera_matrix: F64,
    pixel_var: F64,
    cfg: SoftRefineConfig,
) -> tuple[F64, NDArray[np.bool_]]:
    """Poses refined on whitened reprojection residuals; (poses (n, 4, 4), refined (n,)).

    uv: (P, 2) OpenCV pixel coordinates; points, covariances: (P, 3), (P, 3, 3) in the
    object frame; roi_of: (P,) RoI of each point, sorted; pixel_var: (n,) the image-space
    variance of each RoI's cells. Each round recomputes the whitening at the current pose
    and keeps the points whose whitened residual is under ``cfg.gate``; a RoI keeps its
    input pose when it is not ``ok``, has fewer than 6 points kept, or its refined pose
    comes out non-finite or behind the camera.
    """
    n = len(cam_from_obj)
    out = np.array(cam_from_obj, np.float64, copy=True)
    refined = np.zeros(n, bool)
    counts = np.bincount(roi_of, minlength=n)
    rois = np.flatnonzero(ok & (counts >= 6))
    if len(rois) == 0:
        return out, refined
    # padded per RoI, (r, p): a row per refined RoI, its points first, then padding
    width = int(counts[rois].max())
    starts = np.searchsorted(roi_of, rois)
    col = np.arange(width)
    valid = col[None, :] < counts[rois][:, None]
    idx = np.where(valid, starts[:, None] + col[None, :], 0)
    # per-point work in float32 (residuals good to 1e-4 px), the 6x6 solves and the poses
    # in float64; Python-float scalars keep float32 arrays float32 (NumPy 2 promotion)
    f32 = np.float32
    uv_p = uv[idx].astype(f32)
    x, s = points[idx].astype(f32, copy=False), covariances[idx].astype(f32, copy=False)
    pvar = pixel_var[rois][:, None].astype(f32)
    fx, fy = float(camera_matrix[0, 0]), float(camera_matrix[1, 1])
    cx, cy = float(camera_matrix[0, 2]), float(camera_matrix[1, 2])
    rot, t = out[rois, :3, :3].copy(), out[rois, :3, 3].copy()
    alive = np.ones(len(rois), bool)
    jac = np.empty((len(rois), 6, 2 * width), f32)

    def project(r: F64, tt: F64) -> tuple[np.ndarray, ...]:
        """Camera-frame x, y, z, 1/z and the residuals along u, v; each (r, p)."""
        xc = x @ r.transpose(0, 2, 1).astype(f32) + tt[:, None, :].astype(f32)
        z = np.maximum(xc[..., 2], 1e-6)
        iz = 1.0 / z
        eu = fx * xc[..., 0] * iz + cx - uv_p[..., 0]
        ev = fy * xc[..., 1] * iz + cy - uv_p[..., 1]
        return xc[..., 0], xc[..., 1], xc[..., 2], iz, eu, ev

    # a RoI whose steps run away (a degenerate RANSAC pose) overflows float32 and ends
    # non-finite: it keeps its input pose below, and says nothing on the way
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        for _ in range(cfg.rounds):
            px, py, pz, iz, eu, ev = project(rot, t)
            # the point's covariance in the image, J S J^T plus the cell's own, where J's rows
            # are d(u, v)/d(object point): (fx / z) (R_0 - x / z R_2), (fy / z) (R_1 - y / z R_2)
            r_ = rot[:, None].astype(f32)  # (r, 1, 3, 3)
            ja = (fx * iz)[..., None] * (r_[..., 0, :] - (px * iz)[..., None] * r_[..., 2, :])
            jb = (fy * iz)[..., None] * (r_[..., 1, :] - (py * iz)[..., None] * r_[..., 2, :])
            sa = np.einsum("rpij,rpj->rpi", s, ja)
            sb = np.einsum("rpij,rpj->rpi", s, jb)
            s00 = (sa * ja).sum(-1) + pvar
            s10 = (sb * ja).sum(-1)
            s11 = (sb * jb).sum(-1) + pvar
            # whitening by the inverse Cholesky factor [[l00, 0], [l10, l11]] of each 2x2
            a = np.sqrt(s00)
            b = s10 / a
            c = np.sqrt(np.maximum(s11 - b**2, 1e-12))
            l00, l10, l11 = 1 / a, -b / (a * c), 1 / c
            keep = valid & (np.hypot(l00 * eu, l10 * eu + l11 * ev) < cfg.gate) & (pz > 0)
            alive &= keep.sum(axis=1) >= 6
            keep &= alive[:, None]
            if not keep.any():
                break
            for _ in range(cfg.iterations):
                px, py, pz, iz, eu, ev = project(rot, t)
                r0, r1 = l00 * eu, l10 * eu + l11 * ev
                # d residual / d (omega, v) for Xc' = exp(omega) Xc + v (the usual closed form),
                # laid out (r, 6, 2p): the u rows' points, then the v rows'
                xz, yz = px * iz, py * iz
                du = (-xz * yz, 1 + xz**2, -yz, iz, None, -xz * iz)
                dv = (-1 - yz**2, xz * yz, xz, None, iz, -yz * iz)
                for k in range(6):
                    if du[k] is None:
                        jac[:, k, :width] = 0.0
                        jac[:, k, width:] = (fy * l11) * dv[k]
                    elif dv[k] is None:
                        jac[:, k, :width] = (fx * l00) * du[k]
                        jac[:, k, width:] = (fx * l10) * du[k]
                    else:
                        jac[:, k, :width] = (fx * l00) * du[k]
                        jac[:, k, width:] = (fx * l10) * du[k] + (fy * l11) * dv[k]
                w = keep * np.minimum(1.0, cfg.huber / np.maximum(np.hypot(r0, r1), 1e-12))
                wj = jac * np.concatenate([w, w], 1)[:, None, :]
                h = (wj @ jac.transpose(0, 2, 1)).astype(np.float64)
                g = (wj @ np.concatenate([r0, r1], 1)[..., None])[..., 0].astype(np.float64)
                damp = (1e-6 * np.trace(h, axis1=1, axis2=2) + 1e-12)[:, None, None] * np.eye(6)
                step = -np.linalg.solve(h + damp, g[..., None])[..., 0]
                step[~alive] = 0.0
                exp_w = _exp_so3(step[:, :3])
                rot = exp_w @ rot
                t = np.einsum("nij,nj->ni", exp_w, t) + step[:, 3:]
    good = alive & np.isfinite(rot).all(axis=(1, 2)) & np.isfinite(t).all(axis=1) & (t[:, 2] > 0)
    idx = rois[good]
    # re-orthonormalise (the products of exponentials drift by rounding only)
    u_, _, vt = np.linalg.svd(rot[good])
    out[idx, :3, :3] = u_ @ vt
    out[idx, :3, 3] = t[good]
    refined[idx] = True
    return out, refined
