"""The gravity estimate handed to the pipeline (the filter that makes it: issue 7).

``up_cam`` is the unit up-vector in the camera frame (specific force
direction, SPEC section 2). ``valid=False`` means the estimate must not be
trusted (no IMU, motion, saturation, ...); the height-based filters then
report themselves unavailable instead of guessing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class GravityEstimate:
    up_cam: NDArray[np.float64]  # (3,) unit, camera frame
    valid: bool = True
    sigma_rad: float = 0.0  # 1-sigma angular uncertainty of up_cam
    reason: str = ""  # why it is invalid, when it is

    @staticmethod
    def from_up(up_cam: np.ndarray, *, sigma_rad: float = 0.0) -> GravityEstimate:
        up = np.asarray(up_cam, dtype=np.float64).reshape(3)
        norm = float(np.linalg.norm(up))
        if not np.isfinite(norm) or norm < 1e-9:
            return GravityEstimate(np.full(3, np.nan), False, np.inf, "up-vector has no direction")
        return GravityEstimate(up / norm, True, sigma_rad)

    @property
    def usable_up(self) -> NDArray[np.float64] | None:
        """The up-vector when it can be trusted, else None."""
        return self.up_cam if self.valid and bool(np.all(np.isfinite(self.up_cam))) else None


@dataclass(frozen=True)
class GravityConfig:
    """Noise model and gates of :class:`GravityFilter` (defaults: a D435i-class IMU)."""

    g: float = 9.81
    # accelerometer direction noise per sample, m/s^2: sensor noise plus the vibration
    # and unmodelled motion of an arm (larger than the datasheet on purpose)
    acc_noise: float = 0.3
    gyro_noise: float = 0.003  # rad/s per sample, 1 sigma
    gyro_bias: float = 0.005  # rad/s, bound of the uncalibrated bias (drift of the estimate)
    gate_acc: float = 0.5  # |‖a‖ - g| above this (m/s^2): moving, the accelerometer is ignored
    gate_gyro: float = 1.0  # rad/s above this: turning fast, the accelerometer is ignored
    # innovation (angle between prediction and a/|a|) beyond max(gate_deg, gate_sigma x the
    # prediction's sigma): a lateral acceleration, ignored
    gate_deg: float = 2.0
    gate_sigma: float = 3.0
    acc_range: float = 39.2  # m/s^2 per axis (+-4 g): at the range the reading is saturated
    gyro_range: float = 34.9  # rad/s per axis (+-2000 deg/s)
    max_sigma_deg: float = 3.0  # less certain than this: invalid
    max_gap_s: float = 0.5  # no IMU sample for this long before the image: invalid


class GravityFilter:
    """Up-vector in the IMU frame, gyro-propagated and accelerometer-corrected.

    State: unit up ``u`` (IMU frame) and the variance ``p`` (rad^2) of its angle.
    Gyro: a world-fixed vector seen from the rotating body turns by -omega dt,
    and ``p`` grows by the gyro noise and bias. Accelerometer: while the sensor
    is nearly unaccelerated (‖a‖ close to g, slow rotation) its direction is a
    measurement of ``u`` whose noise grows with |‖a‖ - g|; it is fused by a
    scalar Kalman step along the great circle. Non-finite, zero and saturated
    samples are dropped and counted (``faults``).
    """

    def __init__(self, cfg: GravityConfig | None = None) -> None:
        self.cfg = cfg or GravityConfig()
        self.u: NDArray[np.float64] | None = None
        self.p = np.inf
        self.t_ns: int | None = None
        self.faults: dict[str, int] = {}
        self.accepted = 0
        self.gated = 0

    def _fault(self, why: str) -> None:
        self.faults[why] = self.faults.get(why, 0) + 1

    def update(self, t_ns: np.ndarray, acc: np.ndarray, gyro: np.ndarray) -> None:
        """Feed samples in time order (older or repeated stamps are dropped as faults)."""
        c = self.cfg
        for t, a, w in zip(np.asarray(t_ns), np.asarray(acc), np.asarray(gyro), strict=True):
            t = int(t)
            if self.t_ns is not None and t <= self.t_ns:
                self._fault("timestamp not increasing")
                continue
            w_ok = bool(np.all(np.isfinite(w))) and bool(np.all(np.abs(w) < c.gyro_range))
            if self.u is not None and self.t_ns is not None:
                dt = (t - self.t_ns) * 1e-9
                if not w_ok:
                    self._fault("gyro non-finite or saturated")
                    w_use = np.zeros(3)
                    drift = c.gate_gyro * dt  # unknown rotation: assume up to the gate rate
                else:
                    w_use = np.asarray(w, dtype=np.float64)
                    drift = c.gyro_bias * dt  # a bias is coherent: its error adds linearly
                self.u = _rotate(self.u, -w_use * dt)
                self.p = (np.sqrt(self.p) + drift) ** 2 + (c.gyro_noise * dt) ** 2
            self.t_ns = t
            self._correct(np.asarray(a, dtype=np.float64), w if w_ok else None)

    def _correct(self, a: NDArray[np.float64], w: np.ndarray | None) -> None:
        c = self.cfg
        if not np.all(np.isfinite(a)):
            self._fault("accelerometer non-finite")
            return
        if np.any(np.abs(a) >= c.acc_range * 0.999):
            self._fault("accelerometer saturated")
            return
        norm = float(np.linalg.norm(a))
        if norm < 0.1 * c.g:
            self._fault("accelerometer reads ~zero")
            return
        motion = abs(norm - c.g)
        turning = w is not None and float(np.linalg.norm(w)) > c.gate_gyro
        if motion > c.gate_acc or turning:
            self.gated += 1
            return
        z = a / norm
        r = (c.acc_noise / c.g) ** 2 + (3 * motion / c.g) ** 2  # direction noise, rad^2
        if self.u is None or not np.isfinite(self.p):
            self.u, self.p = z, r
        else:
            # a lateral acceleration barely changes |a| but tilts a/|a|: the gyro-propagated
            # prediction tells it apart (the gate widens as the prediction grows uncertain)
            innovation = float(np.arccos(np.clip(self.u @ z, -1.0, 1.0)))
            if innovation > max(np.deg2rad(c.gate_deg), c.gate_sigma * np.sqrt(self.p)):
                self.gated += 1
                return
            k = self.p / (self.p + r)
            self.u = _slerp(self.u, z, k)
            self.p = (1.0 - k) * self.p
        self.accepted += 1

    def estimate(self, t_ns: int, cam_from_imu: np.ndarray) -> GravityEstimate:
        """The estimate at an image's capture time, in the camera frame."""
        c = self.cfg
        if self.u is None or self.t_ns is None:
            return GravityEstimate(np.full(3, np.nan), False, np.inf, "no still IMU sample yet")
        gap = (int(t_ns) - self.t_ns) * 1e-9
        p = self.p + (c.gyro_bias * max(gap, 0.0)) ** 2
        sigma = float(np.sqrt(p))
        up = np.asarray(cam_from_imu, dtype=np.float64)[:3, :3] @ self.u
        if gap > c.max_gap_s:
            return GravityEstimate(up, False, sigma, f"IMU silent for {gap:.2f} s")
        if sigma > np.deg2rad(c.max_sigma_deg):
            return GravityEstimate(up, False, sigma, f"uncertain ({np.rad2deg(sigma):.1f} deg)")
        return GravityEstimate(up, True, sigma)


def _rotate(v: NDArray[np.float64], rotvec: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rodrigues: v rotated by the rotation vector."""
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-12:
        return v
    k = rotvec / angle
    out = v * np.cos(angle) + np.cross(k, v) * np.sin(angle) + k * (k @ v) * (1 - np.cos(angle))
    return out / np.linalg.norm(out)


def _slerp(a: NDArray[np.float64], b: NDArray[np.float64], s: float) -> NDArray[np.float64]:
    """Unit vector a fraction s of the way from a to b along the great circle."""
    dot = float(np.clip(a @ b, -1.0, 1.0))
    theta = np.arccos(dot)
    if theta < 1e-9:
        return b
    out = (np.sin((1 - s) * theta) * a + np.sin(s * theta) * b) / np.sin(theta)
    return out / np.linalg.norm(out)
