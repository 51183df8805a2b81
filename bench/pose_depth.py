"""Choose the mask-area depth correction (pose/depth.py) on the VAL split.

    python bench/pose_depth.py --data DATA/val [--every 5] [--weights P]

Every ``every``-th image; all its GT visible boxes (visib >= 0.1, as
``evaluate-pose --boxes gt``) go through the pose stage once with the correction
off; then each setting of (c, alpha, min_free) rescales the same PnP poses.
Prints ADD-S < 0.1 d recall and AR_MSSD for visib >= 0.8 and >= 0.1, and the
correction's cost per frame.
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
from jenga_stream.pose.depth import AreaDepthConfig, depth_scales
from jenga_stream.pose.infer import PoseEstimator
from jenga_stream.pose.samples import by_image, read_instances

#: (c, alpha, min_free[, max_step, clip]); None: no correction (PnP alone).
#: Without a step limit the row has none (max_step = inf).
SETTINGS: list[tuple[float, ...] | None] = [
    None,
    *((c, a, g) for c in (0.985, 0.99) for a in (0.5, 0.75) for g in (0.0, 0.7, 0.85)),
    (0.99, 1.0, 0.85),
    (1.0, 0.75, 0.85),
    # the step limit, then its neighbours (c, alpha, min_free, max_step, 1 clip / 0 skip)
    (0.99, 0.75, 0.85, 0.05, 0),
    (0.99, 0.75, 0.85, 0.03, 0),
    (0.99, 0.75, 0.85, 0.03, 1),
    (0.99, 0.75, 0.85, 0.05, 1),
    (0.99, 0.75, 0.7, 0.03, 1),
    (0.99, 0.85, 0.85, 0.03, 1),
    (0.995, 0.8, 0.85, 0.03, 1),
    (0.99, 0.8, 0.85, 0.04, 1),
]


def config_of(setting: tuple[float, ...] | None) -> AreaDepthConfig:
    if setting is None:
        return AreaDepthConfig(enabled=False)
    c, alpha, min_free = setting[:3]
    if len(setting) < 5:
        return AreaDepthConfig(
            mask_to_silhouette=c, weight=alpha, min_free=min_free, max_step=float("inf")
        )
    return AreaDepthConfig(
        mask_to_silhouette=c,
        weight=alpha,
        min_free=min_free,
        max_step=setting[3],
        beyond="clip" if setting[4] else "skip",
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, required=True, help="a BOP split directory (val)")
    p.add_argument("--weights", type=Path, default=None)
    p.add_argument("--every", type=int, default=5, help="use every k-th image")
    p.add_argument("--offset", type=int, default=0, help="starting at this image")
    args = p.parse_args()
    model = errors.load_error_model(args.data.parent / "models")
    d = model.diameter
    grouped = by_image(read_instances(args.data, min_visib=0.1))
    keys = sorted(grouped)[args.offset :: args.every]
    est = PoseEstimator(args.weights, area_depth=AreaDepthConfig(enabled=False))
    rows: dict[int, list[tuple[float, float, float]]] = {k: [] for k in range(len(SETTINGS))}
    secs = 0.0
    for key in keys:
        insts = grouped[key]
        rgb = load_rgb(insts[0].rgb_path)
        k_mat = insts[0].camera_matrix
        boxes = np.stack([i.box for i in insts]).astype(np.float32)
        poses = est(rgb, k_mat, Detections(boxes, np.ones(len(boxes), np.float32)))
        r_g = np.stack([i.cam_from_obj[:3, :3] for i in insts])
        t_g = np.stack([i.cam_from_obj[:3, 3] for i in insts])
        visib = np.array([i.visib for i in insts])
        t0 = time.perf_counter()  # the shipped setting's cost
        depth_scales(
            est.object_model,
            poses.cam_from_obj,
            poses.ok,
            poses.masks,
            k_mat,
            AreaDepthConfig(),
        )
        secs += time.perf_counter() - t0
        for s, setting in enumerate(SETTINGS):
            cfg = config_of(setting)
            scale = depth_scales(
                est.object_model,
                poses.cam_from_obj,
                poses.ok,
                poses.masks,
                k_mat,
                cfg,
            )
            r_e, t_e = poses.cam_from_obj[:, :3, :3], poses.cam_from_obj[:, :3, 3] * scale[:, None]
            for j in range(len(insts)):
                if not poses.ok[j]:
                    rows[s].append((visib[j], np.inf, np.inf))
                    continue
                one = (r_e[j : j + 1], t_e[j : j + 1], r_g[j : j + 1], t_g[j : j + 1])
                rows[s].append(
                    (
                        visib[j],
                        float(errors.adds(model, *one)[0, 0]),
                        float(errors.mssd(model, *one)[0, 0]),
                    )
                )
    print(
        f"# {len(keys)} val images (every {args.every}-th from {args.offset}), "
        f"weights {est.weights_id}"
    )
    print(f"# shipped correction: {1000 * secs / len(keys):.2f} ms per frame (1 thread)")
    print(
        f"{'c':>6} {'alpha':>5} {'free':>5}   visib>=0.8: ADD-S  AR_MSSD     n"
        f"   visib>=0.1: ADD-S  AR_MSSD     n"
    )
    for s, setting in enumerate(SETTINGS):
        arr = np.array(rows[s])
        cells = []
        for min_visib in (0.8, 0.1):
            sel = arr[arr[:, 0] >= min_visib]
            ar = np.mean([(sel[:, 2] < t * d).mean() for t in THRESHOLDS])
            cells.append(f"{(sel[:, 1] < 0.1 * d).mean():17.3f} {ar:8.3f} {len(sel):5d}")
        name = (
            "  (off)" + " " * 12
            if setting is None
            else "{:6.3f} {:5.2f} {:5.2f}".format(*setting[:3])
            + (f" {setting[3]:.2f} {'clip' if setting[4] else 'skip'}" if len(setting) > 4 else "")
        )
        print(f"{name}   {cells[0]}   {cells[1]}", flush=True)


if __name__ == "__main__":
    main()
