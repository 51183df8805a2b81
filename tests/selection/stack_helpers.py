"""A two-layer 3x3 stack, tilted cameras and the IMU reading they see (shared by tests)."""

import numpy as np

from jenga_stream.geometry import invert, look_at, make_transform
from jenga_stream.imu import d435i_cam_from_imu, static_specific_force, up_in_camera
from jenga_stream.selection.filters import ObjectBox

L, Wd, Ht = 0.240, 0.115, 0.071
CAM_FROM_IMU = d435i_cam_from_imu((0.5, -0.3, 0.2), (0.01, 0.0, 0.0))


def stack_3x3x2() -> tuple[np.ndarray, np.ndarray]:
    """world_from_obj (18, 4, 4) of two 3x3 layers (joints 5 mm) and the layer index."""
    poses, layer = [], []
    for z_i in range(2):
        for ix in range(3):
            for iy in range(3):
                t = [(ix - 1) * (L + 0.005), (iy - 1) * (Wd + 0.005), Ht / 2 + z_i * (Ht + 0.002)]
                poses.append(make_transform(np.eye(3), t))
                layer.append(z_i)
    return np.stack(poses), np.array(layer)


def cameras() -> list[np.ndarray]:
    """world_from_cam of tilted cameras: low and high elevations, rolls up to upside down."""
    out = []
    for eye, roll in [
        ([1.2, -0.3, 0.6], 0.0),
        ([0.4, 0.9, 1.1], 0.7),
        ([-0.8, -0.8, 0.9], -1.2),
        ([0.1, 0.2, 1.6], 2.0),
        ([-1.4, 0.5, 0.35], np.pi),
    ]:
        out.append(look_at(eye, [0.05, 0.0, 0.05], roll=roll))
    return out


def up_from_imu(world_from_cam: np.ndarray) -> np.ndarray:
    acc = static_specific_force(world_from_cam, CAM_FROM_IMU, 9.81)
    return up_in_camera(acc, CAM_FROM_IMU)


def in_camera(world_from_cam: np.ndarray, world_from_obj: np.ndarray) -> np.ndarray:
    return np.einsum("ij,njk->nik", invert(world_from_cam), world_from_obj)


BOX = ObjectBox.from_vertices(np.array([[-L / 2, -Wd / 2, -Ht / 2], [L / 2, Wd / 2, Ht / 2]]))
