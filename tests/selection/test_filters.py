"""Heights along gravity, the top-layer and structural filters on estimated poses."""

import json

import numpy as np
import pytest
from stack_helpers import BOX, cameras, in_camera, stack_3x3x2, up_from_imu

from jenga_stream.dataset.reader import iter_split
from jenga_stream.geometry import axis_angle, look_at, rot_z
from jenga_stream.imu import static_specific_force, up_in_camera
from jenga_stream.selection import filters


def test_sign_convention_level_camera() -> None:
    # a level camera looking horizontally: the IMU reads +g UP, i.e. about (0, -9.81, 0)
    # in the optical frame (y down); a brick above the optical axis is higher
    world_from_cam = look_at([0.0, -1.0, 0.5], [0.0, 0.0, 0.5])
    acc = static_specific_force(world_from_cam, np.eye(4), 9.81)
    assert acc == pytest.approx([0.0, -9.81, 0.0], abs=1e-9)
    up = up_in_camera(acc, np.eye(4))
    above, below = np.array([0.0, -0.2, 1.0]), np.array([0.0, 0.2, 1.0])
    h = filters.heights(np.stack([above, below]), up)
    assert h[0] > h[1]
    # the paper's formula taken literally (the gravity vector, pointing down) inverts it
    literal = filters.heights(np.stack([above, below]), -up)
    assert literal[0] < literal[1]


@pytest.mark.parametrize("cam", range(5))
def test_top_layer_is_highest_under_any_roll_and_pitch(cam) -> None:
    world, layer = stack_3x3x2()
    world_from_cam = cameras()[cam]
    cam_from_obj = in_camera(world_from_cam, world)
    up = up_from_imu(world_from_cam)
    h = filters.heights(cam_from_obj[:, :3, 3], up)
    # exactly the world heights, up to one offset (the camera's own height)
    assert h - world[:, 2, 3] == pytest.approx(np.full(18, h[0] - world[0, 2, 3]), abs=1e-9)
    assert h[layer == 1].min() > h[layer == 0].max()
    box = BOX
    top = filters.top_layer(cam_from_obj[:, :3, :3], h, up, box, 0.5, np.ones(18, bool))
    assert top.tolist() == (layer == 1).tolist()


def test_heights_rank_the_rendered_dataset(small_dataset) -> None:
    """Rendered scenes (cameras rolled up to 30 deg, noisy IMU): the brick highest in the
    world is the highest by up_cam . t, and heights follow world z within IMU noise."""
    n_checked = 0
    for truth in iter_split(small_dataset / "test"):
        cams = json.loads(
            (small_dataset / "test" / f"{truth.scene_id:06d}" / "scene_camera.json").read_text()
        )
        c = cams[str(truth.im_id)]
        cam_r_w2c = np.array(c["cam_R_w2c"]).reshape(3, 3)
        cam_t_w2c = np.array(c["cam_t_w2c"]) / 1000.0
        world_t = (truth.translations - cam_t_w2c) @ cam_r_w2c  # R^T (t - t_w2c)
        h = filters.heights(truth.translations, truth.up_cam)
        dz = world_t[:, 2][:, None] - world_t[:, 2][None]
        dh = h[:, None] - h[None]
        apart = np.abs(dz) > 0.03  # different layers
        assert np.all(np.sign(dh[apart]) == np.sign(dz[apart]))
        n_checked += 1
    assert n_checked == 20


def noisy(cam_from_obj: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Estimated poses: 5 mm and 2 degrees of error."""
    out = cam_from_obj.copy()
    for t in out:
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        t[:3, :3] = t[:3, :3] @ axis_angle(axis, np.deg2rad(rng.uniform(-2, 2)))
        t[:3, 3] += rng.uniform(-0.005, 0.005, 3)
    return out


@pytest.mark.parametrize("cam", range(5))
def test_structural_filter_keeps_the_top_corners_of_noisy_poses(cam) -> None:
    world, _ = stack_3x3x2()
    world = world.copy()
    world[:, :3, :3] = rot_z(0.6)  # the stack is not aligned with anything
    world[:, :3, 3] = world[:, :3, 3] @ rot_z(0.6).T
    world_from_cam = cameras()[cam]
    est = noisy(in_camera(world_from_cam, world), np.random.default_rng(cam))
    box = BOX
    ok, missing = filters.structural(
        est[:, :3, :3],
        est[:, :3, 3],
        up_from_imu(world_from_cam),
        box,
        np.ones(18, bool),
        tol_m=0.02,
        assume_support=True,
    )
    corners = [0, 2, 6, 8]
    expected = np.zeros(18, bool)
    expected[[9 + c for c in corners]] = True
    assert ok.tolist() == expected.tolist()
    assert missing[9 + 4].sum() == 1  # the top middle brick: only +z free
    assert not missing[:, 5].any()  # support assumed


def test_structural_filter_ignores_invalid_poses() -> None:
    world, _ = stack_3x3x2()
    world_from_cam = cameras()[1]
    est = in_camera(world_from_cam, world)
    box = BOX
    valid = np.ones(18, bool)
    valid[9 + 1] = False  # the top edge brick between corners 0 and 2 has no pose
    ok, _ = filters.structural(
        est[:, :3, :3],
        est[:, :3, 3],
        up_from_imu(world_from_cam),
        box,
        valid,
        tol_m=0.02,
        assume_support=True,
    )
    assert not ok[9 + 1]
    # it is nobody's neighbour: the corners beside it still qualify, the middle does not
    assert not ok[9 + 4]
    assert ok[[9, 9 + 2]].all()


def test_box_gaps_measure_the_space_between_posed_boxes() -> None:
    from stack_helpers import Ht, L, Wd

    from jenga_stream.geometry import make_transform

    side = make_transform(np.eye(3), [L + 0.03, 0.0, 0.0])  # 30 mm beside, along x
    into = make_transform(np.eye(3), [0.0, Wd - 0.01, 0.0])  # 10 mm into it, along y
    turned = make_transform(rot_z(np.pi / 2), [L / 2 + Wd / 2 + 0.05, 0.0, 0.0])  # 50 mm
    world = np.stack([np.eye(4), side, into, turned])
    # in any camera frame: the gaps are the boxes' own
    cam = in_camera(cameras()[2], world)
    g = filters.box_gaps(cam[:, :3, :3], cam[:, :3, 3], BOX)
    assert g == pytest.approx(g.T)
    assert np.isinf(np.diag(g)).all()
    assert g[0, 1] == pytest.approx(0.03, abs=1e-9)
    assert g[0, 2] == pytest.approx(-0.01, abs=1e-9)
    assert g[0, 3] == pytest.approx(0.05, abs=1e-9)
    # a box off the model's origin: the gap follows the box, not the origin
    shifted = type(BOX).from_vertices(np.array([[0.0, -Wd / 2, -Ht / 2], [L, Wd / 2, Ht / 2]]))
    g2 = filters.box_gaps(world[:2, :3, :3], world[:2, :3, 3], shifted)
    assert g2[0, 1] == pytest.approx(L + 0.03 - L, abs=1e-9)


def test_box_gaps_agree_with_projecting_every_corner_on_every_axis() -> None:
    """Random rotations (edge axes of every length) against the gap computed from the
    boxes' eight corners on each of the 15 axes, normalised, in the camera frame."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(7)
    off_origin = type(BOX).from_vertices(np.array([[0.0, -0.05, -0.03], [0.24, 0.065, 0.041]]))
    n = 40
    rot = Rotation.random(n, random_state=rng).as_matrix()
    t = rng.normal(0.0, 0.2, (n, 3))
    g = filters.box_gaps(rot, t, off_origin)
    pts = np.einsum("nij,kj->nki", rot, off_origin.corners) + t[:, None, :]
    for i, j in zip(*np.triu_indices(n, 1), strict=True):
        a, b = rot[i].T, rot[j].T  # rows: the boxes' axes
        axes = [*a, *b, *(np.cross(u, v) for u in a for v in b)]
        want = -np.inf
        for axis in axes:
            if np.linalg.norm(axis) < 1e-9:
                continue
            axis = axis / np.linalg.norm(axis)
            pi, pj = pts[i] @ axis, pts[j] @ axis
            want = max(want, pj.min() - pi.max(), pi.min() - pj.max())
        assert g[i, j] == pytest.approx(want, abs=1e-9)
        assert g[j, i] == pytest.approx(want, abs=1e-9)


def test_a_pose_touching_nothing_is_isolated() -> None:
    world, _ = stack_3x3x2()
    floater = world[9].copy()
    floater[0, 3] -= BOX.extents[0] + 0.15  # 150 mm off the stack's edge, in free air
    world = np.concatenate([world, floater[None]])
    cam = in_camera(cameras()[0], world)
    rot, t = cam[:, :3, :3], cam[:, :3, 3]
    valid = np.ones(19, dtype=bool)
    lone = filters.isolated(rot, t, BOX, valid, 0.05)
    assert lone.tolist() == [False] * 18 + [True]  # 5 mm joints: every brick touches one
    assert not filters.isolated(rot, t, BOX, valid, 0.2).any()  # within the gap
    # an invalid pose is nobody's neighbour, and a lone valid pose has none to touch
    only = np.zeros(19, dtype=bool)
    only[[0, 18]] = True
    assert filters.isolated(rot, t, BOX, only, 0.05).tolist() == [True] + [False] * 17 + [True]
    only[0] = False
    assert not filters.isolated(rot, t, BOX, only, 0.05).any()
    # a pose that is not finite is nobody's neighbour and not isolated itself
    t_nan = t.copy()
    t_nan[3] = np.nan
    lone = filters.isolated(rot, t_nan, BOX, valid, 0.05)
    assert lone[18] and not lone[3] and lone.sum() == 1


def test_a_pose_sunk_into_a_better_one_is_its_duplicate() -> None:
    """In rank order: B sits 20 mm above A (51 of 71 mm inside it: the same brick), C 45
    mm above A (26 mm inside A, 46 mm inside the duplicate B: kept, B is no reference),
    D beside A, 20 mm into it (two bricks whose poses err), E turned on A's centre."""
    from stack_helpers import Ht, Wd

    from jenga_stream.geometry import make_transform

    world = np.stack(
        [
            np.eye(4),
            make_transform(np.eye(3), [0.0, 0.0, 0.02]),
            make_transform(np.eye(3), [0.0, 0.0, 0.045]),
            make_transform(np.eye(3), [0.0, Wd - 0.02, 0.0]),
            make_transform(rot_z(np.pi / 2), [0.0, 0.0, 0.0]),
        ]
    )
    cam = in_camera(cameras()[1], world)
    rot, t = cam[:, :3, :3], cam[:, :3, 3]
    half = 0.5 * Ht
    assert filters.duplicates(rot, t, BOX, half).tolist() == [-1, 0, -1, -1, 0]
    # the first pose is never a duplicate; a deeper limit keeps B, a shallow one takes D
    assert filters.duplicates(rot[::-1], t[::-1], BOX, half)[-1] == 0  # A after E: A goes
    assert filters.duplicates(rot, t, BOX, 0.06).tolist() == [-1, -1, -1, -1, 0]
    assert filters.duplicates(rot, t, BOX, 0.01)[3] == 0
    assert filters.duplicates(rot[:1], t[:1], BOX, half).tolist() == [-1]
