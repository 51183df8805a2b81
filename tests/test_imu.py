import numpy as np
import pytest

from jenga_stream.geometry import invert, look_at, make_transform, rotation_from_rpy
from jenga_stream.imu import d435i_cam_from_imu, static_specific_force, up_in_camera


def test_level_camera_reads_plus_g_along_minus_y() -> None:
    # camera looking horizontally (optical y = down), IMU axes = camera axes
    world_from_cam = look_at([0, 0, 1.0], [1.0, 0, 1.0])
    acc = static_specific_force(world_from_cam, np.eye(4), 9.81)
    assert np.allclose(acc, [0, -9.81, 0], atol=1e-9)


@pytest.mark.parametrize("seed", range(5))
def test_up_from_accelerometer_is_world_up_in_camera_frame(seed: int) -> None:
    rng = np.random.default_rng(seed)
    world_from_cam = make_transform(
        rotation_from_rpy(*rng.uniform(-np.pi, np.pi, 3)), rng.normal(size=3)
    )
    cam_from_imu = make_transform(
        rotation_from_rpy(*rng.uniform(-0.5, 0.5, 3)), rng.normal(size=3) * 0.02
    )
    acc = static_specific_force(world_from_cam, cam_from_imu, 9.81)
    up_cam = invert(world_from_cam)[:3, :3] @ np.array([0, 0, 1.0])
    assert np.allclose(up_in_camera(acc, cam_from_imu), up_cam, atol=1e-12)
    # the paper's literal reading (gravity vector, pointing down) would give the opposite
    assert np.allclose(up_in_camera(-acc, cam_from_imu), -up_cam, atol=1e-12)


def test_d435i_extrinsic_is_small() -> None:
    t = d435i_cam_from_imu((0.3, -0.4, 0.25), (-0.02, -0.005, -0.012))
    angle = np.degrees(np.arccos((np.trace(t[:3, :3]) - 1) / 2))
    assert 0.1 < angle < 1.0
    with pytest.raises(ValueError, match="no direction"):
        up_in_camera([0, 0, 0], t)
