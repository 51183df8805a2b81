"""Pose errors (SPEC section 7), vectorised over every (estimate, ground truth) pair.

All inputs and outputs in metres (MSPD in pixels). Each function takes the
estimates ``(R_e, t_e)`` with shapes (P, 3, 3), (P, 3) and the ground truths
``(R_g, t_g)`` with (G, 3, 3), (G, 3), and returns a (P, G) matrix.

- ADD: mean over model points of ||T_e x - T_g x||.
- ADD-S: mean over model points of the distance from T_e x to the closest
  point of the GT-posed point set (KD-tree in the GT model frame).
- MSSD: min over symmetries S of max over mesh vertices ||T_e x - T_g S x||
  (BOP); the max of a norm of an affine map over a triangle mesh is attained
  at a vertex, so the vertices give the exact surface maximum.
- MSPD: as MSSD on the image plane, with the camera matrix K (pixels).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from jenga_stream.objects import ObjectModel

F64 = NDArray[np.float64]
#: ADD/ADD-S model points: 500 surface samples (about 15 mm apart on the NF brick).
DEFAULT_POINTS = 500


@dataclass(frozen=True)
class ErrorModel:
    """What the errors need of an object. ``points``: dense surface samples, closed under
    the symmetries (so a symmetric pose has ADD-S exactly 0); ``vertices``: mesh vertices."""

    points: F64
    vertices: F64
    symmetries: F64  # (S, 4, 4), identity first
    diameter: float
    _tree: cKDTree = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_tree", cKDTree(self.points))

    @cached_property
    def radius(self) -> float:
        """Largest distance of a point from the model origin."""
        return float(np.linalg.norm(self.points, axis=1).max())

    @cached_property
    def centroid(self) -> F64:
        return self.points.mean(axis=0)

    @cached_property
    def box_centre(self) -> F64:
        return (self.points.min(axis=0) + self.points.max(axis=0)) / 2

    @cached_property
    def box_half(self) -> F64:
        return (self.points.max(axis=0) - self.points.min(axis=0)) / 2


def symmetric_points(samples: F64, symmetries: F64) -> F64:
    """Close a point sample under the symmetry group: every S x for S in the group."""
    out = [samples @ s[:3, :3].T + s[:3, 3] for s in symmetries]
    return np.concatenate(out, axis=0)


def _rel(r_e: F64, t_e: F64, r_g: F64, t_g: F64) -> tuple[F64, F64]:
    """Estimate expressed in each GT's model frame: A = R_g^T R_e, b = R_g^T (t_e - t_g)."""
    a = np.einsum("gji,pjk->pgik", r_g, r_e)
    b = np.einsum("gji,pgj->pgi", r_g, t_e[:, None, :] - t_g[None, :, :])
    return a, b


def add(model: ErrorModel, r_e: F64, t_e: F64, r_g: F64, t_g: F64) -> F64:
    a, b = _rel(r_e, t_e, r_g, t_g)
    x = model.points
    diff = np.einsum("pgij,nj->pgni", a, x) + b[:, :, None, :] - x[None, None]
    return np.linalg.norm(diff, axis=-1).mean(axis=-1)


def adds(model: ErrorModel, r_e: F64, t_e: F64, r_g: F64, t_g: F64, *, cap: float = np.inf) -> F64:
    """ADD-S; pairs whose lower bound already reaches ``cap`` get ``cap`` (not computed).

    Bounds: mean_x min_y |e(x) - g(y)| >= |R_e m + t_e - t_g| - r (Jensen, triangle
    inequality; m the centroid and r the radius of the point set), and >= the mean
    distance of the e(x) to the bounding box of the GT points.
    """
    n_e, n_g = len(t_e), len(t_g)
    out = np.full((n_e, n_g), float(cap))
    if n_e == 0 or n_g == 0:
        return out
    centre = r_e @ model.centroid + t_e
    lower = np.linalg.norm(centre[:, None, :] - t_g[None], axis=-1) - model.radius
    todo = np.argwhere(lower < cap)
    if len(todo) == 0:
        return out
    a, b = _rel(r_e, t_e, r_g, t_g)
    a, b = a[todo[:, 0], todo[:, 1]], b[todo[:, 0], todo[:, 1]]
    query = (
        np.matmul(model.points[None], a.transpose(0, 2, 1)) + b[:, None, :]
    )  # (K, N, 3), GT frame
    # second bound: a point's nearest neighbour is at least as far as the points' bounding box
    outside = np.maximum(np.abs(query - model.box_centre) - model.box_half, 0.0)
    box_lower = np.sqrt(np.einsum("kni,kni->kn", outside, outside)).mean(axis=1)
    near = box_lower < cap
    todo, query = todo[near], query[near].reshape(-1, 3)
    if len(todo) == 0:
        return out
    # exact in two passes: a bounded search (fast) and an unbounded one for the few
    # points with no neighbour within the bound
    bound = float(cap) if np.isfinite(cap) else np.inf
    dist, _ = model._tree.query(query, workers=-1, distance_upper_bound=bound)
    far = ~np.isfinite(dist)
    if far.any():
        dist[far], _ = model._tree.query(query[far], workers=-1)
    values = dist.reshape(len(todo), -1).mean(axis=1)
    out[todo[:, 0], todo[:, 1]] = np.minimum(values, cap)
    return out


def mssd(model: ErrorModel, r_e: F64, t_e: F64, r_g: F64, t_g: F64) -> F64:
    v = model.vertices
    syms = model.symmetries
    # GT model frame points of S v: (S, V, 3)
    sv = np.einsum("sij,vj->svi", syms[:, :3, :3], v) + syms[:, None, :3, 3]
    a, b = _rel(r_e, t_e, r_g, t_g)
    ev = np.einsum("pgij,vj->pgvi", a, v) + b[:, :, None, :]  # (P, G, V, 3)
    dist = np.linalg.norm(ev[:, :, None] - sv[None, None], axis=-1)  # (P, G, S, V)
    return dist.max(axis=-1).min(axis=-1)


def mspd(model: ErrorModel, k: F64, r_e: F64, t_e: F64, r_g: F64, t_g: F64) -> F64:
    v = model.vertices
    syms = model.symmetries

    def proj(p: F64) -> F64:
        uvw = p @ k.T
        return uvw[..., :2] / uvw[..., 2:3]

    e_img = proj(np.einsum("pij,vj->pvi", r_e, v) + t_e[:, None])  # (P, V, 2)
    sv = np.einsum("sij,vj->svi", syms[:, :3, :3], v) + syms[:, None, :3, 3]
    g_img = proj(np.einsum("gij,svj->gsvi", r_g, sv) + t_g[:, None, None])  # (G, S, V, 2)
    dist = np.linalg.norm(e_img[:, None, None] - g_img[None], axis=-1)  # (P, G, S, V)
    return dist.max(axis=-1).min(axis=-1)


def load_error_model(
    models_dir: Path, *, obj_id: int = 1, n_points: int = DEFAULT_POINTS, seed: int = 0
) -> ErrorModel:
    """The error model of a BOP dataset: its PLY (mm) and ``models_info.json`` symmetries.

    ``n_points`` surface samples are drawn (seeded) and closed under the
    symmetries, so the result holds about ``n_points`` points.
    """
    import trimesh

    info_path = models_dir / "models_info.json"
    mesh_path = models_dir / f"obj_{obj_id:06d}.ply"
    for p in (info_path, mesh_path):
        if not p.is_file():
            raise FileNotFoundError(f"{p} is missing: is {models_dir.parent} a BOP dataset?")
    info = json.loads(info_path.read_text())[str(obj_id)]
    mesh = trimesh.load(mesh_path, force="mesh", process=False)
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError(f"{mesh_path} holds no triangle mesh")
    syms = [np.eye(4)]
    for flat in info.get("symmetries_discrete", []):
        s = np.array(flat, dtype=np.float64).reshape(4, 4)
        s[:3, 3] /= 1000.0
        syms.append(s)
    sym_arr = np.stack(syms)
    n_base = max(1, n_points // len(sym_arr))
    samples, _ = trimesh.sample.sample_surface(mesh, n_base, seed=seed)
    return _closed(
        np.asarray(samples, dtype=np.float64) / 1000.0,
        np.asarray(mesh.vertices, dtype=np.float64) / 1000.0,
        sym_arr,
        float(info["diameter"]) / 1000.0,
    )


def error_model_of(
    model: ObjectModel, *, n_points: int = DEFAULT_POINTS, seed: int = 0
) -> ErrorModel:
    """The error model of an object model (metres already; its own symmetries and BOP
    diameter): what the streaming runner scores picks with, no dataset needed."""
    syms = np.stack(model.symmetries)
    base = model.sample_surface(max(1, n_points // len(syms)), seed=seed)
    return _closed(base, model.vertices, syms, model.diameter)


def _closed(samples: F64, vertices: F64, symmetries: F64, diameter: float) -> ErrorModel:
    """``samples`` closed under ``symmetries`` (identity first) as the ADD-S points."""
    return ErrorModel(symmetric_points(samples, symmetries), vertices, symmetries, diameter)
