"""Whole pipeline per 640x480 frame, per stage, on frames with many visible bricks.

    python bench/pipeline.py --data DATA/test [--frames 20] [--min-bricks 30] [--max-bricks 40]
        [--detector-weights P] [--pose-weights P]

Frames: the first images of a rendered split whose GT has between --min-bricks and
--max-bricks bricks with a visible pixel; gravity from the dataset's IMU reading.
Each frame runs once to warm up, then is timed. Prints p50/p90 per stage, side by side
in one run: the shipped default (the runtime ``auto`` picks on this CPU; the soft
refinement of pose/soft.py, no mask-area correction), the same runtime with the other
pose refinements (the area correction, no soft refinement), and eager torch fp32 with
the shipped refinements; plus the detections and picks per frame. Both refinements are
timed inside "pnp_and_masks". bench/backends.py compares every runtime.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np
from frames import crowded_frames

from jenga_stream.detector.infer import Detector
from jenga_stream.gravity import GravityEstimate
from jenga_stream.pipeline import Pipeline
from jenga_stream.pose.infer import PoseEstimator
from jenga_stream.runtime.choice import choose

STAGES = ("detect", "pose_network", "pnp_and_masks", "visibility", "select", "total")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, required=True, help="a BOP split directory")
    p.add_argument("--frames", type=int, default=20)
    p.add_argument("--min-bricks", type=int, default=30)
    p.add_argument("--max-bricks", type=int, default=40)
    p.add_argument("--detector-weights", type=Path, default=None)
    p.add_argument("--pose-weights", type=Path, default=None)
    args = p.parse_args()
    frames = crowded_frames(args.data, args.frames, args.min_bricks, args.max_bricks)
    vis = [f.visible_bricks for f in frames]
    print(f"# {len(frames)} frames, {min(vis)}-{max(vis)} visible bricks (GT), 640x480")
    auto, fp32 = choose(), choose("torch", "fp32")
    print(f"# CPU {auto.cpu.describe()}")
    rt_name = f"{auto.backend} {auto.precision}"
    variants = (  # (name, runtime, soft refinement, area correction)
        (f"shipped default ({rt_name}; soft refinement, no area correction)", auto, True, False),
        (f"{rt_name}; area correction, no soft refinement", auto, False, True),
        ("torch fp32 (soft refinement, no area correction)", fp32, True, False),
    )
    for name, rt, soft, area in variants:
        pose = PoseEstimator.with_refinements(args.pose_weights, soft=soft, area=area, runtime=rt)
        pipe = Pipeline(Detector(args.detector_weights, runtime=rt), pose)
        times: dict[str, list[float]] = {s: [] for s in STAGES}
        dets, picks = [], []
        for f in frames:
            g = GravityEstimate.from_up(f.up_cam)
            pipe(f.rgb, f.camera_matrix, g)  # warm-up on this frame
            r = pipe(f.rgb, f.camera_matrix, g)
            for s in STAGES:
                times[s].append(r.timings_ms[s])
            dets.append(len(r))
            picks.append(len(r.selection.picks))
        print(f"{name}: {np.mean(dets):.1f} detections/frame, {np.mean(picks):.2f} picks/frame")
        for s in STAGES:
            v = np.array(times[s])
            print(
                f"  {s:<14} p50 {np.percentile(v, 50):7.1f} ms   p90 {np.percentile(v, 90):7.1f} ms"
            )


if __name__ == "__main__":
    main()
