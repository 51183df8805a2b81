"""IMU faults: NaN/inf, zeros, saturation, a gap of seconds, no IMU stream at all. Gravity
says it is invalid while the fault lasts (and recovers after it), the height filters say
they are unavailable, and the picks go on, vision-only and marked as such."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from fault_kit import (
    FaultRecorder,
    Msg,
    Outcome,
    Stream,
    fault_log_fixture,  # noqa: F401 (the fault_log fixture)
    make_stream,
    replay,
    write_ros2,
)

from jenga_stream.gravity import GravityConfig

pytestmark = pytest.mark.faults

Cap = pytest.CaptureFixture[str]
Patch = pytest.MonkeyPatch
FPS = 10.0
FAULT_S = (0.6, 2.6)  # the fault lasts from here to here (seconds from the first frame)


def _assert_modes(res: Outcome, s: Stream, *, recovers: bool = True) -> None:
    """During the fault (after the gap gate has had time): gravity invalid, picks
    vision-only with the height filters listed as unavailable; well after it: valid."""
    gate = GravityConfig().max_gap_s
    for t in s.stamps:
        r = res.results[t]
        age = (t - s.stamps[0]) / 1e9
        assert r["picks"], "every frame still gets a pick"
        assert all(p["mode"] == r["mode"] for p in r["picks"])  # each pick says its mode
        if FAULT_S[0] + gate + 0.1 <= age < FAULT_S[1]:
            assert not r["gravity"]["valid"] and r["gravity"]["reason"], age
            assert r["mode"] == "vision_only", age
            assert any("no valid gravity" in u for u in r["unavailable"])
        if recovers and age >= FAULT_S[1] + 0.5:
            assert r["gravity"]["valid"] and r["mode"] == "full", age


def _imu_hook(
    s: Stream,
    acc: np.ndarray | None,
    gyro: np.ndarray | None,
    window: tuple[float, float] = FAULT_S,
) -> object:
    """Replace the IMU samples inside ``window`` (seconds from the first frame): ``acc``
    and/or ``gyro`` (None: as recorded; both None: the samples are dropped, a gap)."""

    def vec(v: np.ndarray) -> Msg:
        return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}

    def hook(j: int, msg: Msg, log: int) -> list[tuple[Msg, int]] | None:
        age = (int(s.imu_t[j]) - s.stamps[0]) / 1e9
        if not window[0] <= age < window[1]:
            return None
        if acc is None and gyro is None:
            return []
        out = dict(msg)
        if acc is not None:
            out["linear_acceleration"] = vec(acc)
        if gyro is not None:
            out["angular_velocity"] = vec(gyro)
        return [(out, log)]

    return hook


NAN3, INF3 = np.full(3, np.nan), np.array([np.inf, -np.inf, 0.0])


@pytest.mark.parametrize(
    ("name", "acc", "gyro", "fault"),
    [
        ("nan", NAN3, NAN3, "accelerometer non-finite"),
        ("inf", INF3, INF3, "accelerometer non-finite"),
        ("saturated", np.array([0.0, -39.2, 0.0]), np.array([34.9, 0, 0]), "saturated"),
        ("gap", None, None, ""),
    ],
)
def test_imu_fault_makes_picks_vision_only_until_it_ends(
    tmp_path: Path,
    capfd: Cap,
    monkeypatch: Patch,
    fault_log: FaultRecorder,
    name: str,
    acc: np.ndarray | None,
    gyro: np.ndarray | None,
    fault: str,
) -> None:
    """The whole sample is bad (or missing): nothing to propagate with, nothing to
    correct with: gravity is invalid within the gap gate, and valid again after."""
    s = make_stream(40, fps=FPS)
    src = write_ros2(tmp_path / f"{name}.mcap", s, imu=_imu_hook(s, acc, gyro))
    res = replay(tmp_path, src, capfd, monkeypatch)
    fault_log.check(res, s.stamps)
    _assert_modes(res, s)
    assert res.saw("gravity unavailable") and res.saw("gravity valid again")
    if fault:  # the filter counted the bad samples, and said so at the end
        assert res.saw("IMU samples rejected by gravity:") and res.saw(fault)
    else:
        assert any("IMU silent" in res.results[t]["gravity"]["reason"] for t in s.stamps)


@pytest.mark.parametrize(
    ("name", "acc", "gyro"),
    [
        ("acc_nan", NAN3, None),
        ("acc_saturated", np.array([39.2, -39.2, 39.2]), None),
        ("dead_sensor_zeros", np.zeros(3), np.zeros(3)),
    ],
)
def test_accelerometer_faults_lean_on_the_gyro_then_give_up(
    tmp_path: Path,
    capfd: Cap,
    monkeypatch: Patch,
    fault_log: FaultRecorder,
    name: str,
    acc: np.ndarray,
    gyro: np.ndarray | None,
) -> None:
    """No usable accelerometer for 13 s, the gyro still read: the estimate is carried by
    the gyro while its uncertainty grows, declared invalid once that passes the limit
    (picks vision-only from then on), and valid again when the accelerometer returns."""
    s = make_stream(36, fps=2.0)
    window = (1.0, 14.0)
    src = write_ros2(tmp_path / f"{name}.mcap", s, imu=_imu_hook(s, acc, gyro, window))
    res = replay(tmp_path, src, capfd, monkeypatch)
    fault_log.check(res, s.stamps)
    recs = [((t - s.stamps[0]) / 1e9, res.results[t]) for t in s.stamps]
    inside = [r for age, r in recs if window[0] <= age < window[1]]
    sigma = [r["gravity"]["sigma_deg"] for r in inside]
    assert sigma == sorted(sigma) and sigma[-1] > 3 * sigma[0]  # only the gyro: it grows
    assert inside[0]["gravity"]["valid"] and inside[0]["mode"] == "full"
    assert not inside[-1]["gravity"]["valid"] and inside[-1]["mode"] == "vision_only"
    assert "uncertain" in inside[-1]["gravity"]["reason"] and inside[-1]["picks"]
    after = [r for age, r in recs if age >= window[1] + 1.0]
    assert after and all(r["gravity"]["valid"] and r["mode"] == "full" for r in after)
    assert res.saw("gravity unavailable") and res.saw("gravity valid again")


def test_no_imu_stream_at_all(
    tmp_path: Path, capfd: Cap, monkeypatch: Patch, fault_log: FaultRecorder
) -> None:
    s = make_stream(10)
    res = replay(
        tmp_path, write_ros2(tmp_path / "no_imu.mcap", s, with_imu=False), capfd, monkeypatch
    )
    fault_log.check(res, s.stamps)
    for t in s.stamps:
        r = res.results[t]
        assert not r["gravity"]["valid"] and r["mode"] == "vision_only" and r["picks"]
    assert res.saw("no IMU topic in this file") and res.saw("gravity unavailable")
    assert "gravity valid in 0/10 frames" in res.out
