"""Distance error of the pose stage by visible fraction, GT boxes, for several pose weights
side by side (the same bricks, one run).

    python bench/pose_distance.py --data data/bricks --split val \
        --weights jenga_stream/weights/pose.pt out/pose_amodal.pt [--every 5] [--visible-codes]
        [--compare-refinements]

Every ``every``-th image; all its GT visible boxes (visib >= 0.1, as ``evaluate-pose
--boxes gt``) go through the pose stage (as shipped: soft refinement on, mask-area
correction off). Per visible-fraction bin: the share of poses solved, the relative
distance error along the ray through the GT centre (p10 / p50 / p90; > 0: too far), the
share off by more than 3% (an unsolved pose counts as off), the share too near by more
than 3%, and ADD-S < 0.1 d. ``--visible-codes`` adds, for an amodal net, a row with its
codes read under the visible mask only. ``--compare-refinements`` adds, for each weights
file, rows for the other three settings of the soft refinement (pose/soft.py) and the
mask-area correction (pose/depth.py).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np

from jenga_stream.detections import Detections
from jenga_stream.detector.data import load_rgb
from jenga_stream.evaluation import errors
from jenga_stream.pose.infer import PoseEstimator
from jenga_stream.pose.samples import Instance, by_image, read_instances
from jenga_stream.weights_io import load_weights

BINS = ((0.85, 1.01), (0.5, 0.85), (0.1, 0.5))


def measure(
    est: PoseEstimator, images: list[list[Instance]], model: errors.ErrorModel
) -> np.ndarray:
    """Rows (visib, relative distance error or NaN if unsolved, ADD-S in metres)."""
    rows = []
    for insts in images:
        rgb = load_rgb(insts[0].rgb_path)
        boxes = np.stack([i.box for i in insts]).astype(np.float32)
        p = est(rgb, insts[0].camera_matrix, Detections(boxes, np.ones(len(boxes), np.float32)))
        for k, inst in enumerate(insts):
            if not p.ok[k]:
                rows.append((inst.visib, np.nan, np.inf))
                continue
            t_gt, t = inst.cam_from_obj[:3, 3], p.cam_from_obj[k, :3, 3]
            dist = float(np.linalg.norm(t_gt))
            rel = (float(t @ t_gt) / dist - dist) / dist
            e = errors.adds(
                model,
                p.cam_from_obj[k : k + 1, :3, :3],
                t[None],
                inst.cam_from_obj[None, :3, :3],
                t_gt[None],
            )
            rows.append((inst.visib, rel, float(e[0, 0])))
    return np.array(rows, np.float64).reshape(-1, 3)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--split", default="val")
    ap.add_argument("--weights", type=Path, nargs="+", required=True)
    ap.add_argument("--every", type=int, default=5)
    ap.add_argument("--visible-codes", action="store_true")
    ap.add_argument("--compare-refinements", action="store_true")
    args = ap.parse_args()
    model = errors.load_error_model(args.data / "models")
    grouped = by_image(read_instances(args.data / args.split, min_visib=0.1))
    images = [grouped[k] for k in sorted(grouped)[:: args.every]]
    print(f"# {args.data / args.split}: {len(images)} images, {sum(map(len, images))} bricks")
    print(
        f"{'weights':34s} {'codes':7s} {'soft':4s} {'area':4s} {'visib':9s} {'n':>5s} "
        f"{'solved':>6s} "
        f"{'p10':>6s} {'p50':>6s} {'p90':>6s} {'>3%':>5s} {'<-3%':>5s} {'ADD-S':>6s}"
    )
    for path in args.weights:
        variants = [True]
        if args.visible_codes and load_weights(path, "pose")["config"]["model"].get("amodal"):
            variants.append(False)
        refinements = [(True, False)]  # (soft refinement, area correction): as shipped
        if args.compare_refinements:
            refinements += [(False, True), (True, True), (False, False)]
        for hidden, (soft, area) in ((h, r) for h in variants for r in refinements):
            est = PoseEstimator.with_refinements(path, soft=soft, area=area, read_hidden=hidden)
            rows = measure(est, images, model)
            codes = "amodal" if est.config.model.amodal and hidden else "visible"
            for lo, hi in BINS:
                label = (
                    f"{est.weights_id:34s} {codes:7s} {'on' if soft else 'off':4s} "
                    f"{'on' if area else 'off':4s} "
                    f"{lo:.2f}-{min(hi, 1.0):.2f}"
                )
                s = rows[(rows[:, 0] >= lo) & (rows[:, 0] < hi)]
                solved = np.isfinite(s[:, 1])
                if not solved.any():
                    print(f"{label} {len(s):5d} n/a")
                    continue
                q = 100 * np.percentile(s[solved, 1], [10, 50, 90])
                off = np.mean(~solved | (np.abs(np.nan_to_num(s[:, 1], nan=1.0)) > 0.03))
                print(
                    f"{label} {len(s):5d} "
                    f"{solved.mean():6.3f} {q[0]:+5.1f}% {q[1]:+5.1f}% {q[2]:+5.1f}% "
                    f"{off:5.3f} {np.mean(np.nan_to_num(s[:, 1], nan=0.0) < -0.03):5.3f} "
                    f"{np.mean(s[:, 2] < 0.1 * model.diameter):6.3f}"
                )


if __name__ == "__main__":
    main()
