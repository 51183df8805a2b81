"""Pose stage cost: network and PnP separately, for 1 and 40 RoIs a frame, side by side in
one run: the runtime ``auto`` picks on this CPU and eager torch fp32, each with the shipped
refinements (the soft refinement of pose/soft.py, no mask-area depth correction), and the
``auto`` runtime with the other refinements (the area correction, no soft refinement).

    python bench/pose.py --data DATA/test [--weights PATH] [--frames 10] [--repeat 3]

RoIs are the GT visible boxes of a rendered split (repeated to reach 40; repeated RoIs
cover each other, so the depth correction computes every silhouette, then declines them).
"network": the crops, the forward pass and the mask probabilities; "PnP+mask": reading
the codes under the masks, the correspondences, RANSAC PnP and refinement, the pasted
masks, and the soft refinement or the depth correction. Each frame runs once to warm up
on its shape, then ``--repeat`` times timed; p50 and p90 are over all timed calls.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np

from jenga_stream.detections import Detections
from jenga_stream.detector.data import load_rgb
from jenga_stream.pose.infer import PoseEstimator
from jenga_stream.pose.samples import read_instances
from jenga_stream.runtime.choice import choose


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True, help="a BOP split directory")
    parser.add_argument("--weights", type=Path, default=None)
    parser.add_argument("--frames", type=int, default=10)
    parser.add_argument("--repeat", type=int, default=3, help="timed calls per frame")
    args = parser.parse_args()
    by_image: dict[tuple[int, int], list] = {}
    for inst in read_instances(args.data, min_visib=0.1):
        by_image.setdefault(inst.key, []).append(inst)
        if len(by_image) > args.frames:
            break
    frames = list(by_image.values())[: args.frames]
    print(f"# {len(frames)} frames; RoIs from GT visible boxes")
    auto, fp32 = choose(), choose("torch", "fp32")
    print(f"# CPU {auto.cpu.describe()}")
    variants = (  # (name, runtime, soft refinement, area correction)
        (f"{auto.backend} {auto.precision} (auto)", auto, True, False),
        ("torch fp32", fp32, True, False),
        (f"{auto.backend} {auto.precision}, area corr.", auto, False, True),
    )
    for name, rt, soft, area in variants:
        est = PoseEstimator.with_refinements(args.weights, soft=soft, area=area, runtime=rt)
        for n_roi in (1, 40):
            net, pnp = [], []
            for insts in frames:
                rgb = load_rgb(insts[0].rgb_path)
                boxes = np.stack([insts[i % len(insts)].box for i in range(n_roi)]).astype(
                    np.float32
                )
                dets = Detections(boxes, np.ones(n_roi, np.float32))
                est(rgb, insts[0].camera_matrix, dets)  # warm-up on this shape
                for _ in range(max(1, args.repeat)):
                    out = est(rgb, insts[0].camera_matrix, dets)
                    net.append(out.timings_ms["network"])
                    pnp.append(out.timings_ms["pnp_and_masks"])
            n50, p50 = np.percentile(net, 50), np.percentile(pnp, 50)
            t50, t90 = np.percentile(np.add(net, pnp), [50, 90])
            print(
                f"{name:<28} {n_roi:>2} RoIs: network p50 {n50:7.1f} ms ({n50 / n_roi:5.2f}/RoI)  "
                f"PnP+mask p50 {p50:7.1f} ms ({p50 / n_roi:5.2f}/RoI)  total {n50 + p50:7.1f} ms"
                f"  (per call p50 {t50:6.1f}, p90 {t90:6.1f})"
            )


if __name__ == "__main__":
    main()
