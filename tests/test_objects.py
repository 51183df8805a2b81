import itertools
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from jenga_stream.dataset.bop import models_info
from jenga_stream.objects import cuboid_model, load_mesh_model


def test_nf_brick_dimensions_and_diameter(brick) -> None:
    assert np.allclose(brick.extents, [0.240, 0.115, 0.071])
    assert np.allclose(brick.mesh.bounds.mean(axis=0), 0.0)  # origin at the bbox centre
    # brute-force max vertex distance; the bevel makes it a bit less than the sharp box's
    v = brick.vertices
    brute = max(np.linalg.norm(a - b) for a, b in itertools.combinations(v, 2))
    assert np.isclose(brick.diameter, brute)
    sharp = float(np.linalg.norm([0.240, 0.115, 0.071]))  # 0.2757
    assert sharp - 0.01 < brick.diameter < sharp
    assert brick.is_convex
    # chamfered box: 6 sides + 12 edge strips (2 triangles each) + 8 corner triangles
    assert len(brick.mesh.faces) == 44
    assert len(brick.mesh.facets) == 18


def test_brick_symmetries_are_the_three_half_turns(brick) -> None:
    rots = [s[:3, :3] for s in brick.symmetries]
    expected = [np.eye(3), np.diag([1, -1, -1]), np.diag([-1, 1, -1]), np.diag([-1, -1, 1])]
    assert len(rots) == 4
    for e in expected:
        assert any(np.allclose(r, e) for r in rots)
    tree = cKDTree(brick.vertices)
    for s in brick.symmetries:
        assert tree.query(brick.vertices @ s[:3, :3].T)[0].max() < 1e-9


@pytest.mark.parametrize(("size", "count"), [((0.1, 0.1, 0.1), 24), ((0.2, 0.1, 0.1), 8)])
def test_other_cuboids_get_their_own_symmetry_groups(size, count) -> None:
    model = cuboid_model(size, bevel=0.002, name="c")
    assert len(model.symmetries) == count
    assert np.allclose(model.extents, sorted(size, reverse=True))


def test_mesh_file_in_millimetres_works_as_the_object(tmp_path: Path) -> None:
    box = trimesh.creation.box(extents=(300.0, 100.0, 50.0))
    box.apply_translation([10.0, 20.0, 30.0])  # off-centre in the file: must be re-centred
    path = tmp_path / "part.ply"
    box.export(path)
    model = load_mesh_model(path)
    assert np.allclose(model.extents, [0.3, 0.1, 0.05])
    assert np.allclose(model.mesh.bounds.mean(axis=0), 0.0)
    assert len(model.symmetries) == 4
    # an asymmetric mesh keeps only the identity
    wedge = trimesh.Trimesh(
        vertices=[[0, 0, 0], [100, 0, 0], [0, 60, 0], [0, 0, 30]],
        faces=[[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
    )
    wedge.export(tmp_path / "wedge.ply")
    assert len(load_mesh_model(tmp_path / "wedge.ply").symmetries) == 1
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_mesh_model(tmp_path / "missing.ply")


def test_models_info_in_millimetres_with_symmetries(brick) -> None:
    info = models_info(brick)["1"]
    assert np.isclose(info["diameter"], brick.diameter * 1000)
    assert np.isclose(info["size_x"], 240.0) and np.isclose(info["min_z"], -35.5)
    syms = [np.array(s).reshape(4, 4) for s in info["symmetries_discrete"]]
    assert len(syms) == 3  # identity is implicit in BOP
    for s in syms:
        assert np.isclose(abs(np.linalg.det(s[:3, :3])), 1.0)
