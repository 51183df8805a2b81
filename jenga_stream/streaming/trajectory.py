"""A flange camera's motion around a stack, and the IMU it would feel.

The trajectory is analytic in time: an approach from far and low to a hover
pose above the stack (minimum-jerk blend), then hovering with the small
motions of an arm holding still (slow sway, roll wobble, a slow orbit, all
running from the start). Peak acceleration of the approach is about
1 m/s^2, as an arm moving 0.8 m in 2 s.
Derivatives for the IMU are central differences of that function.

IMU model (SPEC section 2): specific force f = R_imu_from_world (a + g z_up),
i.e. +g UP at rest; gyro = angular velocity of the IMU frame in the IMU frame.
White noise per sample and a constant bias per run.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from jenga_stream.geometry import look_at

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class TrajectoryConfig:
    approach_s: float = 2.0
    start_distance_m: float = 2.1
    hover_distance_m: float = 1.3
    start_elevation_deg: float = 35.0
    hover_elevation_deg: float = 65.0
    orbit_deg_per_s: float = 4.0  # slow drift of the azimuth while hovering
    sway_m: float = 0.02  # amplitude of the hover sway
    sway_hz: float = 0.35
    roll_deg: float = 12.0  # flange roll amplitude
    roll_hz: float = 0.15


@dataclass(frozen=True)
class ImuNoise:
    rate_hz: float = 200.0
    gravity: float = 9.80665
    acc_noise: float = 0.02  # m/s^2 per sample
    acc_bias: float = 0.03  # m/s^2 per axis (1 sigma of the constant bias)
    gyro_noise: float = 0.002  # rad/s per sample
    gyro_bias: float = 0.003  # rad/s per axis


def _min_jerk(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s**3 * (10 - 15 * s + 6 * s * s)


class Trajectory:
    """``world_from_cam(t)`` for t in seconds from the start (world: z up)."""

    def __init__(
        self, centre: np.ndarray, azimuth_rad: float, cfg: TrajectoryConfig | None = None
    ) -> None:
        self.centre = np.asarray(centre, dtype=np.float64)
        self.azimuth = float(azimuth_rad)
        self.cfg = cfg or TrajectoryConfig()

    def world_from_cam(self, t: float) -> F64:
        c = self.cfg
        s = _min_jerk(t / c.approach_s)
        dist = c.start_distance_m + (c.hover_distance_m - c.start_distance_m) * s
        elev = np.deg2rad(
            c.start_elevation_deg + (c.hover_elevation_deg - c.start_elevation_deg) * s
        )
        # orbit and sway run from t = 0: every term is smooth (the min-jerk blend has zero
        # velocity and acceleration at both ends), so the IMU sees no impulses
        az = self.azimuth + np.deg2rad(c.orbit_deg_per_s) * t
        eye = self.centre + dist * np.array(
            [np.cos(elev) * np.cos(az), np.cos(elev) * np.sin(az), np.sin(elev)]
        )
        w = 2 * np.pi * c.sway_hz
        eye = eye + c.sway_m * np.array(
            [np.sin(w * t), np.sin(1.3 * w * t + 1.0), 0.5 * np.sin(0.7 * w * t + 2.0)]
        )
        target = self.centre + 0.5 * c.sway_m * np.array(
            [np.sin(0.9 * w * t + 0.5), np.cos(1.1 * w * t), 0.0]
        )
        roll = np.deg2rad(c.roll_deg) * np.sin(2 * np.pi * c.roll_hz * t)
        return look_at(eye, target, roll=float(roll))


def _rotvec(r: F64) -> F64:
    """Rotation vector of a rotation matrix (small and medium angles)."""
    cos = np.clip((np.trace(r) - 1) / 2, -1.0, 1.0)
    angle = float(np.arccos(cos))
    v = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    if angle < 1e-9:
        return v / 2
    return v * angle / (2 * np.sin(angle))


def imu_truth(traj: Trajectory, cam_from_imu: np.ndarray, t: float, g: float) -> tuple[F64, F64]:
    """Noise-free (specific force, angular velocity) of the IMU at time t, IMU frame."""
    h = 2e-3

    def world_from_imu(tt: float) -> F64:
        return traj.world_from_cam(tt) @ np.asarray(cam_from_imu)

    prev, now, nxt = world_from_imu(t - h), world_from_imu(t), world_from_imu(t + h)
    acc_world = (nxt[:3, 3] - 2 * now[:3, 3] + prev[:3, 3]) / (h * h)
    f = now[:3, :3].T @ (acc_world + np.array([0.0, 0.0, g]))
    omega = _rotvec(prev[:3, :3].T @ nxt[:3, :3]) / (2 * h)
    return f, omega


class ImuSimulator:
    """Samples at ``rate_hz`` on a fixed grid from t = 0, with noise and a per-run bias."""

    def __init__(
        self, traj: Trajectory, cam_from_imu: np.ndarray, noise: ImuNoise, seed: int
    ) -> None:
        self.traj, self.cam_from_imu, self.noise = traj, np.asarray(cam_from_imu), noise
        self.rng = np.random.default_rng(seed)
        self.acc_bias = self.rng.normal(0.0, noise.acc_bias, 3)
        self.gyro_bias = self.rng.normal(0.0, noise.gyro_bias, 3)
        self.next_index = 0

    def until(self, t_s: float) -> tuple[NDArray[np.int64], F64, F64]:
        """All samples with time <= t_s not yet returned: (t_ns, acc, gyro)."""
        n = self.noise
        period = 1.0 / n.rate_hz
        last = int(np.floor(t_s / period + 1e-9))
        idx = np.arange(self.next_index, last + 1)
        self.next_index = max(self.next_index, last + 1)
        t_ns = np.round(idx * period * 1e9).astype(np.int64)
        acc = np.zeros((len(idx), 3))
        gyro = np.zeros((len(idx), 3))
        for j, i in enumerate(idx):
            f, w = imu_truth(self.traj, self.cam_from_imu, i * period, n.gravity)
            acc[j] = f + self.acc_bias + self.rng.normal(0.0, n.acc_noise, 3)
            gyro[j] = w + self.gyro_bias + self.rng.normal(0.0, n.gyro_noise, 3)
        return t_ns, acc, gyro
