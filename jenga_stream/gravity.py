"""The gravity estimate handed to the pipeline (the filter that makes it: issue 7).

``up_cam`` is the unit up-vector in the camera frame (specific force
direction, SPEC section 2). ``valid=False`` means the estimate must not be
trusted (no IMU, motion, saturation, ...); the height-based filters then
report themselves unavailable instead of guessing.
"""

from __future__ import annotations

import math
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
            return GravityEstimate.unknown("up-vector has no direction")
        return GravityEstimate(up / norm, True, sigma_rad)

    @staticmethod
    def unknown(reason: str) -> GravityEstimate:
        """No estimate at all (no direction), and why."""
        return GravityEstimate(np.full(3, np.nan), False, math.inf, reason)

    @property
    def usable_up(self) -> NDArray[np.float64] | None:
        """The up-vector when it can be trusted, else None."""
        return self.up_cam if self.valid and bool(np.all(np.isfinite(self.up_cam))) else None


@dataclass(frozen=True)
class GravityConfig:
    """Noise model and gates of :class:`GravityFilter` (defaults: a D435i-class IMU)."""

    g: float = 9.81
    acc_noise: float = 0.05  # accelerometer white noise per sample, m/s^2
    gyro_noise: float = 0.003  # rad/s per sample, 1 sigma
    gyro_bias: float = 0.005  # rad/s, bound of the uncalibrated bias (drift of the estimate)
    gate_acc: float = 0.5  # |‖a‖ - g| above this (m/s^2): moving, the accelerometer is ignored
    gate_gyro: float = 1.0  # rad/s above this: turning fast, the accelerometer is ignored
    # innovation (angle between prediction and a/|a|) beyond max(gate_deg, gate_sigma x the
    # prediction's sigma): a lateral acceleration, ignored
    gate_deg: float = 20.0
    gate_sigma: float = 3.0
    rate_hz: float = 200.0  # nominal IMU rate (weighs correlated motion, below)
    motion_corr_s: float = 0.5  # correlation time of an arm's sway / vibration
    rejection_s: float = 2.0  # every sample rejected this long: restart from the accelerometer
    prior_motion_deg: float = 0.0  # sway assumed before the innovations have shown any
    acc_range: float = 39.2  # m/s^2 per axis (+-4 g): at the range the reading is saturated
    gyro_range: float = 34.9  # rad/s per axis (+-2000 deg/s)
    max_sigma_deg: float = 3.0  # less certain than this: invalid
    max_gap_s: float = 0.5  # no IMU sample for this long before the image: invalid


class GravityFilter:
    """Up-vector in the IMU frame, gyro-propagated and accelerometer-corrected.

    State: unit up ``u`` (IMU frame) and the variance ``p`` (rad^2) of its angle.
    Gyro: a world-fixed vector seen from the rotating body turns by -omega dt;
    ``p`` grows with the gyro bias bound (coherent: the sigma adds linearly)
    and noise. Accelerometer: while ‖a‖ is close to g and the rotation slow,
    a/‖a‖ measures ``u``; a scalar Kalman step along the great circle fuses it.
    Its noise is the white sensor noise plus the arm's own sway, estimated
    online from the innovations and weighted by its correlation time, so a
    shaking arm leans on the gyro. Innovations beyond the gate (lateral
    accelerations) are rejected; when every sample has been rejected for
    ``rejection_s`` while the accelerometer agreed with itself, the prediction is
    the one that is wrong (started during motion) and the filter restarts from
    the accelerometer. Non-finite, zero and saturated samples are dropped and
    counted in ``faults``. Pure-python float math: ~20 us per sample.
    """

    def __init__(self, cfg: GravityConfig | None = None) -> None:
        self.cfg = cfg or GravityConfig()
        self.u: tuple[float, float, float] | None = None
        self.p = math.inf
        self.t_ns: int | None = None
        self.faults: dict[str, int] = {}
        self.accepted = 0
        self.gated = 0
        self.restarts = 0
        # EMA of the squared innovation (rad^2); the prior says "an arm may be moving"
        self.innov2 = math.radians(self.cfg.prior_motion_deg) ** 2
        self._zmean = (0.0, 0.0, 0.0)  # EMA of a/|a|: the accelerometer's own consistency
        self._last_accept = 0

    @property
    def up_imu(self) -> NDArray[np.float64] | None:
        return None if self.u is None else np.array(self.u)

    def _fault(self, why: str) -> None:
        self.faults[why] = self.faults.get(why, 0) + 1

    def update(self, t_ns: np.ndarray, acc: np.ndarray, gyro: np.ndarray) -> None:
        """Feed samples in time order (older or repeated stamps are dropped as faults)."""
        c = self.cfg
        ts = np.asarray(t_ns).tolist()
        accs = np.asarray(acc, dtype=np.float64).reshape(-1, 3).tolist()
        gyros = np.asarray(gyro, dtype=np.float64).reshape(-1, 3).tolist()
        for t, a, w in zip(ts, accs, gyros, strict=True):
            t = int(t)
            if self.t_ns is not None and t <= self.t_ns:
                self._fault("timestamp not increasing")
                continue
            w_ok = all(math.isfinite(v) and abs(v) < c.gyro_range for v in w)
            if not w_ok:  # counted even before the first usable accelerometer reading
                self._fault("gyro non-finite or saturated")
            if self.u is not None and self.t_ns is not None:
                dt = (t - self.t_ns) * 1e-9
                if w_ok:
                    self.u = _rotate(self.u, -w[0] * dt, -w[1] * dt, -w[2] * dt)
                    drift = c.gyro_bias * dt
                else:  # unknown rotation: assume up to the gate rate
                    drift = c.gate_gyro * dt
                self.p = (math.sqrt(self.p) + drift) ** 2 + (c.gyro_noise * dt) ** 2
            self.t_ns = t
            self._correct(a, w if w_ok else None)

    def _correct(self, a: list[float], w: list[float] | None) -> None:
        c = self.cfg
        if not all(math.isfinite(v) for v in a):
            self._fault("accelerometer non-finite")
            return
        if any(abs(v) >= c.acc_range * 0.999 for v in a):
            self._fault("accelerometer saturated")
            return
        norm = math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
        if norm < 0.1 * c.g:
            self._fault("accelerometer reads ~zero")
            return
        motion = abs(norm - c.g)
        turning = w is not None and math.sqrt(sum(v * v for v in w)) > c.gate_gyro
        if motion > c.gate_acc or turning:
            self.gated += 1
            return
        z = (a[0] / norm, a[1] / norm, a[2] / norm)
        m = self._zmean
        self._zmean = (
            0.99 * m[0] + 0.01 * z[0],
            0.99 * m[1] + 0.01 * z[1],
            0.99 * m[2] + 0.01 * z[2],
        )
        r_white = (c.acc_noise / c.g) ** 2 + (3 * motion / c.g) ** 2  # direction noise, rad^2
        now = self.t_ns or 0
        if self.u is None or not math.isfinite(self.p):
            # the first reading may be taken in motion: a wide prior, narrowed by the next ones
            self.u, self.p = z, math.radians(c.gate_deg) ** 2
            self.accepted += 1
            self._last_accept = now
            return
        u = self.u
        innovation = math.acos(max(-1.0, min(1.0, u[0] * z[0] + u[1] * z[1] + u[2] * z[2])))
        self.innov2 = 0.99 * self.innov2 + 0.01 * innovation**2
        r = r_white + self.innov2 * c.rate_hz * c.motion_corr_s
        if innovation > max(math.radians(c.gate_deg), c.gate_sigma * math.sqrt(self.p + r_white)):
            self.gated += 1
            zm = self._zmean
            consistency = math.sqrt(zm[0] ** 2 + zm[1] ** 2 + zm[2] ** 2)  # 1 = no spread
            if now - self._last_accept > c.rejection_s * 1e9 and consistency > math.cos(
                math.radians(c.gate_deg / 2)
            ):
                self.u = (zm[0] / consistency, zm[1] / consistency, zm[2] / consistency)
                self.p = r
                self.restarts += 1
                self._last_accept = now
            return
        k = self.p / (self.p + r)
        self.u = _slerp(u, z, k)
        self.p = (1.0 - k) * self.p
        self.accepted += 1
        self._last_accept = now

    def estimate(self, t_ns: int, cam_from_imu: np.ndarray) -> GravityEstimate:
        """The estimate at an image's capture time, in the camera frame."""
        c = self.cfg
        if self.u is None or self.t_ns is None:
            return GravityEstimate.unknown("no usable IMU sample yet")
        gap = (int(t_ns) - self.t_ns) * 1e-9
        sigma = math.sqrt(self.p) + c.gyro_bias * max(gap, 0.0)
        up = np.asarray(cam_from_imu, dtype=np.float64)[:3, :3] @ np.array(self.u)
        if gap > c.max_gap_s:
            return GravityEstimate(up, False, sigma, f"IMU silent for {gap:.2f} s")
        if sigma > math.radians(c.max_sigma_deg):
            return GravityEstimate(up, False, sigma, f"uncertain ({math.degrees(sigma):.1f} deg)")
        return GravityEstimate(up, True, sigma)


def _rotate(
    v: tuple[float, float, float], rx: float, ry: float, rz: float
) -> tuple[float, float, float]:
    """Rodrigues: v rotated by the rotation vector (rx, ry, rz), renormalised."""
    angle = math.sqrt(rx * rx + ry * ry + rz * rz)
    if angle < 1e-12:
        return v
    kx, ky, kz = rx / angle, ry / angle, rz / angle
    ca, sa = math.cos(angle), math.sin(angle)
    dot = (kx * v[0] + ky * v[1] + kz * v[2]) * (1 - ca)
    x = v[0] * ca + (ky * v[2] - kz * v[1]) * sa + kx * dot
    y = v[1] * ca + (kz * v[0] - kx * v[2]) * sa + ky * dot
    z = v[2] * ca + (kx * v[1] - ky * v[0]) * sa + kz * dot
    n = math.sqrt(x * x + y * y + z * z)
    return (x / n, y / n, z / n)


def _slerp(
    a: tuple[float, float, float], b: tuple[float, float, float], s: float
) -> tuple[float, float, float]:
    """Unit vector a fraction s of the way from a to b along the great circle."""
    dot = max(-1.0, min(1.0, a[0] * b[0] + a[1] * b[1] + a[2] * b[2]))
    theta = math.acos(dot)
    if theta < 1e-9:
        return b
    wa, wb = math.sin((1 - s) * theta), math.sin(s * theta)
    x, y, z = (wa * a[i] + wb * b[i] for i in range(3))
    n = math.sqrt(x * x + y * y + z * z)
    return (x / n, y / n, z / n)
