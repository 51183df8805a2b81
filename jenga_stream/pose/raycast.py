"""Exact model-frame surface points seen through pixels, for a posed convex model.

A convex polyhedron is the intersection of the half-spaces n . x <= b of its
facets; a ray o + s d enters at s = max over facets facing the ray of
(b - n . o) / (n . d). Pixel (u, v) in OpenCV coordinates (centres at integers)
has the ray direction K^-1 [u, v, 1] in the camera frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from numpy.typing import NDArray

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class ConvexShape:
    normals: F64  # (F, 3) outward unit normals
    offsets: F64  # (F,)

    @staticmethod
    def from_mesh(mesh: trimesh.Trimesh) -> ConvexShape:
        if not mesh.is_convex:
            raise ValueError("ray casting needs a convex model (brick/cuboid); mesh is not convex")
        hull = mesh.convex_hull
        normals = np.asarray(hull.face_normals, np.float64)
        offsets = np.einsum("fj,fj->f", normals, hull.vertices[hull.faces[:, 0]])
        # merge coplanar triangles (same plane twice only costs time)
        key = np.round(np.concatenate([normals, offsets[:, None]], axis=1), 9)
        _, first = np.unique(key, axis=0, return_index=True)
        return ConvexShape(normals[np.sort(first)], offsets[np.sort(first)])


def surface_points(
    shape: ConvexShape, cam_from_obj: F64, camera_matrix: F64, uv: F64
) -> tuple[F64, NDArray[np.bool_]]:
    """Model-frame points (P, 3) hit by the rays through pixels ``uv`` (P, 2), and a hit mask."""
    r, t = cam_from_obj[:3, :3], cam_from_obj[:3, 3]
    rays = np.linalg.solve(camera_matrix, np.concatenate([uv, np.ones((len(uv), 1))], axis=1).T).T
    origin = r.T @ (-t)  # camera centre in the model frame
    d = rays @ r  # = (R^T rays^T)^T
    nd = d @ shape.normals.T  # (P, F)
    no = shape.normals @ origin  # (F,)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (shape.offsets - no)[None, :] / nd
    entering = nd < 0
    s_in = np.where(entering, s, -np.inf).max(axis=1)
    s_out = np.where(nd > 0, s, np.inf).min(axis=1)
    hit = (s_in <= s_out) & (s_in > 0) & np.isfinite(s_in)
    points = origin[None, :] + np.where(hit, s_in, 0.0)[:, None] * d
    return points, hit
