"""Accelerometer convention and the camera-IMU extrinsic.

Convention (SPEC section 2):
    An accelerometer measures specific force. At rest it reads +g pointing UP:
    a level D435i reads about (0, -9.8, 0) in its optical-like frame (y down).
    So ``up_imu = a / |a|`` and ``up_cam = R_cam_from_imu @ up_imu``. The height
    of a camera-frame point p is ``h = up_cam . p`` (larger = higher).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from jenga_stream.geometry import make_transform, rotation_from_rpy

F64 = NDArray[np.float64]

WORLD_UP: F64 = np.array([0.0, 0.0, 1.0])


def d435i_cam_from_imu(rpy_deg: tuple[float, float, float], t_m: tuple[float, float, float]) -> F64:
    """A D435i-like ``cam_from_imu``: IMU axes roughly aligned with the colour optical frame."""
    return make_transform(rotation_from_rpy(*np.deg2rad(rpy_deg)), t_m)


def up_in_camera(acc_imu: ArrayLike, cam_from_imu: ArrayLike) -> F64:
    """Unit up-vector in the camera frame from one accelerometer reading (IMU frame)."""
    a = np.asarray(acc_imu, dtype=np.float64).reshape(3)
    norm = float(np.linalg.norm(a))
    if not np.isfinite(norm) or norm < 1e-6:
        raise ValueError(f"accelerometer reading {a.tolist()} has no direction")
    return np.asarray(cam_from_imu, dtype=np.float64)[:3, :3] @ (a / norm)


def static_specific_force(
    world_from_cam: ArrayLike, cam_from_imu: ArrayLike, gravity: float
) -> F64:
    """Noise-free accelerometer reading (IMU frame) of a sensor at rest: +g up."""
    world_from_imu = np.asarray(world_from_cam, dtype=np.float64) @ np.asarray(
        cam_from_imu, dtype=np.float64
    )
    return world_from_imu[:3, :3].T @ (gravity * WORLD_UP)
