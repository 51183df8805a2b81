"""The gravity filter: sign convention, convergence, honest sigma, gyro tracking, gates, faults.

IMU streams are built in code at 200 Hz; the moving case takes its truth from the flange
trajectory (a pure roll, no translation) and its noise-free IMU simulator.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from jenga_stream.geometry import axis_angle, make_transform, rotation_from_rpy
from jenga_stream.gravity import GravityConfig, GravityEstimate, GravityFilter
from jenga_stream.streaming.trajectory import ImuNoise, ImuSimulator, Trajectory, TrajectoryConfig

G = 9.81
DT_NS = 5_000_000  # 200 Hz
T0 = 1_700_000_000_000_000_000
Y_DOWN_UP = np.array([0.0, -1.0, 0.0])  # up in a y-down (optical-like) frame


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    cos = float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))
    return math.degrees(math.acos(max(-1.0, min(1.0, cos))))


def stamps(n: int, start: int = T0) -> np.ndarray:
    return start + np.arange(n, dtype=np.int64) * DT_NS


def static_imu(
    up: np.ndarray, n: int, rng: np.random.Generator, *, acc_bias: float = 0.03
) -> tuple[np.ndarray, np.ndarray]:
    """A still IMU: +g along ``up`` with white noise and a constant bias on both sensors."""
    acc = up * G + rng.normal(0.0, 0.05, (n, 3)) + rng.normal(0.0, acc_bias, 3)
    gyro = rng.normal(0.0, 0.003, (n, 3)) + rng.uniform(-0.005, 0.005, 3)
    return acc, gyro


def feed(f: GravityFilter, t: np.ndarray, acc: np.ndarray, gyro: np.ndarray, batch: int = 7):
    """Feed in uneven batches (as frames would) and yield after each batch."""
    for i in range(0, len(t), batch):
        f.update(t[i : i + batch], acc[i : i + batch], gyro[i : i + batch])
        yield int(t[min(i + batch, len(t)) - 1])


# -- GravityEstimate ---------------------------------------------------------------------


def test_from_up_normalises_and_usable_up_guards() -> None:
    e = GravityEstimate.from_up(np.array([0.0, -3.0, 4.0]), sigma_rad=0.01)
    assert e.valid and e.reason == "" and e.sigma_rad == 0.01
    np.testing.assert_allclose(e.up_cam, [0.0, -0.6, 0.8])
    assert e.usable_up is e.up_cam
    for bad in ([0.0, 0.0, 0.0], [np.nan, 1.0, 0.0], [np.inf, 0.0, 0.0]):
        b = GravityEstimate.from_up(np.array(bad))
        assert not b.valid and b.reason and b.sigma_rad == math.inf
        assert b.usable_up is None
    # invalid, or "valid" but not finite: never handed to the filters
    assert GravityEstimate(np.array([0.0, -1.0, 0.0]), valid=False).usable_up is None
    assert GravityEstimate(np.array([np.nan, -1.0, 0.0]), valid=True).usable_up is None


# -- sign convention and frames ----------------------------------------------------------


def test_level_imu_at_rest_points_up_along_minus_y() -> None:
    f = GravityFilter()
    n = 200
    f.update(stamps(n), np.tile([0.0, -G, 0.0], (n, 1)), np.zeros((n, 3)))
    e = f.estimate(int(stamps(n)[-1]), np.eye(4))
    assert e.valid, e.reason
    np.testing.assert_allclose(e.up_cam, Y_DOWN_UP, atol=1e-9)
    np.testing.assert_allclose(f.up_imu, Y_DOWN_UP, atol=1e-9)


def test_camera_frame_up_is_the_rotation_of_the_imu_up() -> None:
    r = rotation_from_rpy(0.4, -0.3, 1.2)
    cam_from_imu = make_transform(r, [0.05, -0.02, 0.3])  # the translation must not matter
    f = GravityFilter()
    n = 200
    f.update(stamps(n), np.tile([0.0, -G, 0.0], (n, 1)), np.zeros((n, 3)))
    e = f.estimate(int(stamps(n)[-1]), cam_from_imu)
    assert e.valid
    np.testing.assert_allclose(e.up_cam, r @ Y_DOWN_UP, atol=1e-9)
    assert abs(np.linalg.norm(e.up_cam) - 1.0) < 1e-12


# -- static: convergence and honest uncertainty ------------------------------------------


@pytest.mark.parametrize("seed", range(4))
def test_static_converges_with_noise_and_bias_and_sigma_is_honest(seed: int) -> None:
    rng = np.random.default_rng(seed)
    up = rng.normal(size=3)
    up /= np.linalg.norm(up)
    n = 600  # 3 s
    acc, gyro = static_imu(up, n, rng)
    # the first reading is 15 degrees off (taken while the arm still moved)
    off = axis_angle(np.cross(up, rng.normal(size=3)), math.radians(15.0)) @ up
    acc[0] = off * G
    f = GravityFilter()
    f.update(stamps(1), acc[:1], gyro[:1])
    first = f.estimate(int(stamps(1)[0]), np.eye(4))
    assert not first.valid and "uncertain" in first.reason  # a wide prior, not trusted yet
    assert angle_deg(first.up_cam, off) < 1e-6
    sigmas, errors = [], []
    for t in feed(f, stamps(n)[1:], acc[1:], gyro[1:]):
        e = f.estimate(t, np.eye(4))
        sigmas.append(math.degrees(e.sigma_rad))
        errors.append(angle_deg(e.up_cam, up))
        if t > T0 + 500_000_000:  # soon small, valid, and within 3 sigma
            assert e.valid, e.reason
            assert errors[-1] < 0.8
            assert errors[-1] < 3 * sigmas[-1], (errors[-1], sigmas[-1])
    assert sigmas[-1] < 1.0 < 10.0 < math.degrees(first.sigma_rad)
    assert errors[-1] < 0.6  # the accelerometer bias alone tilts it by ~0.3 deg
    assert f.accepted == n and f.gated == 0 and f.faults == {}


@pytest.mark.xfail(
    strict=True,
    reason="known filter limitation: a wrong estimate that every later reading contradicts "
    "stays valid with a small sigma for seconds (accepted innovations inflate the sway "
    "noise instead of correcting; rejected ones leave sigma untouched until the restart)",
)
@pytest.mark.parametrize("case", ["started in motion", "unmeasured turn"])
def test_a_persistently_contradicted_estimate_is_not_reported_valid(case: str) -> None:
    rng = np.random.default_rng(7)
    n = 800  # 4 s
    acc, gyro = static_imu(Y_DOWN_UP, n, rng, acc_bias=0.0)
    if case == "started in motion":  # 15 ms of consistent readings 15 degrees off
        acc[:3] = (rotation_from_rpy(math.radians(15.0), 0.0, 0.0) @ Y_DOWN_UP) * G
        truth = np.tile(Y_DOWN_UP, (n, 1))
    else:  # after 1 s the IMU turns 35 degrees unseen by the gyro (e.g. re-mounted)
        turned = rotation_from_rpy(math.radians(35.0), 0.0, 0.0) @ Y_DOWN_UP
        acc[200:] = turned * G + rng.normal(0.0, 0.05, (n - 200, 3))
        truth = np.concatenate([np.tile(Y_DOWN_UP, (200, 1)), np.tile(turned, (n - 200, 1))])
    f = GravityFilter()
    t_all = stamps(n)
    for t in feed(f, t_all, acc, gyro, batch=10):
        e = f.estimate(t, np.eye(4))
        err = angle_deg(e.up_cam, truth[np.searchsorted(t_all, t)])
        if e.valid and t > T0 + 100_000_000:
            assert err < max(3 * math.degrees(e.sigma_rad), 0.5), (t - T0, err, e)


def test_sigma_grows_with_the_time_since_the_last_sample() -> None:
    rng = np.random.default_rng(3)
    f = GravityFilter()
    acc, gyro = static_imu(Y_DOWN_UP, 200, rng)
    f.update(stamps(200), acc, gyro)
    last = int(stamps(200)[-1])
    now = f.estimate(last, np.eye(4))
    later = f.estimate(last + 400_000_000, np.eye(4))
    bias = f.cfg.gyro_bias
    assert later.sigma_rad == pytest.approx(now.sigma_rad + bias * 0.4, rel=1e-9)
    assert later.valid  # 0.4 s < max_gap_s
    np.testing.assert_array_equal(later.up_cam, now.up_cam)


# -- moving: the gyro carries the estimate -----------------------------------------------


def test_a_pure_rotation_is_tracked_by_the_gyro() -> None:
    # the flange rolls +-60 deg at 0.5 Hz about the optical axis of a camera looking 65 deg
    # down, eye fixed: the turn is mostly faster than the gate, so the gyro carries it
    cfg = TrajectoryConfig(
        start_distance_m=1.3,
        hover_distance_m=1.3,
        start_elevation_deg=65.0,
        hover_elevation_deg=65.0,
        orbit_deg_per_s=0.0,
        sway_m=0.0,
        roll_deg=60.0,
        roll_hz=0.5,
    )
    traj = Trajectory(np.zeros(3), 0.3, cfg)
    cam_from_imu = make_transform(rotation_from_rpy(0.3, -0.2, 1.0), [0.005, 0.0, 0.0])
    quiet = ImuNoise(acc_noise=0.0, acc_bias=0.0, gyro_noise=0.0, gyro_bias=0.0)
    t_ns, acc, gyro = ImuSimulator(traj, cam_from_imu, quiet, seed=0).until(2.0)
    assert np.linalg.norm(gyro, axis=1).max() > 3.0  # it does turn fast

    def truth_cam(t: int) -> np.ndarray:
        world_from_cam = traj.world_from_cam(t * 1e-9)
        return world_from_cam[:3, :3].T @ np.array([0.0, 0.0, 1.0])

    f = GravityFilter()
    worst = 0.0
    for t in feed(f, t_ns, acc, gyro, batch=5):
        if f.u is None:
            continue
        e = f.estimate(t, cam_from_imu)
        worst = max(worst, angle_deg(e.up_cam, truth_cam(t)))
    assert f.gated > len(t_ns) // 2  # most samples were turning too fast to be used
    assert worst < 1.0
    end = f.estimate(int(t_ns[-1]), cam_from_imu)
    assert end.valid, end.reason
    # the truth swings by tens of degrees: tracking it is not standing still
    swing = max(angle_deg(truth_cam(int(t_ns[0])), truth_cam(int(t))) for t in t_ns[::10])
    assert swing > 20.0

    # the opposite rotation sense (a world vector turning with the body) loses it
    wrong, worst_wrong = GravityFilter(), 0.0
    for t in feed(wrong, t_ns, acc, -gyro, batch=5):
        if wrong.u is not None:
            e = wrong.estimate(t, cam_from_imu)
            worst_wrong = max(worst_wrong, angle_deg(e.up_cam, truth_cam(t)))
    assert worst_wrong > 10.0


# -- gates --------------------------------------------------------------------------------


def test_a_burst_of_lateral_acceleration_is_rejected() -> None:
    rng = np.random.default_rng(1)
    n = 800
    acc = np.tile(Y_DOWN_UP * G, (n, 1))
    burst = slice(200, 260)  # 0.3 s
    # the reading leans 30 degrees while its norm stays g: only the innovation gate sees it
    acc[burst] = (rotation_from_rpy(math.radians(30.0), 0.0, 0.0) @ Y_DOWN_UP) * G
    acc += rng.normal(0.0, 0.05, (n, 3))
    gyro = rng.normal(0.0, 0.003, (n, 3))
    f = GravityFilter()
    for t in feed(f, stamps(n), acc, gyro, batch=10):
        e = f.estimate(t, np.eye(4))
        assert angle_deg(e.up_cam, Y_DOWN_UP) < 0.5
        assert e.valid, e.reason
    assert f.gated == 60 and f.accepted == n - 60 and f.restarts == 0


def test_large_norm_and_fast_turns_skip_the_accelerometer() -> None:
    f = GravityFilter()
    f.update(stamps(100), np.tile(Y_DOWN_UP * G, (100, 1)), np.zeros((100, 3)))
    before = f.up_imu
    assert before is not None and f.accepted == 100
    t = stamps(2, start=int(stamps(100)[-1]) + DT_NS)
    # 5 degrees off: within the innovation gate, so only the norm / rate gates can stop it
    leaning = rotation_from_rpy(0.0, 0.0, math.radians(5.0)) @ Y_DOWN_UP
    f.update(t[:1], leaning[None] * (G + 2.0), np.zeros((1, 3)))  # |a| 2 m/s^2 above g
    assert (f.gated, f.accepted) == (1, 100)
    np.testing.assert_array_equal(f.up_imu, before)
    f.update(t[1:], leaning[None] * G, np.array([[1.5, 0.0, 0.0]]))  # 1.5 rad/s > gate_gyro
    assert (f.gated, f.accepted) == (2, 100)
    # the fast sample still propagates the estimate: about x, by 1.5 rad/s * 5 ms
    assert angle_deg(f.up_imu, before) == pytest.approx(math.degrees(1.5 * 0.005), rel=1e-6)


def test_a_prediction_that_is_persistently_wrong_restarts_from_the_accelerometer() -> None:
    rng = np.random.default_rng(2)
    cfg = GravityConfig()
    first, then = 200, 1800
    new_up = rotation_from_rpy(math.radians(35.0), 0.0, 0.0) @ Y_DOWN_UP
    # an unmeasured turn of 35 degrees (gyro silent): every later reading is rejected
    acc = np.concatenate([np.tile(Y_DOWN_UP * G, (first, 1)), np.tile(new_up * G, (then, 1))])
    acc += rng.normal(0.0, 0.05, acc.shape)
    t_all = stamps(len(acc))
    f = GravityFilter(cfg)
    restarted_at = None
    for t in feed(f, t_all, acc, np.zeros_like(acc), batch=10):
        if f.restarts and restarted_at is None:
            restarted_at = t
            e = f.estimate(t, np.eye(4))
            assert angle_deg(e.up_cam, new_up) < 1.0  # the accelerometer's mean direction
            assert not e.valid and "uncertain" in e.reason  # and as uncertain as it is
    assert restarted_at is not None and f.restarts == 1
    since_turn = (restarted_at - int(t_all[first])) * 1e-9
    assert cfg.rejection_s <= since_turn < cfg.rejection_s + 0.1
    e = f.estimate(int(t_all[-1]), np.eye(4))
    assert e.valid and angle_deg(e.up_cam, new_up) < 0.5 and e.sigma_rad < math.radians(1.0)


# -- faults -------------------------------------------------------------------------------


def test_bad_samples_are_counted_and_do_not_corrupt_the_estimate() -> None:
    rng = np.random.default_rng(4)
    n = 400
    acc, gyro = static_imu(Y_DOWN_UP, n, rng, acc_bias=0.0)
    bad_acc = {
        50: [np.nan, -G, 0.0],
        60: [np.inf, -G, 0.0],
        70: [0.0, -np.inf, 0.0],
        80: [0.0, 0.0, 0.0],
        90: [0.0, -39.2, 0.0],  # at the +-4 g range: saturated
        100: [50.0, -G, 0.0],
    }
    for i, v in bad_acc.items():
        acc[i] = v
    gyro[110] = [np.nan, 0.0, 0.0]
    gyro[120] = [0.0, 40.0, 0.0]  # beyond +-2000 deg/s
    gyro[130] = [0.0, 0.0, -np.inf]
    f = GravityFilter()
    for t in feed(f, stamps(n), acc, gyro):
        e = f.estimate(t, np.eye(4))
        assert np.all(np.isfinite(e.up_cam)) and math.isfinite(e.sigma_rad)
        if t > T0 + 200_000_000:
            assert e.valid and angle_deg(e.up_cam, Y_DOWN_UP) < 0.5
    assert f.faults == {
        "accelerometer non-finite": 3,
        "accelerometer reads ~zero": 1,
        "accelerometer saturated": 2,
        "gyro non-finite or saturated": 3,
    }
    assert f.accepted == n - 6  # a bad gyro still lets its accelerometer reading in


def test_a_bad_gyro_before_the_first_good_reading_is_counted_too() -> None:
    f = GravityFilter()
    f.update(
        stamps(3),
        np.array([[np.nan] * 3, [np.nan] * 3, [0.0, -G, 0.0]]),
        np.array([[np.nan] * 3, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]),
    )
    assert f.faults == {"accelerometer non-finite": 2, "gyro non-finite or saturated": 1}
    np.testing.assert_allclose(f.up_imu, Y_DOWN_UP)


def test_out_of_order_and_repeated_stamps_are_dropped_and_counted() -> None:
    f = GravityFilter()
    up = np.tile(Y_DOWN_UP * G, (4, 1))
    f.update(stamps(4), up, np.zeros((4, 3)))
    last = int(stamps(4)[-1])
    # older, repeated, then a good one; the dropped ones would be far off if used
    t = np.array([last - DT_NS, last, last + DT_NS], np.int64)
    wild_acc = np.array([[G, 0.0, 0.0], [G, 0.0, 0.0], [0.0, -G, 0.0]])
    wild_gyro = np.array([[0.0, 0.0, 30.0], [0.0, 0.0, 30.0], [0.0, 0.0, 0.0]])
    f.update(t, wild_acc, wild_gyro)
    assert f.faults == {"timestamp not increasing": 2}
    assert f.accepted == 5 and f.t_ns == last + DT_NS
    np.testing.assert_allclose(f.up_imu, Y_DOWN_UP, atol=1e-12)
    # a stale batch in a later call is refused the same way
    f.update(stamps(2), up[:2], np.zeros((2, 3)))
    assert f.faults == {"timestamp not increasing": 4}


# -- validity -----------------------------------------------------------------------------


def test_no_samples_means_invalid() -> None:
    f = GravityFilter()
    e = f.estimate(T0, np.eye(4))
    assert not e.valid and "no usable IMU sample" in e.reason
    assert e.usable_up is None and e.sigma_rad == math.inf
    f.update(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3)))
    assert not f.estimate(T0, np.eye(4)).valid
    # only unusable samples: still nothing to say
    f.update(stamps(3), np.full((3, 3), np.nan), np.zeros((3, 3)))
    e = f.estimate(T0 + 3 * DT_NS, np.eye(4))
    assert not e.valid and e.usable_up is None


def test_a_gap_before_the_image_invalidates_until_new_samples_arrive() -> None:
    rng = np.random.default_rng(5)
    acc, gyro = static_imu(Y_DOWN_UP, 400, rng)
    f = GravityFilter()
    f.update(stamps(200), acc[:200], gyro[:200])
    last = int(stamps(200)[-1])
    gap_s = f.cfg.max_gap_s + 0.1
    image = last + round(gap_s * 1e9)
    e = f.estimate(image, np.eye(4))
    assert not e.valid and "silent" in e.reason and f"{gap_s:.2f} s" in e.reason
    assert e.usable_up is None
    assert angle_deg(e.up_cam, Y_DOWN_UP) < 1.0  # still there for display
    assert f.estimate(last + round(0.9 * f.cfg.max_gap_s * 1e9), np.eye(4)).valid
    # the IMU comes back: samples up to the next image, and it is valid again
    t_back = image - DT_NS * np.arange(9, -1, -1, dtype=np.int64)
    f.update(t_back, acc[200:210], gyro[200:210])
    back = f.estimate(int(t_back[-1]), np.eye(4))
    assert back.valid, back.reason
    assert angle_deg(back.up_cam, Y_DOWN_UP) < 1.0


def _live_errors(traj_cfg, seconds: float = 10.0, seed: int = 1):
    """(error deg, valid, moving) at 15 Hz image times on the live-like trajectory's IMU."""
    from jenga_stream.imu import d435i_cam_from_imu
    from jenga_stream.streaming.trajectory import ImuNoise, ImuSimulator, Trajectory

    cam_from_imu = d435i_cam_from_imu((0.3, -0.4, 0.25), (-0.0205, -0.0051, -0.0117))
    traj = Trajectory(np.array([0.0, 0.0, 0.4]), 0.7, traj_cfg)
    sim = ImuSimulator(traj, cam_from_imu, ImuNoise(), seed)
    gf = GravityFilter()
    out = []
    for k in range(1, int(seconds * 15)):
        t = k / 15
        ts, acc, gyro = sim.until(t)
        gf.update(ts, acc, gyro)
        est = gf.estimate(round(t * 1e9), np.eye(4))
        up = (traj.world_from_cam(t) @ cam_from_imu)[:3, :3].T @ np.array([0.0, 0.0, 1.0])
        err = np.rad2deg(np.arccos(np.clip(est.up_cam @ up, -1, 1))) if est.valid else np.nan
        out.append((err, est.valid, t < traj_cfg.approach_s))
    return out


def test_live_like_gravity_error_and_validity_under_violent_shaking() -> None:
    from dataclasses import replace

    from jenga_stream.streaming.trajectory import TrajectoryConfig

    calm = _live_errors(TrajectoryConfig())
    moving = [e for e, v, m in calm if m and v]
    still = [e for e, v, m in calm if not m and v]
    assert np.mean([v for _, v, _ in calm]) > 0.95
    assert np.median(still) <= 1.0 and np.median(moving) <= 3.0
    base = TrajectoryConfig()
    shaking = replace(base, approach_s=0.5, sway_m=3 * base.sway_m, sway_hz=2 * base.sway_hz)
    rough = _live_errors(shaking)
    assert np.mean([v for _, v, _ in rough]) < 0.8  # the flag drops while it shakes
