"""Soft decoding of the surface codes and a PnP refinement on it.

Prefix decoding (``decoding.read_codes``) reads a cell's code only down to its first
unsure bit and drops the cell below ``min_bits`` sure bits. On a partly hidden brick
most cells stop early: where along a plain face a patch lies is unsure, so an early bit
that splits the face lengthwise is unsure, and every finer bit after it, even one that
only says where across the face the cell is, is thrown away. On val (GT boxes) a brick
less than half visible keeps a median of 129 of its 595 cells, and PnP on so few,
coarse points gets its distance wrong; PnP on the true surface points of the same
cells gets it right to 0.1%.

Here a cell's point is instead the expectation over the groups of the next
``extra_bits`` bits below its sure prefix, each group weighed by the product of the
cell's bit probabilities, with the covariance of that mixture (plus the spread of the
groups themselves). An unsure lengthwise bit then leaves a point stretched along the
face, which still fixes the brick across it. The pose found by RANSAC on the prefix
points is refined by Gauss-Newton on the residuals whitened by each point's covariance
projected into the image (plus the cell's own size), all RoIs of a frame at once.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from jenga_stream.pose.decoding import level_centres

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class SoftRefineConfig:
    enabled: bool = True
    extra_bits: int = 5  # bits past the first unsure one that are expanded (2**5 groups)
    min_bits: int = 3  # cells with fewer sure bits are left out
    max_points: int = 400  # per RoI, a spread subsample (as for RANSAC)
    gate: float = 3.0  # whitened residual that keeps a point in a round
    rounds: int = 2  # whitening and gate recomputed at each round's start
    iterations: int = 3  # Gauss-Newton steps a round (5 are no better on val)
    huber: float = 1.5  # whitened residual where the Huber weight starts to fall
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0 <= self.extra_bits <= 10:
            raise ValueError(f"extra_bits must be in 0..10, got {self.extra_bits}")
        if self.min_bits < 0 or self.max_points < 6 or self.rounds < 1 or self.iterations < 1:
            raise ValueError(f"invalid soft refinement settings: {self}")
        if not (self.gate > 0 and self.huber > 0):
            raise ValueError(f"gate and huber must be > 0: {self}")


@dataclass(frozen=True)
class CodeLevels:
    """Every prefix group's point and spread, all levels in one array (for one gather).

    Level k's groups sit at rows ``offsets[k] .. offsets[k] + 2**k``: ``points`` is the
    mean of the group's leaves' points, ``spread`` their mean squared distance to it."""

    bits: int
    points: F64  # (2**(bits + 1) - 1, 3)
    spread: F64  # (2**(bits + 1) - 1,)
    offsets: NDArray[np.int64]  # (bits + 1,)

    def blocks(self, m: int) -> tuple[NDArray[np.float32], NDArray[np.int64]]:
        """The moments of each group of the levels m..bits in blocks of the 2**m groups
        under one common prefix: (blocks (B, 2**m, 9) float32, first block of each level
        (bits + 1,), -1 below m). A level-L group g is at block ``first[L] + (g >> m)``,
        row ``g & (2**m - 1)``. Per group: its point, then E[x x^T] over its leaves taken
        as spread evenly over the three axes (xx, xy, xz, yy, yz, zz)."""
        if m not in self._blocks:
            p = self.points
            iso = self.spread / 3
            second = [p[:, 0] ** 2 + iso, p[:, 0] * p[:, 1], p[:, 0] * p[:, 2]]
            second += [p[:, 1] ** 2 + iso, p[:, 1] * p[:, 2], p[:, 2] ** 2 + iso]
            moments = np.concatenate([p, np.stack(second, 1)], 1).astype(np.float32)
            parts, first, at = [], np.full(self.bits + 1, -1, np.int64), 0
            for level in range(m, self.bits + 1):
                rows = moments[self.offsets[level] : self.offsets[level] + 2**level]
                parts.append(rows.reshape(-1, 2**m, 9))
                first[level] = at
                at += 2 ** (level - m)
            self._blocks[m] = (np.concatenate(parts), first)
        return self._blocks[m]

    @cached_property
    def _blocks(self) -> dict[int, tuple[NDArray[np.float32], NDArray[np.int64]]]:
        return {}

    @staticmethod
    def of(centres: F64) -> CodeLevels:
        levels = level_centres(centres)  # raises for a count that is not a power of two
        bits = len(levels) - 1
        spread = []
        for k, mean in enumerate(levels):
            g = centres.reshape(2**k, 2 ** (bits - k), 3)
            spread.append(((g - mean[:, None]) ** 2).sum(-1).mean(axis=1))
        offsets = np.cumsum([0] + [2**k for k in range(bits)]).astype(np.int64)
        return CodeLevels(bits, np.concatenate(levels), np.concatenate(spread), offsets)


def soft_points(
    bit_logits: np.ndarray,
    codes: np.ndarray,
    depth: np.ndarray,
    levels: CodeLevels,
    extra_bits: int,
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """(mean (M, 3), covariance (M, 3, 3), float32) of each cell's point: the mixture of the groups
    ``extra_bits`` levels below its sure prefix, each weighed by the product of the cell's
    bit probabilities (a window that would run past the last bit ends there instead,
    starting among the sure bits, whose probabilities then count too).

    bit_logits: (M, bits); codes, depth: as ``read_codes`` gives them."""
    bits = levels.bits
    m = min(extra_bits, bits)
    start = np.minimum(np.asarray(depth, np.int64), bits - m)  # first expanded bit
    prefix = np.asarray(codes, np.int64) >> (bits - start)
    blocks, first = levels.blocks(m)
    moments = blocks[first[start + m] + prefix]  # (M, 2**m, 9): the groups under the prefix
    # the groups' weights: the product of q (bit 1) or 1 - q (bit 0) over the window, built
    # bit by bit, most significant first (so group g is the g-th of its prefix's subtree)
    win = np.take_along_axis(np.asarray(bit_logits, np.float32), start[:, None] + np.arange(m), 1)
    q = 1.0 / (1.0 + np.exp(-win))
    w: np.ndarray = np.ones((len(q), 1), np.float32)
    for j in range(m):  # group 2g + b of the next level is group g with bit j = b
        nxt = np.empty((len(q), w.shape[1], 2), np.float32)
        np.multiply(w, 1 - q[:, j : j + 1], out=nxt[..., 0])
        np.multiply(w, q[:, j : j + 1], out=nxt[..., 1])
        w = nxt.reshape(len(q), -1)
    mix = (w[:, None, :] @ moments)[:, 0]  # the mixture's moments, (M, 9)
    mean = mix[:, :3]
    # covariance = E[x x^T] - mean mean^T. float32 is ample: metres with millimetre
    # structure, and the whitening adds at least a quarter pixel^2 to what it projects to
    second = mix[:, 3:][:, [0, 1, 2, 1, 3, 4, 2, 4, 5]].reshape(-1, 3, 3)
    cov = second - mean[:, :, None] * mean[:, None, :]
    return mean, cov


def subsample(which: np.ndarray, n_rois: int, max_points: int, seed: int) -> NDArray[np.int64]:
    """Indices of at most ``max_points`` entries of each RoI (``which``: RoI of each entry,
    sorted), in order; a fixed-seed draw, so a frame always gives the same points."""
    rng = np.random.default_rng(seed)
    bounds = np.searchsorted(which, np.arange(n_rois + 1))
    keep = []
    for i in range(n_rois):
        a, b = int(bounds[i]), int(bounds[i + 1])
        if b - a > max_points:
            keep.append(a + np.sort(rng.choice(b - a, max_points, replace=False)))
        else:
            keep.append(np.arange(a, b))
    return np.concatenate(keep).astype(np.int64) if keep else np.zeros(0, np.int64)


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
