"""Rigid transforms, projection and the camera conventions of the project.

Convention:
    - Units are metres and radians. Millimetres appear only in files (BOP) and
      are converted at the file boundary (``jenga_stream.dataset.bop``).
    - A transform is named ``dst_from_src`` and is a 4x4 homogeneous matrix:
      ``p_dst = dst_from_src @ p_src``.
    - Camera frame: OpenCV optical (x right, y down, z forward). A pixel centre
      is at integer coordinates: pixel (u=0, v=0) covers [-0.5, 0.5]^2.
    - pyrender (OpenGL) cameras look down -z with y up and put pixel j's centre
      at j + 0.5; :data:`CV_FROM_GL` and :func:`gl_principal_point` convert.
    - World frame of the synthetic scenes: z up, floor at z = 0.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

F64 = NDArray[np.float64]

#: Rotation from the OpenGL camera frame (x right, y up, z back) to OpenCV's.
CV_FROM_GL: F64 = np.diag([1.0, -1.0, -1.0, 1.0])


def make_transform(rotation: ArrayLike, translation: ArrayLike) -> F64:
    """4x4 transform from a 3x3 rotation and a 3-vector translation."""
    out = np.eye(4)
    out[:3, :3] = np.asarray(rotation, dtype=np.float64).reshape(3, 3)
    out[:3, 3] = np.asarray(translation, dtype=np.float64).reshape(3)
    return out


def invert(transform: ArrayLike) -> F64:
    """Inverse of a rigid 4x4 transform (no general matrix inverse)."""
    t = np.asarray(transform, dtype=np.float64)
    rot_t = t[:3, :3].T
    return make_transform(rot_t, -rot_t @ t[:3, 3])


def transform_points(transform: ArrayLike, points: ArrayLike) -> F64:
    """Apply a 4x4 transform to (N, 3) points."""
    t = np.asarray(transform, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return p @ t[:3, :3].T + t[:3, 3]


def project(camera_matrix: ArrayLike, points_cam: ArrayLike) -> F64:
    """Pinhole projection of (N, 3) camera-frame points to (N, 2) OpenCV pixels."""
    k = np.asarray(camera_matrix, dtype=np.float64)
    p = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
    z = p[:, 2:3]
    if np.any(z <= 0):
        raise ValueError("project: points at or behind the camera plane (z <= 0)")
    uv = p[:, :2] / z
    return np.stack([k[0, 0] * uv[:, 0] + k[0, 2], k[1, 1] * uv[:, 1] + k[1, 2]], axis=1)


def gl_principal_point(camera_matrix: ArrayLike) -> tuple[float, float]:
    """(cx, cy) to give pyrender so its pixels agree with OpenCV's (+0.5 shift)."""
    k = np.asarray(camera_matrix, dtype=np.float64)
    return float(k[0, 2]) + 0.5, float(k[1, 2]) + 0.5


def axis_angle(axis: ArrayLike, angle: float) -> F64:
    """3x3 rotation about a unit axis by ``angle`` radians (Rodrigues)."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    x, y, z = a
    skew = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + np.sin(angle) * skew + (1.0 - np.cos(angle)) * (skew @ skew)


def rot_z(angle: float) -> F64:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_from_rpy(roll: float, pitch: float, yaw: float) -> F64:
    """R = Rz(yaw) @ Ry(pitch) @ Rx(roll) (extrinsic x-y-z), radians."""
    return (
        axis_angle([0.0, 0.0, 1.0], yaw)
        @ axis_angle([0.0, 1.0, 0.0], pitch)
        @ axis_angle([1.0, 0.0, 0.0], roll)
    )


def look_at(eye: ArrayLike, target: ArrayLike, *, roll: float = 0.0) -> F64:
    """``world_from_cam`` (OpenCV optical) for a camera at ``eye`` looking at ``target``.

    With ``roll = 0`` the image's "up" (-y) is as close as possible to world +z;
    ``roll`` then rotates the camera about its optical axis.
    """
    eye_v = np.asarray(eye, dtype=np.float64)
    z_axis = np.asarray(target, dtype=np.float64) - eye_v
    z_axis /= np.linalg.norm(z_axis)
    world_up = np.array([0.0, 0.0, 1.0])
    if abs(float(z_axis @ world_up)) > 0.999:  # looking straight down or up
        world_up = np.array([0.0, 1.0, 0.0])
    x_axis = np.cross(z_axis, world_up)
    x_axis /= np.linalg.norm(x_axis)
    y_axis = np.cross(z_axis, x_axis)
    rot = np.stack([x_axis, y_axis, z_axis], axis=1) @ axis_angle([0.0, 0.0, 1.0], roll)
    return make_transform(rot, eye_v)


def rotation_angle(rotation: ArrayLike) -> float:
    """Angle in radians of a 3x3 rotation."""
    r = np.asarray(rotation, dtype=np.float64)
    return float(np.arccos(np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)))


def quat_xyzw(rotation: ArrayLike) -> F64:
    """Unit quaternion (x, y, z, w) — the ROS / Foxglove / Rerun order — of a rotation matrix.

    The same branches as :func:`quats_xyzw`, in scalar arithmetic: the sinks call this a
    few dozen times a frame, where the vectorised form costs ~0.2 ms a call."""
    rows = np.asarray(rotation, dtype=np.float64)[:3, :3].tolist()
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = rows
    trace = m00 + m11 + m22
    diag = (1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22)
    if trace > 0:
        q = (m21 - m12, m02 - m20, m10 - m01, 1 + trace)
    elif diag[0] >= diag[1] and diag[0] >= diag[2]:
        q = (diag[0], m01 + m10, m02 + m20, m21 - m12)
    elif diag[1] >= diag[2]:
        q = (m01 + m10, diag[1], m12 + m21, m02 - m20)
    else:
        q = (m02 + m20, m12 + m21, diag[2], m10 - m01)
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return np.array([q[0] / n, q[1] / n, q[2] / n, q[3] / n])


def quats_xyzw(rotations: ArrayLike) -> F64:
    """(N, 3, 3) rotations -> (N, 4) unit quaternions (x, y, z, w), vectorised.

    Shepperd's method: w from the trace when it is positive (then w > 0), else the
    largest of x, y, z from the diagonal (that one > 0); the rest from off-diagonals.
    """
    r = np.asarray(rotations, dtype=np.float64).reshape(-1, 3, 3)
    m00, m01, m02 = r[:, 0, 0], r[:, 0, 1], r[:, 0, 2]
    m10, m11, m12 = r[:, 1, 0], r[:, 1, 1], r[:, 1, 2]
    m20, m21, m22 = r[:, 2, 0], r[:, 2, 1], r[:, 2, 2]
    # 4x^2, 4y^2, 4z^2, 4w^2 and, for each largest component, 4 * that component * q
    diag = np.stack([1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], axis=1)
    trace = m00 + m11 + m22
    cand = np.stack(
        [
            np.stack([diag[:, 0], m01 + m10, m02 + m20, m21 - m12], axis=1),
            np.stack([m01 + m10, diag[:, 1], m12 + m21, m02 - m20], axis=1),
            np.stack([m02 + m20, m12 + m21, diag[:, 2], m10 - m01], axis=1),
            np.stack([m21 - m12, m02 - m20, m10 - m01, 1 + trace], axis=1),
        ],
        axis=1,
    )
    # ties between diagonal entries: the first of x, y, z (either is exact)
    k = np.where(trace > 0, 3, np.argmax(diag, axis=1))
    q = cand[np.arange(len(r)), k]
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def matrix_from_quat_xyzw(q: ArrayLike) -> F64:
    """Rotation matrix of a quaternion given as (x, y, z, w)."""
    x, y, z, w = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
