"""COCO-style detector evaluation with pycocotools, plus recall on the graspable bricks.

GT: visible boxes of bricks with ``visib_fract >= min_visib`` (default 0.1).
Bricks seen less than that are marked ``iscrowd`` so that a detection on them
is neither a TP nor an FP (it is ignored), as COCO does for crowd regions.
``recall50_graspable``: graspable bricks of that GT (visible fraction >= min_visib)
matched one-to-one (greedy by score) by a detection with IoU >= 0.5 among the
detections at the operating threshold. Graspability is a 3D label (SPEC section 5):
about 5% of graspable bricks are almost entirely outside the frame or hidden (some
are a single pixel), so no image detector can find them; they are crowd regions for
AP and ``recall50_graspable_all`` reports the recall with them counted as misses.
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from jenga_stream.detections import Detections
from jenga_stream.detector.data import ImageBoxes
from jenga_stream.detector.postprocess import iou_matrix


def graspable_recall(
    dets: Detections, item: ImageBoxes, score_threshold: float, min_visib: float = 0.0
) -> tuple[int, int]:
    """(matched, total) graspable bricks with visible fraction >= ``min_visib`` at IoU >= 0.5."""
    gt = item.boxes[item.graspable & (item.visib >= min_visib)]
    if len(gt) == 0:
        return 0, 0
    d = dets[dets.scores >= score_threshold]
    if len(d) == 0:
        return 0, len(gt)
    iou = iou_matrix(d.xyxy[np.argsort(-d.scores)], gt)
    taken = np.zeros(len(gt), bool)
    for row in iou:
        row = np.where(taken, -1, row)
        j = int(row.argmax())
        if row[j] >= 0.5:
            taken[j] = True
    return int(taken.sum()), len(gt)


def coco_scores(
    detect: Callable[[ImageBoxes], Detections],
    items: Iterable[ImageBoxes],
    *,
    min_visib: float = 0.1,
    score_threshold: float = 0.3,
) -> dict[str, float | int]:
    images: list[dict[str, Any]] = []
    anns: list[dict[str, Any]] = []
    results: list[dict[str, Any]] = []
    matched = total = matched_all = total_all = 0
    for image_id, item in enumerate(items):
        images.append({"id": image_id, "width": 640, "height": 480})
        for box, vis in zip(item.boxes, item.visib, strict=True):
            x0, y0, x1, y1 = (float(v) for v in box)
            anns.append(
                {
                    "id": len(anns) + 1,
                    "image_id": image_id,
                    "category_id": 1,
                    "bbox": [x0, y0, x1 - x0, y1 - y0],
                    "area": (x1 - x0) * (y1 - y0),
                    "iscrowd": int(vis < min_visib),
                }
            )
        dets = detect(item)
        for (x0, y0, x1, y1), s in zip(dets.xyxy.tolist(), dets.scores.tolist(), strict=True):
            results.append(
                {
                    "image_id": image_id,
                    "category_id": 1,
                    "bbox": [x0, y0, x1 - x0, y1 - y0],
                    "score": s,
                }
            )
        m, t = graspable_recall(dets, item, score_threshold, min_visib)
        matched, total = matched + m, total + t
        m, t = graspable_recall(dets, item, score_threshold)
        matched_all, total_all = matched_all + m, total_all + t
    if not images:
        raise ValueError("no images to evaluate")
    gt = COCO()
    gt.dataset = {"images": images, "annotations": anns, "categories": [{"id": 1, "name": "brick"}]}
    with contextlib.redirect_stdout(io.StringIO()):
        gt.createIndex()
        if results:
            dt = gt.loadRes(results)
            ev = COCOeval(gt, dt, iouType="bbox")
            ev.params.maxDets = [1, 10, 100]
            ev.evaluate()
            ev.accumulate()
            ev.summarize()
            ap, ap50 = float(ev.stats[0]), float(ev.stats[1])
        else:
            ap = ap50 = 0.0
    return {
        "ap": max(ap, 0.0),
        "ap50": max(ap50, 0.0),
        "recall50_graspable": matched / total if total else 0.0,
        "n_images": len(images),
        "n_graspable": total,
        "recall50_graspable_all": matched_all / total_all if total_all else 0.0,
        "n_graspable_all": total_all,
        "score_threshold": score_threshold,
        "min_visib": min_visib,
    }
