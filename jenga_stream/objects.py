"""The object model: mesh, symmetries, diameter (SPEC section 3).

Convention:
    - Mesh vertices in metres, origin at the bounding-box centre, x along the
      longest side, z along the shortest (BOP rule for the brick).
    - A symmetry is a 4x4 ``obj_from_obj`` transform S with
      ``mesh(S @ p) == mesh(p)``; pose T and T @ S are indistinguishable.

The default object is the German standard brick NF (240 x 115 x 71 mm) with a
chamfered edge. Any other cuboid (:func:`cuboid_model`) or a mesh file
(:func:`load_mesh_model`) works in its place.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import trimesh
from numpy.typing import NDArray
from scipy.spatial import cKDTree

F64 = NDArray[np.float64]

NF_SIZE_M = (0.240, 0.115, 0.071)
NF_BEVEL_M = 0.003


@dataclass(frozen=True)
class ObjectModel:
    """A rigid object: its mesh and what follows from it."""

    name: str
    mesh: trimesh.Trimesh = field(repr=False)
    symmetries: tuple[F64, ...] = field(repr=False)
    #: Parameters that recreate the model (saved with datasets and weights).
    source: dict[str, object] = field(default_factory=dict)

    @cached_property
    def vertices(self) -> F64:
        return np.asarray(self.mesh.vertices, dtype=np.float64)

    @cached_property
    def extents(self) -> F64:
        return np.asarray(self.mesh.extents, dtype=np.float64)

    @cached_property
    def bbox_corners(self) -> F64:
        """The 8 corners of the model's axis-aligned bounding box, (8, 3)."""
        lo, hi = self.mesh.bounds
        return np.array(list(itertools.product(*zip(lo, hi, strict=True))), dtype=np.float64)

    @cached_property
    def diameter(self) -> float:
        """Largest distance between two vertices (BOP definition), metres."""
        hull = self.mesh.convex_hull.vertices
        d = hull[:, None, :] - hull[None, :, :]
        return float(np.sqrt((d**2).sum(-1)).max())

    @cached_property
    def is_convex(self) -> bool:
        return bool(self.mesh.is_convex)

    def sample_surface(self, count: int, seed: int = 0) -> F64:
        """Deterministic, area-uniform surface samples (N, 3) in metres."""
        pts, _ = trimesh.sample.sample_surface_even(self.mesh, count, seed=seed)
        if len(pts) < count:  # even sampling may return fewer; top up uniformly
            extra, _ = trimesh.sample.sample_surface(self.mesh, count - len(pts), seed=seed + 1)
            pts = np.concatenate([pts, extra])
        return np.asarray(pts, dtype=np.float64)


def chamfered_box(size: tuple[float, float, float], bevel: float) -> trimesh.Trimesh:
    """Convex box with all edges chamfered by ``bevel`` metres, centred at the origin."""
    half = np.asarray(size, dtype=np.float64) / 2.0
    if bevel < 0 or bevel * 2 >= float(np.min(size)):
        raise ValueError(f"bevel {bevel} m must be in [0, min(size)/2) for size {size}")
    if bevel == 0:
        return trimesh.creation.box(extents=size)
    points = []
    for signs in itertools.product((-1.0, 1.0), repeat=3):
        corner = np.asarray(signs) * half
        for axis in range(3):  # pull the corner in along one axis at a time
            p = corner.copy()
            for other in range(3):
                if other != axis:
                    p[other] -= signs[other] * bevel
            points.append(p)
    return trimesh.convex.convex_hull(np.asarray(points))


def axis_aligned_symmetries(mesh: trimesh.Trimesh, *, tol: float = 1e-4) -> tuple[F64, ...]:
    """The rotations among the 24 axis-permuting ones that map the mesh onto itself.

    For a cuboid with three different sides this is the identity plus the
    180-degree turns about x, y and z; a cube gives 24; an asymmetric mesh gives
    only the identity. ``tol`` is in metres on vertex positions.
    """
    verts = np.asarray(mesh.vertices, dtype=np.float64)
    tree = cKDTree(verts)
    found: list[F64] = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((-1.0, 1.0), repeat=3):
            rot = np.zeros((3, 3))
            for row, col in enumerate(perm):
                rot[row, col] = signs[row]
            if np.linalg.det(rot) < 0.5:
                continue
            dist, _ = tree.query(verts @ rot.T)
            if float(dist.max()) <= tol:
                sym = np.eye(4)
                sym[:3, :3] = rot
                found.append(sym)
    found.sort(key=lambda s: (not np.allclose(s, np.eye(4)), tuple(s.ravel())))
    return tuple(found)


def cuboid_model(
    size: tuple[float, float, float] = NF_SIZE_M,
    *,
    bevel: float = NF_BEVEL_M,
    name: str = "brick_nf",
) -> ObjectModel:
    """A chamfered cuboid; the default is the NF brick."""
    size_sorted = tuple(sorted((float(s) for s in size), reverse=True))
    mesh = chamfered_box(size_sorted, bevel)  # type: ignore[arg-type]
    return ObjectModel(
        name=name,
        mesh=mesh,
        symmetries=axis_aligned_symmetries(mesh),
        source={"kind": "cuboid", "size_m": list(size_sorted), "bevel_m": float(bevel)},
    )


def load_mesh_model(path: str | Path, *, unit_scale: float = 0.001, name: str = "") -> ObjectModel:
    """Load a PLY/OBJ/STL mesh as the object.

    ``unit_scale`` converts file units to metres (0.001 for BOP's millimetres).
    The mesh is re-centred on its bounding-box centre (BOP rule); symmetries
    are detected among the axis-aligned rotations.
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"object mesh {p} does not exist")
    loaded = trimesh.load(p, force="mesh", process=True)
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise ValueError(f"{p} holds no triangle mesh trimesh can read")
    mesh = loaded.copy()
    mesh.apply_scale(unit_scale)
    mesh.apply_translation(-mesh.bounds.mean(axis=0))
    return ObjectModel(
        name=name or p.stem,
        mesh=mesh,
        symmetries=axis_aligned_symmetries(mesh, tol=1e-4 * max(1.0, float(mesh.scale))),
        source={"kind": "mesh", "path": str(p), "unit_scale": unit_scale},
    )


def model_from_source(source: dict[str, object]) -> ObjectModel:
    """Rebuild a model from its ``source`` record (see :attr:`ObjectModel.source`)."""
    kind = source.get("kind")
    if kind == "cuboid":
        size = tuple(float(s) for s in source["size_m"])  # type: ignore[attr-defined]
        return cuboid_model(size, bevel=float(source["bevel_m"]))  # type: ignore[arg-type]
    if kind == "mesh":
        return load_mesh_model(str(source["path"]), unit_scale=float(source["unit_scale"]))  # type: ignore[arg-type]
    raise ValueError(f"unknown object source kind {kind!r}")
