"""Choose the pose decoding settings on the VAL split: ADD-S recall and PnP cost per setting.

    python bench/pose_decoding.py --data DATA/val [--weights P] [--instances 300] [--last N]

GT visible boxes of bricks with visib_fract >= 0.5 (every k-th instance, spread over
the split) are decoded with each setting of (bit_margin, min_bits, reprojection_px, LM
iterations, max points); prints ADD-S < 0.1 d recall, BOP-style AR_MSSD and the PnP +
mask ms per RoI.
The network runs once per RoI (its logits are kept); only the decoding differs between
rows.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np

from jenga_stream.detections import Detections
from jenga_stream.detector.data import load_rgb
from jenga_stream.evaluation import errors
from jenga_stream.evaluation.matching import THRESHOLDS
from jenga_stream.pose.decoding import RoI
from jenga_stream.pose.infer import PoseEstimator
from jenga_stream.pose.samples import read_instances

#: (bit_margin, min_bits, reprojection_px, LM refinement iterations, max points[, LM on the
#: inliers among all correspondences (default False: the sessions-2/3 rows)])
SETTINGS: list[tuple[float | int | bool, ...]] = [
    (0.0, 1, 3.0, 20, 200),
    (0.0, 1, 10.0, 20, 200),
    (0.25, 4, 5.0, 20, 200),
    (0.25, 4, 10.0, 20, 200),
    (0.25, 4, 20.0, 20, 200),
    (0.1, 4, 10.0, 20, 200),
    (0.15, 4, 10.0, 20, 200),
    (0.35, 4, 10.0, 20, 200),
    (0.4, 4, 10.0, 20, 200),
    (0.25, 6, 10.0, 20, 200),
    (0.25, 4, 10.0, 10, 200),
    (0.25, 4, 10.0, 5, 200),
    (0.25, 4, 10.0, 10, 100),
    (0.25, 4, 10.0, 10, 400),
    (0.25, 4, 10.0, 10, 800),
    (0.25, 5, 10.0, 10, 200),
    (0.25, 6, 10.0, 10, 200),
    (0.25, 7, 10.0, 10, 200),
    (0.25, 6, 15.0, 10, 200),
    (0.25, 6, 20.0, 10, 200),
    (0.25, 6, 10.0, 10, 400),
    (0.25, 7, 10.0, 10, 400),
    (0.25, 7, 15.0, 10, 200),
    (0.25, 8, 10.0, 10, 200),
    (0.25, 9, 10.0, 10, 200),
    (0.35, 7, 10.0, 10, 200),
    (0.15, 7, 10.0, 10, 200),
    # the refinement on all the inliers, beside the shipped setting (inliers only)
    (0.25, 7, 10.0, 10, 400, False),
    (0.25, 7, 10.0, 10, 400, True),
    (0.25, 7, 10.0, 5, 400, True),
    (0.25, 7, 10.0, 10, 200, True),
]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, required=True, help="a BOP split directory (val)")
    p.add_argument("--weights", type=Path, default=None)
    p.add_argument("--instances", type=int, default=300)
    p.add_argument("--last", type=int, default=0, help="only the last N settings (0: all)")
    args = p.parse_args()
    model = errors.load_error_model(args.data.parent / "models")
    d = model.diameter
    everything = read_instances(args.data, min_visib=0.5)
    step = max(1, len(everything) // args.instances)
    insts = everything[::step][: args.instances]
    base = PoseEstimator(args.weights)
    cached = []
    for inst in insts:
        rgb = load_rgb(inst.rgb_path)
        roi = RoI.around(inst.box.astype(np.float32))
        cached.append((rgb, inst, base.logits(rgb, [roi])))
    print(f"# {len(insts)} val instances (visib >= 0.5), weights {base.weights_id}")
    print(
        f"{'margin':>6} {'min':>4} {'px':>5} {'LM':>3} {'pts':>4} {'all':>3}  {'ADD-S<0.1d':>10} "
        f"{'AR_MSSD':>8} "
        f"{'ms/RoI':>7}"
    )
    for setting in SETTINGS[-args.last :] if args.last else SETTINGS:
        margin, min_bits, px, lm, pts = setting[:5]
        on_all = bool(setting[5]) if len(setting) > 5 else False
        est = PoseEstimator(
            args.weights,
            bit_margin=margin,
            min_bits=min_bits,
            reprojection_px=px,
            refine_iterations=lm,
            max_points=pts,
            refine_on_all=on_all,
            decode_threads=1,
        )
        ok_adds, recalls, secs = [], [], 0.0
        for rgb, inst, out in cached:
            # the cached logits; the codes are read with this setting's bit margin
            est.logits = lambda _rgb, _rois, d=out: d  # type: ignore[method-assign,misc]
            t = time.perf_counter()
            r = est(
                rgb,
                inst.camera_matrix,
                Detections(inst.box[None].astype(np.float32), np.ones(1, np.float32)),
            )
            secs += time.perf_counter() - t
            gt_r, gt_t = inst.cam_from_obj[None, :3, :3], inst.cam_from_obj[None, :3, 3]
            if r.ok[0]:
                e_r, e_t = r.cam_from_obj[:, :3, :3], r.cam_from_obj[:, :3, 3]
                a = float(errors.adds(model, e_r, e_t, gt_r, gt_t).ravel()[0])
                m = float(errors.mssd(model, e_r, e_t, gt_r, gt_t).ravel()[0])
            else:
                a = m = np.inf
            ok_adds.append(a < 0.1 * d)
            recalls.append(np.mean([m < th * d for th in THRESHOLDS]))
        print(
            f"{margin:6.2f} {min_bits:4d} {px:5.1f} {lm:3d} {pts:4d} "
            f"{'yes' if on_all else 'no':>3}  {np.mean(ok_adds):10.3f} "
            f"{np.mean(recalls):8.3f} {1000 * secs / len(cached):7.2f}",
            flush=True,
        )


if __name__ == "__main__":
    main()
