"""The live-like rendered source: frame clock, IMU hand-over, ground truth, real-time drops.

Rendering costs ~0.2-0.7 s per 640x480 frame on the dev machine, so the module renders
three frames once (fast mode) and the real-time test two more.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest

from jenga_stream.geometry import invert, project
from jenga_stream.scene import as_matrix
from jenga_stream.streaming.frames import CameraFrame, ImuSamples
from jenga_stream.streaming.synthetic import EPOCH_NS, LiveConfig, LiveLikeSource

pytestmark = pytest.mark.render

FPS = 10.0
PERIOD_NS = round(1e9 / FPS)
IMU_NS = 5_000_000  # 200 Hz


@dataclass
class Rendered:
    frames: list[CameraFrame]
    source: LiveLikeSource


@pytest.fixture(scope="module")
def fast() -> Rendered:
    source = LiveLikeSource(LiveConfig(fps=FPS, frames=3, realtime=False, seed=0))
    try:
        frames = list(source)
    finally:
        source.close()
    return Rendered(frames, source)


def test_fast_mode_delivers_every_frame_on_the_clock(fast: Rendered) -> None:
    frames = fast.frames
    assert [f.index for f in frames] == [0, 1, 2]
    assert [f.t_ns for f in frames] == [EPOCH_NS + i * PERIOD_NS for i in range(3)]
    assert fast.source.dropped == 0
    k = fast.source.camera_matrix
    for f in frames:
        assert f.rgb.dtype == np.uint8 and f.rgb.shape == (480, 640, 3)
        assert f.rgb.std() > 5  # a rendered scene, not a blank image
        np.testing.assert_array_equal(f.camera_matrix, k)
        np.testing.assert_array_equal(f.cam_from_imu, as_matrix(fast.source.spec.cam_from_imu))
        assert f.size == (640, 480) and f.notes == ()
    assert not np.array_equal(frames[0].rgb, frames[2].rgb)  # the camera moves


def test_imu_samples_between_frames_are_all_there_once(fast: Rendered) -> None:
    frames = fast.frames
    prev = None
    for f in frames:
        t = f.imu.t_ns
        assert len(t) and np.all(np.diff(t) == IMU_NS)
        assert t[-1] == f.t_ns  # the sample at the frame's time belongs to it
        assert prev is None or t[0] == prev + IMU_NS  # nothing lost or repeated
        assert np.all(np.isfinite(f.imu.acc)) and np.all(np.isfinite(f.imu.gyro))
        prev = int(t[-1])
    everything = ImuSamples.concat([f.imu for f in frames])
    n = 2 * PERIOD_NS // IMU_NS + 1  # t = 0 .. 0.2 s inclusive
    np.testing.assert_array_equal(everything.t_ns, EPOCH_NS + np.arange(n) * IMU_NS)
    assert len(frames[0].imu) == 1 and len(frames[1].imu) == PERIOD_NS // IMU_NS


def test_truth_matches_the_scene_and_the_trajectory(fast: Rendered) -> None:
    src = fast.source
    world_from_obj = np.stack([as_matrix(b.world_from_obj) for b in src.spec.bricks])
    w, h = 640, 480
    for f in fast.frames:
        truth = f.truth
        assert truth is not None
        world_from_cam = src.trajectory.world_from_cam((f.t_ns - EPOCH_NS) * 1e-9)
        np.testing.assert_allclose(
            truth.cam_from_obj, invert(world_from_cam) @ world_from_obj, atol=1e-9
        )
        np.testing.assert_array_equal(truth.graspable, src.graspable)
        assert truth.graspable.any() and not truth.graspable.all()
        assert truth.visib_fract.shape == (len(src.spec.bricks),)
        assert np.all((truth.visib_fract >= 0) & (truth.visib_fract <= 1))
        assert (truth.visib_fract > 0.95).any() and (truth.visib_fract < 0.5).any()
        # well-visible bricks project into the image through K and cam_from_obj
        seen = truth.visib_fract > 0.5
        uv = project(f.camera_matrix, truth.cam_from_obj[seen, :3, 3])
        assert np.all((uv[:, 0] > 0) & (uv[:, 0] < w) & (uv[:, 1] > 0) & (uv[:, 1] < h))
        np.testing.assert_allclose(truth.up_cam, world_from_cam[:3, :3].T @ [0, 0, 1], atol=1e-12)


def test_truth_up_agrees_with_the_frames_imu_gravity(fast: Rendered) -> None:
    g = fast.source.cfg.imu.gravity
    for f in fast.frames:
        assert f.truth is not None
        up = f.truth.up_cam
        assert abs(np.linalg.norm(up) - 1.0) < 1e-12
        acc_cam = f.imu.acc @ f.cam_from_imu[:3, :3].T
        # specific force = g up + the arm's acceleration (< ~1 m/s^2 early in the approach)
        resid = np.linalg.norm(acc_cam - g * up, axis=1)
        assert resid.max() < 1.5, resid.max()
        last = acc_cam[-1] / np.linalg.norm(acc_cam[-1])
        assert np.degrees(np.arccos(np.clip(last @ up, -1, 1))) < 8.0
        # and is not the gravity vector (pointing down) or in the wrong frame
        assert np.linalg.norm(acc_cam[-1] + g * up) > 15.0


def test_realtime_mode_drops_frames_for_a_slow_consumer_but_no_imu() -> None:
    source = LiveLikeSource(LiveConfig(fps=20.0, frames=6, realtime=True, seed=0))
    got: list[CameraFrame] = []
    start = time.monotonic()
    try:
        for f in source:
            got.append(f)
            time.sleep(0.3)  # slower than 20 fps, even before the render time
    finally:
        source.close()
    indices = [f.index for f in got]
    assert indices[0] == 0 and indices[-1] == 5  # the last frame is still delivered
    assert indices == sorted(set(indices))  # never older, never twice
    assert source.dropped == 6 - len(got) > 0
    period = round(1e9 / 20.0)
    assert [f.t_ns for f in got] == [EPOCH_NS + i * period for i in indices]
    # every IMU sample since the previous delivered frame, across the dropped ones
    imu = ImuSamples.concat([f.imu for f in got])
    n = 5 * period // IMU_NS + 1
    np.testing.assert_array_equal(imu.t_ns, EPOCH_NS + np.arange(n) * IMU_NS)
    assert time.monotonic() - start >= 0.3 * len(got)


def test_realtime_mode_waits_for_a_frames_time() -> None:
    source = LiveLikeSource(LiveConfig(fps=2.0, frames=2, realtime=True, seed=0))
    try:
        start = time.monotonic()
        arrivals = [(f.index, time.monotonic() - start) for f in source]
    finally:
        source.close()
    assert [i for i, _ in arrivals] == [0, 1] and source.dropped == 0
    assert arrivals[1][1] >= 0.5  # frame 1 is due at 0.5 s: a fast consumer waits for it


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [({"fps": 0.0}, "fps"), ({"fps": 500.0}, "fps"), ({"frames": 0}, "frames")],
)
def test_config_refuses_impossible_settings(kwargs: dict[str, Any], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        LiveConfig(**kwargs)
