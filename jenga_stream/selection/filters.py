"""The selection filters. Each maps all N candidates to a boolean mask (True = passes).

Heights follow SPEC section 2: ``h = up_cam . t`` (object origin in the camera
frame, up-vector from the accelerometer's specific force, +g up), so the top
brick of a stack has the largest h whatever the camera's roll and pitch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from jenga_stream.graspability import missing_neighbours, rule

F64 = NDArray[np.float64]
Mask = NDArray[np.bool_]


@dataclass(frozen=True)
class ObjectBox:
    """What the filters need of the object: its model-frame bounding box."""

    corners: F64  # (8, 3) metres
    extents: F64  # (3,) metres

    @staticmethod
    def from_vertices(vertices: np.ndarray) -> ObjectBox:
        v = np.asarray(vertices, dtype=np.float64)
        lo, hi = v.min(axis=0), v.max(axis=0)
        corners = np.array(
            [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
        )
        return ObjectBox(corners, hi - lo)


def heights(translations: np.ndarray, up_cam: np.ndarray) -> F64:
    """Height of each object origin along gravity, relative to the camera (metres)."""
    return np.asarray(translations, dtype=np.float64).reshape(-1, 3) @ np.asarray(up_cam)


def vision(ratios: np.ndarray, eps_vis: float) -> Mask:
    """Visibility ratio at least ``eps_vis`` (NaN, i.e. no silhouette, fails)."""
    r = np.asarray(ratios, dtype=np.float64)
    return np.nan_to_num(r, nan=-1.0) >= eps_vis


def pose_support(n_inliers: np.ndarray, minimum: int) -> Mask:
    """At least ``minimum`` PnP inliers (NaN, e.g. a file without the count, fails)."""
    return np.nan_to_num(np.asarray(n_inliers, dtype=np.float64), nan=-1.0) >= minimum


def at_most(fractions: np.ndarray, maximum: float) -> Mask:
    """A share (of the silhouette contradicted, of the mask unexplained: see
    :func:`jenga_stream.selection.silhouette.mask_disagreement`) at most ``maximum``;
    NaN (not measured) passes."""
    f = np.asarray(fractions, dtype=np.float64)
    return ~(np.nan_to_num(f, nan=0.0) > maximum)


def pose_confidence(confidence: np.ndarray, minimum: float) -> Mask:
    return np.nan_to_num(np.asarray(confidence, dtype=np.float64), nan=-1.0) >= minimum


def extent_along(rotations: np.ndarray, up_cam: np.ndarray, box: ObjectBox) -> F64:
    """Each posed object's extent along gravity (N,): its "layer height"."""
    up_obj = np.einsum("nij,i->nj", np.asarray(rotations).reshape(-1, 3, 3), up_cam)
    return np.abs(up_obj) @ box.extents


def top_layer(
    rotations: np.ndarray,
    h: np.ndarray,
    up_cam: np.ndarray,
    box: ObjectBox,
    tol: float,
    valid: Mask,
) -> Mask:
    """Within ``tol`` x the highest brick's extent along gravity of the highest brick.

    Only ``valid`` candidates (a pose) define the top; the others fail.
    """
    out = np.zeros(len(h), dtype=bool)
    if not valid.any():
        return out
    top = int(np.flatnonzero(valid)[np.argmax(h[valid])])
    layer = float(extent_along(rotations[top : top + 1], up_cam, box)[0])
    return valid & (h >= h[top] - tol * layer)


def gravity_frame(rotations: np.ndarray, up_cam: np.ndarray, box: ObjectBox) -> F64:
    """``world_from_cam`` rotation (3, 3): z = up, x = the dominant horizontal direction
    of the objects' longest axes (modulo 90 degrees, so that crossed layers align too)."""
    z = np.asarray(up_cam, dtype=np.float64) / np.linalg.norm(up_cam)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(helper, z)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(z, e1)
    long_axis = int(np.argmax(box.extents))
    axes = np.asarray(rotations).reshape(-1, 3, 3)[:, :, long_axis]
    a, b = axes @ e1, axes @ e2
    w = np.hypot(a, b)  # an axis pointing along gravity says nothing about yaw
    phase = np.sum(w * np.exp(4j * np.arctan2(b, a)))
    yaw = float(np.angle(phase)) / 4.0 if abs(phase) > 1e-9 else 0.0
    x = np.cos(yaw) * e1 + np.sin(yaw) * e2
    return np.stack([x, np.cross(z, x), z])


def structural(
    rotations: np.ndarray,
    translations: np.ndarray,
    up_cam: np.ndarray,
    box: ObjectBox,
    valid: Mask,
    *,
    tol_m: float,
    assume_support: bool,
) -> tuple[Mask, NDArray[np.bool_]]:
    """The paper's graspability rule (SPEC section 5) applied to ESTIMATED poses.

    Poses go to the gravity-aligned frame of :func:`gravity_frame`; a neighbour
    must overlap the shifted box by more than ``tol_m`` on every axis (absorbs
    pose noise and the joints). With ``assume_support`` the -z direction always
    counts as occupied: bricks under the top are rarely detected, so their
    absence says nothing. Returns (mask, missing table (N, 6)); invalid poses
    fail and are nobody's neighbour.
    """
    n = len(translations)
    missing = np.ones((n, 6), dtype=bool)
    ok = np.zeros(n, dtype=bool)
    idx = np.flatnonzero(valid)
    if idx.size == 0:
        return ok, missing
    w = gravity_frame(rotations[idx], up_cam, box)
    r_w = np.einsum("ij,njk->nik", w, np.asarray(rotations)[idx])
    t_w = np.asarray(translations)[idx] @ w.T
    pts = np.einsum("nij,kj->nki", r_w, box.corners) + t_w[:, None, :]
    m = missing_neighbours(pts.min(axis=1), pts.max(axis=1), touch_tol=tol_m)
    if assume_support:
        m[:, 5] = False
    missing[idx] = m
    ok[idx] = rule(m)
    return ok, missing


def box_gaps(rotations: np.ndarray, translations: np.ndarray, box: ObjectBox) -> F64:
    """(N, N) gaps (metres) between the posed model boxes, by the separating-axis test:
    the widest gap along any of the 15 candidate axes of a pair (> 0: apart by at least
    that; <= 0: they overlap, by about that much). The diagonal is +inf.

    Each pair in the first box's frame (Gottschalk et al., OBBTree): ``r = A^T B`` and
    the centre offset ``d``; the nine edge-pair axes ``A_a x B_b`` are unnormalised
    there, so their gaps are divided by ``|A_a x B_b| = sqrt(1 - r_ab^2)``."""
    rot = np.asarray(rotations, dtype=np.float64).reshape(-1, 3, 3)
    e = box.extents / 2.0
    c = np.einsum("nij,j->ni", rot, box.corners.mean(axis=0))
    c = c + np.asarray(translations, dtype=np.float64).reshape(-1, 3)
    r = np.einsum("nka,mkb->nmab", rot, rot)  # (N, N, 3, 3): A_a . B_b
    d = np.einsum("nka,nmk->nma", rot, c[None, :, :] - c[:, None, :])  # in A's frame
    ar = np.abs(r)
    gaps = np.abs(d) - e - ar @ e  # A's faces
    along_b = np.abs(np.einsum("nma,nmab->nmb", d, r)) - np.einsum("a,nmab->nmb", e, ar) - e
    gaps = np.maximum(gaps.max(axis=-1), along_b.max(axis=-1))
    for a in range(3):
        a1, a2 = (a + 1) % 3, (a + 2) % 3
        for b in range(3):
            b1, b2 = (b + 1) % 3, (b + 2) % 3
            length = np.sqrt(np.clip(1.0 - r[..., a, b] ** 2, 0.0, None))
            apart = np.abs(d[..., a2] * r[..., a1, b] - d[..., a1] * r[..., a2, b])
            reach = e[a1] * ar[..., a2, b] + e[a2] * ar[..., a1, b]
            reach = reach + e[b1] * ar[..., a, b2] + e[b2] * ar[..., a, b1]
            with np.errstate(divide="ignore", invalid="ignore"):
                edge = np.where(length > 1e-6, (apart - reach) / length, -np.inf)
            gaps = np.maximum(gaps, edge)  # parallel edges give no new axis
    gaps = np.asarray(gaps, dtype=np.float64)
    np.fill_diagonal(gaps, np.inf)
    return gaps


def isolated(
    rotations: np.ndarray, translations: np.ndarray, box: ObjectBox, valid: Mask, gap_m: float
) -> Mask:
    """The ``valid`` poses farther than ``gap_m`` from every other valid pose (model
    boxes, :func:`box_gaps`): in a stack every brick touches another, so a pose that
    touches nothing is most often one whose distance came out wrong, floating in front
    of the stack. A lone valid pose is not isolated (there is nothing to compare); a pose
    that is not finite is neither isolated nor anyone's neighbour."""
    out = np.zeros(len(valid), dtype=bool)
    rot = np.asarray(rotations, dtype=np.float64).reshape(-1, 3, 3)
    t = np.asarray(translations, dtype=np.float64).reshape(-1, 3)
    finite = np.isfinite(t).all(axis=1) & np.isfinite(rot).all(axis=(1, 2))
    idx = np.flatnonzero(np.asarray(valid, dtype=bool) & finite)
    if len(idx) < 2:
        return out
    gaps = box_gaps(rot[idx], t[idx], box)
    out[idx] = gaps.min(axis=1) > gap_m
    return out


def duplicates(
    rotations: np.ndarray, translations: np.ndarray, box: ObjectBox, depth_m: float
) -> NDArray[np.int64]:
    """Poses in rank order (best first): for each, the position of the better kept pose
    its box sinks into by more than ``depth_m`` (the best-ranked such; model boxes,
    :func:`box_gaps`), -1 for a pose that is kept. Two solid bricks cannot sink into each
    other, so such a pose is the same brick seen twice (two detections of one brick), and
    only the better one is kept. A pose is compared with the kept poses only."""
    rot = np.asarray(rotations, dtype=np.float64).reshape(-1, 3, 3)
    t = np.asarray(translations, dtype=np.float64).reshape(-1, 3)
    out = np.full(len(t), -1, dtype=np.int64)
    if len(t) < 2:
        return out
    sunk = box_gaps(rot, t, box) < -depth_m
    for i in range(1, len(t)):
        into = np.flatnonzero(sunk[i, :i] & (out[:i] < 0))
        if len(into):
            out[i] = into[0]
    return out
