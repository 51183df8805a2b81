"""Pose accuracy per GT instance, with GT boxes or the detector's boxes as RoIs.

For every brick with ``visib_fract >= 0.1``: its RoI is its GT visible box, or
the detection with the highest IoU (>= 0.5) to it; a brick no detection covers
counts as a failure at every threshold. Reported per visibility bucket:
``adds_recall_0.1d`` (ADD-S < 0.1 d) and ``ar_mssd`` (BOP-style mean recall of
MSSD over 0.05..0.50 d), and the mean IoU of the predicted visible mask with
the GT modal mask for bricks with ``visib_fract >= 0.5``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from jenga_stream.detections import Detections
from jenga_stream.detector.data import load_rgb
from jenga_stream.detector.postprocess import iou_matrix
from jenga_stream.evaluation import errors
from jenga_stream.evaluation.matching import THRESHOLDS
from jenga_stream.pose.infer import PoseEstimator
from jenga_stream.pose.samples import by_image, read_instances


def evaluate_pose(
    data: Path,
    split: str,
    estimator: PoseEstimator,
    detect: Callable[[np.ndarray], Detections] | None = None,
    *,
    limit: int | None = None,
) -> dict[str, Any]:
    model = errors.load_error_model(data / "models")
    d = model.diameter
    images = by_image(read_instances(data / split, min_visib=0.1, limit=limit))
    rows = []  # (visib, adds, mssd, mask_iou)
    for insts in images.values():
        rgb = load_rgb(insts[0].rgb_path)
        gt_boxes = np.stack([i.box for i in insts]).astype(np.float32)
        if detect is None:
            boxes, found = gt_boxes, np.ones(len(insts), bool)
        else:
            dets = detect(rgb)
            if len(dets) == 0:
                boxes, found = gt_boxes, np.zeros(len(insts), bool)
            else:
                iou = iou_matrix(gt_boxes, dets.xyxy)
                best = iou.argmax(axis=1)
                boxes = dets.xyxy[best]
                found = iou[np.arange(len(insts)), best] >= 0.5
        poses = estimator(
            rgb, insts[0].camera_matrix, Detections(boxes, np.ones(len(boxes), np.float32))
        )
        for k, inst in enumerate(insts):
            if not (found[k] and poses.ok[k]):
                rows.append((inst.visib, np.inf, np.inf, 0.0))
                continue
            r_e, t_e = poses.cam_from_obj[k : k + 1, :3, :3], poses.cam_from_obj[k : k + 1, :3, 3]
            r_g, t_g = inst.cam_from_obj[None, :3, :3], inst.cam_from_obj[None, :3, 3]
            e_adds = float(errors.adds(model, r_e, t_e, r_g, t_g)[0, 0])
            e_mssd = float(errors.mssd(model, r_e, t_e, r_g, t_g)[0, 0])
            gt_png = cv2.imread(str(inst.mask_path), cv2.IMREAD_GRAYSCALE)
            if gt_png is None:
                raise FileNotFoundError(f"{inst.mask_path} is missing or unreadable")
            gt_mask = gt_png > 0
            pm = poses.masks.full(k)
            union = (pm | gt_mask).sum()
            rows.append(
                (inst.visib, e_adds, e_mssd, float((pm & gt_mask).sum() / union) if union else 0.0)
            )
    arr = np.array(rows, dtype=np.float64).reshape(-1, 4)

    def bucket(min_visib: float) -> dict[str, float | int]:
        sel = arr[arr[:, 0] >= min_visib]
        if len(sel) == 0:
            return {"adds_recall_0.1d": 0.0, "ar_mssd": 0.0, "n": 0}
        return {
            "adds_recall_0.1d": float((sel[:, 1] < 0.1 * d).mean()),
            "ar_mssd": float(np.mean([(sel[:, 2] < t * d).mean() for t in THRESHOLDS])),
            "n": len(sel),
        }

    masks = arr[arr[:, 0] >= 0.5, 3]
    return {
        "visib_0.8": bucket(0.8),
        "visib_0.1": bucket(0.1),
        "mask_iou_visib_0.5": float(masks.mean()) if len(masks) else 0.0,
        "boxes": "gt" if detect is None else "detector",
        "n_images": len(images),
        "weights": estimator.weights_id,
        "depth_correction": asdict(estimator.area_depth),
        "soft_refine": asdict(estimator.soft_refine),
    }
