"""Gravity estimate vs a well-kept library filter, on the same simulated flange IMU.

    python bench/gravity.py [--runs 5] [--seconds 20]

Data: the live-like source's trajectory (approach ~1 m/s^2, then hover with sway,
roll wobble and a slow orbit) and its 200 Hz IMU model (noise, per-run bias),
several seeds; plus a "rough" variant with a 4x faster approach and 3x the sway.
Errors are the angle between each estimate's up-vector and the true one, taken
at 15 Hz image times. Compared: ours (jenga_stream.gravity.GravityFilter),
x-io Fusion (``imufusion.Ahrs``, NWU, gain 0.5, 10 deg acceleration rejection,
the library's recommended setting), the raw accelerometer direction, and gyro
integration alone from the true start.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import imufusion
import numpy as np

from jenga_stream.gravity import GravityFilter, _rotate
from jenga_stream.imu import d435i_cam_from_imu
from jenga_stream.streaming.trajectory import ImuNoise, ImuSimulator, Trajectory, TrajectoryConfig

G = 9.80665


def fusion(rate: float) -> imufusion.Ahrs:
    ahrs = imufusion.Ahrs()
    s = imufusion.AhrsSettings()
    s.convention = imufusion.CONVENTION_NWU
    s.gain = 0.5
    s.gyroscope_range = 2000.0
    s.acceleration_rejection = 10.0
    s.magnetic_rejection = 0.0
    s.rejection_timeout = int(5 * rate)
    s.sample_rate = rate
    ahrs.set_settings(s)
    ahrs.set_sample_period(1.0 / rate)
    return ahrs


def run(traj_cfg: TrajectoryConfig, seed: int, seconds: float) -> dict[str, list[float]]:
    cam_from_imu = d435i_cam_from_imu((0.3, -0.4, 0.25), (-0.0205, -0.0051, -0.0117))
    rng = np.random.default_rng(seed)
    traj = Trajectory(np.array([0.0, 0.0, 0.4]), float(rng.uniform(0, 2 * np.pi)), traj_cfg)
    noise = ImuNoise()
    sim = ImuSimulator(traj, cam_from_imu, noise, seed)
    t_ns, acc, gyro = sim.until(seconds)

    def true_up(t: float) -> np.ndarray:
        return (traj.world_from_cam(t) @ cam_from_imu)[:3, :3].T @ np.array([0.0, 0.0, 1.0])

    ours, fus = GravityFilter(), fusion(noise.rate_hz)
    gyro_u = true_up(0.0)
    frame_dt = 1.0 / 15.0
    next_frame = 0.0
    errs: dict[str, list[float]] = {
        k: [] for k in ("ours", "imufusion", "accelerometer", "gyro only")
    }
    valid = []
    moving: list[bool] = []
    cost = {"ours": 0.0, "imufusion": 0.0}
    for i in range(len(t_ns)):
        t = t_ns[i] * 1e-9
        c0 = time.perf_counter()
        ours.update(t_ns[i : i + 1], acc[i : i + 1], gyro[i : i + 1])
        c1 = time.perf_counter()
        fus.update_no_magnetometer(np.rad2deg(gyro[i]), acc[i] / G)
        c2 = time.perf_counter()
        cost["ours"] += c1 - c0
        cost["imufusion"] += c2 - c1
        if i:
            d = -(t_ns[i] - t_ns[i - 1]) * 1e-9
            gyro_u = np.array(_rotate(tuple(gyro_u), *(gyro[i] * d)))
        if t + 1e-9 >= next_frame:
            next_frame += frame_dt
            up = true_up(t)
            est = ours.estimate(int(t_ns[i]), np.eye(4))
            valid.append(est.valid)
            moving.append(t < traj_cfg.approach_s)  # the approach; then the hover
            for name, v in (
                ("ours", est.up_cam),
                ("imufusion", np.asarray(fus.get_gravity())),
                ("accelerometer", acc[i] / np.linalg.norm(acc[i])),
                ("gyro only", gyro_u),
            ):
                v = v / np.linalg.norm(v)
                errs[name].append(float(np.rad2deg(np.arccos(np.clip(v @ up, -1, 1)))))
    errs["_valid"] = [float(v) for v in valid]
    errs["_moving"] = [float(m) for m in moving]
    errs["_cost_us"] = [1e6 * cost["ours"] / len(t_ns), 1e6 * cost["imufusion"] / len(t_ns)]
    return errs


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=5)
    p.add_argument("--seconds", type=float, default=20.0)
    args = p.parse_args()
    base = TrajectoryConfig()
    rough = replace(
        base, approach_s=0.5 * base.approach_s, sway_m=3 * base.sway_m, sway_hz=2 * base.sway_hz
    )
    for label, cfg in (("default trajectory", base), ("rough trajectory", rough)):
        agg: dict[str, list[float]] = {}
        for seed in range(args.runs):
            for k, v in run(cfg, seed, args.seconds).items():
                agg.setdefault(k, []).extend(v)
        print(
            f"# {label}: {args.runs} runs x {args.seconds:g} s, errors at 15 Hz image times (deg)"
        )
        print(f"{'estimator':<14} {'mean':>6} {'p50':>6} {'p95':>6} {'max':>6}")
        valid = np.array(agg["_valid"]) > 0
        rows = [(n, np.array(agg[n])) for n in ("ours", "imufusion", "accelerometer", "gyro only")]
        rows.insert(1, ("ours (valid)", np.array(agg["ours"])[valid]))
        for name, e in rows:
            e = e[np.isfinite(e)]
            if e.size == 0:
                print(f"{name:<14} (no estimate)")
                continue
            stats = (e.mean(), np.median(e), np.percentile(e, 95), e.max())
            print(f"{name:<14} " + " ".join(f"{v:6.2f}" for v in stats))
        mv = np.array(agg["_moving"]) > 0
        ours_e = np.array(agg["ours"])
        for phase, sel in (("approach (moving)", mv), ("hover (holding still)", ~mv)):
            e = ours_e[sel & np.isfinite(ours_e)]
            if e.size:
                print(
                    f"ours during the {phase}: median {np.median(e):.2f} deg, max {e.max():.2f} deg"
                )
        cost = np.array(agg["_cost_us"]).reshape(-1, 2).mean(axis=0)
        n_est = np.isfinite(np.array(agg["ours"])).mean()
        print(
            f"ours: an estimate at {100 * n_est:.1f}% of image times, valid at "
            f"{100 * valid.mean():.1f}%; cost per sample: ours {cost[0]:.1f} us, "
            f"imufusion {cost[1]:.1f} us"
        )


if __name__ == "__main__":
    main()
