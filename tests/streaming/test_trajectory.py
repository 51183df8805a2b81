"""The flange trajectory's IMU truth, checked against independent integrations, and the
simulator's sampling grid and noise model."""

from __future__ import annotations

import numpy as np
import pytest

from jenga_stream.geometry import axis_angle, make_transform, rotation_angle, rotation_from_rpy
from jenga_stream.streaming.trajectory import (
    ImuNoise,
    ImuSimulator,
    Trajectory,
    TrajectoryConfig,
    imu_truth,
)

G = 9.80665
CAM_FROM_IMU = make_transform(rotation_from_rpy(0.3, -0.4, 0.25), [-0.0205, -0.0051, -0.0117])
QUIET = ImuNoise(acc_noise=0.0, acc_bias=0.0, gyro_noise=0.0, gyro_bias=0.0)
STILL = TrajectoryConfig(
    start_distance_m=1.3,
    hover_distance_m=1.3,
    start_elevation_deg=65.0,
    hover_elevation_deg=65.0,
    orbit_deg_per_s=0.0,
    sway_m=0.0,
    roll_deg=0.0,
)


def world_from_imu(traj: Trajectory, t: float) -> np.ndarray:
    return traj.world_from_cam(t) @ CAM_FROM_IMU


@pytest.fixture(scope="module")
def traj() -> Trajectory:
    return Trajectory(np.array([0.1, -0.2, 0.4]), 0.7)


def test_at_a_static_pose_the_specific_force_is_plus_g_up() -> None:
    still = Trajectory(np.array([0.0, 0.0, 0.3]), 1.1, STILL)
    for t in (0.0, 0.7, 3.0):
        f, w = imu_truth(still, CAM_FROM_IMU, t, G)
        up_imu = world_from_imu(still, t)[:3, :3].T @ np.array([0.0, 0.0, 1.0])
        np.testing.assert_allclose(f, G * up_imu, atol=1e-6)  # +g UP, not down
        np.testing.assert_allclose(w, 0.0, atol=1e-9)
        # the camera looks 65 degrees down: up has a component along -y (image up) and -z
        up_cam = CAM_FROM_IMU[:3, :3] @ (f / G)
        assert up_cam[1] < -0.3 and up_cam[2] < -0.8
    sim = ImuSimulator(still, CAM_FROM_IMU, QUIET, seed=0)
    _, acc, gyro = sim.until(0.5)
    np.testing.assert_allclose(acc, np.tile(acc[0], (len(acc), 1)), atol=1e-6)
    assert np.linalg.norm(acc[0]) == pytest.approx(G, abs=1e-6)
    np.testing.assert_allclose(gyro, 0.0, atol=1e-9)


def test_the_hover_is_reached_smoothly(traj: Trajectory) -> None:
    cfg = traj.cfg
    for t in (0.0, cfg.approach_s):  # min-jerk: no velocity or acceleration at either end
        # the remaining motion is the small hover terms: far below the approach's 1 m/s^2
        f, _ = imu_truth(traj, CAM_FROM_IMU, t, G)
        assert abs(np.linalg.norm(f) - G) < 0.15
    peak = max(
        abs(np.linalg.norm(imu_truth(traj, CAM_FROM_IMU, t, G)[0]) - G)
        for t in np.linspace(0.0, cfg.approach_s, 41)
    )
    assert 0.3 < peak < 2.0  # an arm moving 0.8 m in 2 s
    eye_start = traj.world_from_cam(0.0)[:3, 3] - traj.centre
    eye_hover = traj.world_from_cam(cfg.approach_s)[:3, 3] - traj.centre
    assert np.linalg.norm(eye_start) == pytest.approx(cfg.start_distance_m, abs=0.05)
    assert np.linalg.norm(eye_hover) == pytest.approx(cfg.hover_distance_m, abs=0.05)


def test_integrated_gyro_reproduces_the_rotation(traj: Trajectory) -> None:
    # 200 Hz, noise-free: each step turns by the mean of the two rates at its ends
    t_ns, _, gyro = ImuSimulator(traj, CAM_FROM_IMU, QUIET, seed=0).until(3.0)
    r = world_from_imu(traj, 0.0)[:3, :3]
    dt = 1.0 / QUIET.rate_hz
    for k in range(1, len(t_ns)):
        w = 0.5 * (gyro[k - 1] + gyro[k])
        angle = float(np.linalg.norm(w)) * dt
        if angle > 0:
            r = r @ axis_angle(w / np.linalg.norm(w), angle)  # body-frame rate: right-multiply
    truth = world_from_imu(traj, 3.0)[:3, :3]
    total = rotation_angle(world_from_imu(traj, 0.0)[:3, :3].T @ truth)
    assert total > np.radians(20.0)  # it did turn
    assert np.degrees(rotation_angle(r.T @ truth)) < 0.05
    # the same rates applied in the world frame (left-multiply) end up elsewhere
    wrong = world_from_imu(traj, 0.0)[:3, :3]
    for k in range(1, len(t_ns)):
        w = 0.5 * (gyro[k - 1] + gyro[k])
        if np.linalg.norm(w) > 0:
            wrong = axis_angle(w / np.linalg.norm(w), float(np.linalg.norm(w)) * dt) @ wrong
    assert np.degrees(rotation_angle(wrong.T @ truth)) > 1.0


@pytest.mark.parametrize("t0", [0.4, 1.0, 4.0])  # accelerating, mid-approach, hovering
def test_double_integrated_acceleration_reproduces_the_motion(traj: Trajectory, t0: float) -> None:
    rate, window = 1000.0, 0.3
    ts = t0 + np.arange(int(window * rate) + 1) / rate
    acc_world = []
    for t in ts:
        f, _ = imu_truth(traj, CAM_FROM_IMU, float(t), G)
        acc_world.append(world_from_imu(traj, float(t))[:3, :3] @ f - [0.0, 0.0, G])
    a = np.array(acc_world)
    h = 1e-5  # the initial velocity from positions, independently of imu_truth's step
    v0 = (world_from_imu(traj, t0 + h)[:3, 3] - world_from_imu(traj, t0 - h)[:3, 3]) / (2 * h)
    v = v0.copy()
    p = world_from_imu(traj, t0)[:3, 3].copy()
    dt = 1.0 / rate
    for k in range(1, len(ts)):  # trapezoid for v, exact-for-linear-a for p
        p += v * dt + (2 * a[k - 1] + a[k]) / 6 * dt * dt
        v += 0.5 * (a[k - 1] + a[k]) * dt
    end = world_from_imu(traj, ts[-1])[:3, 3]
    assert np.linalg.norm(p - end) < 1e-5
    # the acceleration matters over the window: coasting at the initial velocity misses by mm
    coast = world_from_imu(traj, t0)[:3, 3] + v0 * (ts[-1] - t0)
    assert np.linalg.norm(coast - end) > 2e-3
    # with the specific force's sign wrong (+g down) the "linear" acceleration would be 2 g
    assert np.linalg.norm(a.mean(axis=0)) < 2.0


def test_until_returns_every_sample_once_on_a_fixed_grid(traj: Trajectory) -> None:
    sim = ImuSimulator(traj, CAM_FROM_IMU, ImuNoise(), seed=3)
    fps = 15.0
    calls = [0.0, 0.0, 1 / fps, 2 / fps, 2 / fps, 0.1, 3 / fps, 0.5, 0.2025, 0.75, 1.0]
    got = [sim.until(t) for t in calls]
    t_all = np.concatenate([g[0] for g in got])
    period_ns = 5_000_000
    np.testing.assert_array_equal(t_all, np.arange(201, dtype=np.int64) * period_ns)
    counts = [len(g[0]) for g in got]
    # 0 s: the sample at 0; frame times are inclusive (3/15 s = exactly sample 40)
    assert counts[:5] == [1, 0, 13, 13, 0]
    assert counts[5] == 0 and counts[6] == 14  # 0.1 s: nothing new; 0.2 s: up to sample 40
    for t_s, (t_ns, acc, gyro) in zip(calls, got, strict=True):
        assert acc.shape == gyro.shape == (len(t_ns), 3)
        assert np.all(t_ns <= round(t_s * 1e9))
    assert sim.until(0.9)[0].size == 0  # the past is never returned again


def test_noise_and_bias_follow_the_model(traj: Trajectory) -> None:
    noise = ImuNoise(acc_noise=0.02, acc_bias=0.03, gyro_noise=0.002, gyro_bias=0.003)
    sim = ImuSimulator(traj, CAM_FROM_IMU, noise, seed=11)
    t_ns, acc, gyro = sim.until(2.0)
    truth = [imu_truth(traj, CAM_FROM_IMU, t * 1e-9, noise.gravity) for t in t_ns]
    d_acc = acc - np.array([f for f, _ in truth])
    d_gyro = gyro - np.array([w for _, w in truth])
    n = len(t_ns)
    np.testing.assert_allclose(d_acc.mean(axis=0), sim.acc_bias, atol=4 * 0.02 / np.sqrt(n))
    np.testing.assert_allclose(d_gyro.mean(axis=0), sim.gyro_bias, atol=4 * 0.002 / np.sqrt(n))
    np.testing.assert_allclose(d_acc.std(axis=0), 0.02, rtol=0.15)
    np.testing.assert_allclose(d_gyro.std(axis=0), 0.002, rtol=0.15)
    # the bias is per run: the same seed repeats it, another seed does not
    again = ImuSimulator(traj, CAM_FROM_IMU, noise, seed=11)
    np.testing.assert_array_equal(again.acc_bias, sim.acc_bias)
    np.testing.assert_array_equal(again.until(2.0)[1], acc)
    assert not np.allclose(ImuSimulator(traj, CAM_FROM_IMU, noise, seed=12).acc_bias, sim.acc_bias)
