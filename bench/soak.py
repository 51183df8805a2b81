"""A long run: >= 10,000 frames from an MCAP through the pipeline and both sinks, RSS over time.

    python bench/soak.py [--frames 10000] [--fake-pipeline] [--every 500] [--warmup 1000]
                         [--size 320x240] [--render 0] [--recording IN.mcap] [--out DIR]
                         [--sinks mcap,rerun]

The recording is made cheaply unless given: a loop of 30 images (smooth procedural
ones, or ``--render N`` frames of the live-like rendered source) repeated with new
stamps at 15 fps, a 200 Hz IMU at rest with noise, written by the project's
InputRecorder (ROS 2, JPEG, as realsense-ros would record it). It is then replayed
as ``jenga-stream replay`` does: McapSource -> Runner (gravity, pipeline) -> McapSink
+ RerunSink. The real networks are used when their weights exist; ``--fake-pipeline``
(or missing weights) uses the stand-in :class:`FakePipeline`. RSS is printed every
``--every`` frames; the run fails (exit 1) if it grows more than ``--limit-mb`` (50)
after ``--warmup`` frames. ``--sinks`` picks the sinks (both by default; one alone, or
``none``, tells which part of the run holds memory).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from jenga_stream.streaming.frames import CameraFrame, ImuSamples
from jenga_stream.streaming.sink import FrameList

EPOCH_NS = 1_767_225_600_000_000_000


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def smooth_images(n: int, width: int, height: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float64)
    out = []
    for _ in range(n):
        ph = rng.uniform(0, 2 * np.pi, 3)
        f = rng.uniform(6, 20, 2)
        img = np.stack([128 + 90 * np.sin(xx / f[0] + yy / f[1] + p) for p in ph], axis=-1)
        out.append(np.clip(img, 0, 255).astype(np.uint8))
    return out


def rendered_images(n: int) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
    """(images, K, cam_from_imu) of the live-like rendered source's first ``n`` frames."""
    from jenga_stream.streaming.synthetic import LiveConfig, LiveLikeSource

    src = LiveLikeSource(LiveConfig(frames=n, realtime=False))
    try:
        frames = list(src)
    finally:
        src.close()
    return [f.rgb for f in frames], frames[0].camera_matrix, frames[0].cam_from_imu


def synthetic_frames(
    frames: int,
    *,
    fps: float = 15.0,
    size: tuple[int, int] = (320, 240),
    render: int = 0,
    seed: int = 0,
    loop: int = 30,
) -> Iterator[CameraFrame]:
    """``frames`` camera frames cycling through a short loop of images, with new stamps
    and a 200 Hz IMU at rest (up = -y of the camera, noise, small bias)."""
    if render:
        images, k, cam_from_imu = rendered_images(render)
    else:
        w, h = size
        images = smooth_images(loop, w, h, seed)
        k = np.array([[0.9 * w, 0, w / 2 - 0.5], [0, 0.9 * w, h / 2 - 0.5], [0, 0, 1.0]])
        cam_from_imu = np.eye(4)
    rng = np.random.default_rng(seed)
    up = np.array([0.0, -1.0, 0.0])
    bias_a, bias_g = rng.normal(0, 0.03, 3), rng.normal(0, 0.003, 3)
    dt_ns, imu_ns = round(1e9 / fps), 5_000_000
    t_imu = EPOCH_NS - imu_ns * 10
    for i in range(frames):
        t = EPOCH_NS + i * dt_ns
        ts = np.arange(t_imu + imu_ns, t + 1, imu_ns, dtype=np.int64)
        t_imu = int(ts[-1]) if len(ts) else t_imu
        acc = up * 9.81 + bias_a + rng.normal(0, 0.02, (len(ts), 3))
        gyro = bias_g + rng.normal(0, 0.002, (len(ts), 3))
        yield CameraFrame(i, t, images[i % len(images)], k, cam_from_imu, ImuSamples(ts, acc, gyro))


def make_recording(path: Path, frames: int, **kw: object) -> Path:
    from recorders.input_recorder import InputRecorder

    t0 = time.perf_counter()
    with InputRecorder(path, "ros2", object_source={}) as rec:
        for f in synthetic_frames(frames, **kw):  # type: ignore[arg-type]
            rec.write(f)
    mb = path.stat().st_size / 1e6
    print(
        f"recording: {frames} frames, {mb:.0f} MB in {time.perf_counter() - t0:.0f} s", flush=True
    )
    return path


def _pipeline(fake: bool) -> object:
    from jenga_stream.streaming.fake_pipeline import FakePipeline

    if fake:
        return FakePipeline()
    from jenga_stream.pipeline import Pipeline

    try:
        return Pipeline()
    except (FileNotFoundError, ValueError) as exc:
        print(f"no real pipeline ({exc}); using --fake-pipeline", flush=True)
        return FakePipeline()


def soak(
    recording: Path,
    out: Path,
    *,
    fake: bool,
    every: int,
    warmup: int,
    limit_mb: float,
    max_frames: int | None = None,
    sinks_wanted: tuple[str, ...] = ("mcap", "rerun"),
) -> int:
    from jenga_stream.streaming.mcap import McapSource
    from jenga_stream.streaming.runner import Runner
    from recorders.mcap_sink import McapSink
    from recorders.rerun_sink import RerunSink

    pipeline = _pipeline(fake)
    kind = type(pipeline).__name__
    source = McapSource(recording)
    box = pipeline.box.extents  # type: ignore[attr-defined]
    extents = (float(box[0]), float(box[1]), float(box[2]))
    out.mkdir(parents=True, exist_ok=True)
    for p in (out / "soak.mcap", out / "soak.rrd"):
        p.unlink(missing_ok=True)
    sinks: list[Any] = []
    if "mcap" in sinks_wanted:
        sinks.append(McapSink(out / "soak.mcap", object_extents=extents))
    if "rerun" in sinks_wanted:
        sinks.append(RerunSink(out / "soak.rrd", object_extents=extents))
    names = " + ".join(type(s).__name__ for s in sinks) or "no sinks"
    samples: list[tuple[int, float]] = []
    t0 = time.perf_counter()

    def frames() -> Iterator[CameraFrame]:
        for n, frame in enumerate(source, start=1):
            yield frame
            if n % every == 0 or n == warmup:
                samples.append((n, rss_mb()))
                base = next((r for k, r in samples if k == warmup), None)
                growth = "" if base is None else f" ({samples[-1][1] - base:+.1f} MB since warm-up)"
                rate = n / (time.perf_counter() - t0)
                print(
                    f"frame {n:6d}: RSS {samples[-1][1]:7.1f} MB{growth}, {rate:.1f} frames/s",
                    flush=True,
                )

    print(f"soak: {recording} through {kind} and {names}; RSS {rss_mb():.1f} MB", flush=True)
    summary = Runner(FrameList(frames()), pipeline, sinks, progress=False).run(max_frames)
    closed = rss_mb()
    print(summary.text())
    base = next((r for k, r in samples if k == warmup), None)
    if base is None:
        print(f"fewer than --warmup {warmup} frames: no growth figure")
        return 0
    after = [r for k, r in samples if k >= warmup]
    growth, peak = after[-1] - base, max(after) - base
    sizes = ", ".join(f"{p.name} {p.stat().st_size / 1e6:.0f} MB" for p in sorted(out.iterdir()))
    print(
        f"RSS at warm-up ({warmup} frames) {base:.1f} MB; at frame {samples[-1][0]} "
        f"{after[-1]:.1f} MB: growth {growth:+.1f} MB (peak {peak:+.1f} MB; limit "
        f"{limit_mb:.0f} MB); after closing the sinks {closed:.1f} MB; {sizes}"
    )
    return 0 if peak < limit_mb else 1


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--frames", type=int, default=10_000)
    p.add_argument("--fps", type=float, default=15.0)
    p.add_argument("--size", default="320x240", help="WxH of the procedural images")
    p.add_argument("--render", type=int, default=0, help="loop N rendered frames instead")
    p.add_argument("--recording", type=Path, default=None, help="replay this MCAP instead")
    p.add_argument("--out", type=Path, default=None, help="where outputs go (default: temp)")
    p.add_argument("--fake-pipeline", action="store_true", help="the stand-in pipeline")
    p.add_argument("--every", type=int, default=500, help="print RSS every N frames")
    p.add_argument("--warmup", type=int, default=1000)
    p.add_argument("--limit-mb", type=float, default=50.0)
    p.add_argument("--sinks", default="mcap,rerun", help="comma-separated: mcap, rerun, none")
    args = p.parse_args(argv)
    w, h = (int(v) for v in args.size.lower().split("x"))
    with tempfile.TemporaryDirectory(prefix="soak-") as tmp:
        out = args.out or Path(tmp)
        rec = args.recording
        if rec is None:
            rec = make_recording(
                Path(tmp) / "soak_in.mcap",
                args.frames,
                fps=args.fps,
                size=(w, h),
                render=args.render,
            )
        return soak(
            rec,
            out,
            fake=args.fake_pipeline,
            every=args.every,
            warmup=args.warmup,
            limit_mb=args.limit_mb,
            sinks_wanted=tuple(x.strip() for x in args.sinks.split(",")),
        )


if __name__ == "__main__":
    sys.exit(main())
