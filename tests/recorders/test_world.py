"""The 3D frame both sinks draw in: z along trusted gravity (else image up), x along the
bricks' rows, the origin at the median brick horizontally and the camera vertically."""

from types import SimpleNamespace

import numpy as np

from jenga_stream.geometry import invert, look_at, make_transform, rot_z
from jenga_stream.gravity import GravityEstimate
from recorders.world import CAMERA_UP, centred_box, world_frame

WORLD_FROM_CAM = look_at([0.3, -0.9, 0.8], [0.0, 0.0, 0.05])
UP = WORLD_FROM_CAM[:3, :3].T @ np.array([0.0, 0.0, 1.0])
BOX = centred_box((0.24, 0.115, 0.071))


def result_of(poses: np.ndarray, ok: np.ndarray) -> object:
    """What world_frame reads of a FrameResult: its poses and which succeeded."""
    return SimpleNamespace(poses=SimpleNamespace(cam_from_obj=poses, ok=ok))


def test_z_is_up_the_origin_the_median_brick_and_z_the_height() -> None:
    cam_from_world = invert(WORLD_FROM_CAM)
    bricks = [(-0.3, 0.1, 0.0355), (0.3, 0.1, 0.0355), (0.0, -0.2, 0.0355)]
    poses = np.stack([cam_from_world @ make_transform(rot_z(0.4), t) for t in bricks])
    poses_bad = np.concatenate([poses, np.full((1, 4, 4), np.nan)])  # a failed pose
    ok = np.array([True, True, True, False])
    world = world_frame(result_of(poses_bad, ok), GravityEstimate.from_up(UP), BOX)  # type: ignore[arg-type]
    r = world.world_from_cam
    assert world.up_from_gravity
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(r @ UP, [0, 0, 1], atol=1e-12)
    centres, rot = world.to_world(poses)
    np.testing.assert_allclose(np.median(centres[:, :2], axis=0), 0.0, atol=1e-12)
    np.testing.assert_allclose(centres[:, 2], poses[:, :3, 3] @ UP, atol=1e-12)  # height
    # x follows the bricks' long axis (yawed 0.4 rad in the world), modulo 90 degrees
    long_axis = rot[:, :, 0]
    assert np.allclose(np.abs(long_axis[:, 0]), 1.0, atol=1e-9) or np.allclose(
        np.abs(long_axis[:, 1]), 1.0, atol=1e-9
    )
    np.testing.assert_allclose(world.camera_position[2], 0.0, atol=1e-12)


def test_without_trusted_gravity_image_up_stands_in() -> None:
    untrusted = GravityEstimate(UP, False, 0.5, "IMU silent")
    for g in (untrusted, GravityEstimate.unknown("no IMU"), None):
        world = world_frame(None, g, BOX)
        assert not world.up_from_gravity
        np.testing.assert_allclose(world.world_from_cam @ CAMERA_UP, [0, 0, 1], atol=1e-12)
        np.testing.assert_allclose(world.camera_position, 0.0)
