import numpy as np
import pytest

from jenga_stream.geometry import (
    axis_angle,
    invert,
    look_at,
    make_transform,
    project,
    rotation_angle,
    transform_points,
)


def test_invert_round_trip() -> None:
    t = make_transform(axis_angle([1, 2, 3], 0.7), [0.1, -0.2, 0.3])
    assert np.allclose(invert(t) @ t, np.eye(4))
    p = np.array([[0.3, 0.1, -0.5]])
    assert np.allclose(transform_points(invert(t), transform_points(t, p)), p)


def test_project_opencv_pixel_centres() -> None:
    k = np.array([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]])
    # the optical axis hits the principal point; +x right, +y down
    uv = project(k, [[0, 0, 1.0], [0.1, 0, 1.0], [0, 0.1, 2.0]])
    assert np.allclose(uv, [[320, 240], [380, 240], [320, 270]])
    with pytest.raises(ValueError, match="behind"):
        project(k, [[0, 0, -1.0]])


def test_look_at_points_optical_axis_at_target_with_world_up_on_top() -> None:
    eye, target = np.array([1.0, -2.0, 1.5]), np.array([0.1, 0.2, 0.3])
    world_from_cam = look_at(eye, target)
    z = world_from_cam[:3, 2]
    assert np.allclose(z, (target - eye) / np.linalg.norm(target - eye))
    # image "up" is -y: it must point upwards in the world, and x must be level
    assert world_from_cam[2, 1] < 0
    assert abs(world_from_cam[2, 0]) < 1e-12
    assert np.isclose(np.linalg.det(world_from_cam[:3, :3]), 1.0)


def test_look_at_roll_turns_about_optical_axis() -> None:
    a = look_at([1.0, 1.0, 1.0], [0, 0, 0])
    b = look_at([1.0, 1.0, 1.0], [0, 0, 0], roll=0.4)
    assert np.allclose(a[:3, 2], b[:3, 2])
    assert np.isclose(rotation_angle(a[:3, :3].T @ b[:3, :3]), 0.4)


def test_quaternion_xyzw_round_trip_and_order() -> None:
    from jenga_stream.geometry import axis_angle, matrix_from_quat_xyzw, quat_xyzw

    # 90 deg about z: (0, 0, sin 45, cos 45) in x, y, z, w order
    assert np.allclose(quat_xyzw(axis_angle([0, 0, 1], np.pi / 2)), [0, 0, 2**-0.5, 2**-0.5])
    rng = np.random.default_rng(3)
    for _ in range(50):
        axis = rng.normal(size=3)
        r = axis_angle(axis / np.linalg.norm(axis), rng.uniform(0, np.pi))
        assert np.allclose(matrix_from_quat_xyzw(quat_xyzw(r)), r, atol=1e-9)


def test_vectorised_quaternions_match_scipy_up_to_sign() -> None:
    from scipy.spatial.transform import Rotation

    from jenga_stream.geometry import matrix_from_quat_xyzw, quat_xyzw, quats_xyzw

    # random rotations plus the half turns, where the trace is -1 and w = 0
    rots = np.concatenate(
        [
            Rotation.random(500, random_state=0).as_matrix(),
            np.stack([np.diag(d) for d in ([1, -1, -1], [-1, 1, -1], [-1, -1, 1])]).astype(float),
            np.eye(3)[None],
        ]
    )
    q = quats_xyzw(rots)
    assert q.shape == (len(rots), 4)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    dots = np.abs((q * Rotation.from_matrix(rots).as_quat()).sum(axis=1))
    np.testing.assert_allclose(dots, 1.0, atol=1e-12)  # the same rotation (q and -q)
    for r, qi in zip(rots[::50], q[::50], strict=True):
        np.testing.assert_allclose(matrix_from_quat_xyzw(qi), r, atol=1e-12)
    # the scalar form takes the same branch (the same sign) for every rotation
    np.testing.assert_allclose(np.stack([quat_xyzw(r) for r in rots]), q, rtol=0, atol=1e-15)
    assert quats_xyzw(np.zeros((0, 3, 3))).shape == (0, 4)
