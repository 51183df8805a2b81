"""COCO-format annotations per scene (``scene_gt_coco.json``), as the BOP toolkit lays them out.

One annotation per brick with at least one visible pixel: ``segmentation`` is
the RLE of the modal (visible) mask, ``bbox`` its [x, y, w, h], ``area`` its
pixel count. Extra keys (ignored by COCO readers): ``gt_id`` (index into
``scene_gt``), ``visib_fract``, ``graspable``, ``bbox_obj`` (amodal box).
Image ids are BOP ``im_id``s; the category is the BOP ``obj_id``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from pycocotools import mask as mask_utils

from jenga_stream.dataset.bop import OBJ_ID, dump_json
from jenga_stream.dataset.groundtruth import ImageGT


def rle(mask: np.ndarray) -> dict[str, Any]:
    encoded = mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))
    return {"size": [int(s) for s in encoded["size"]], "counts": encoded["counts"].decode("ascii")}


class CocoSceneWriter:
    def __init__(self, scene_dir: Path, object_name: str) -> None:
        self.path = scene_dir / "scene_gt_coco.json"
        self.images: list[dict[str, Any]] = []
        self.annotations: list[dict[str, Any]] = []
        self.categories = [{"id": OBJ_ID, "name": object_name, "supercategory": "brick"}]

    def add(self, gt: ImageGT) -> None:
        h, w = gt.depth_m.shape
        self.images.append(
            {
                "id": gt.im_id,
                "file_name": f"rgb/{gt.im_id:06d}.jpg",
                "width": w,
                "height": h,
            }
        )
        for gt_id, inst in enumerate(gt.instances):
            if inst.px_count_visib == 0:
                continue
            self.annotations.append(
                {
                    "id": len(self.annotations),
                    "image_id": gt.im_id,
                    "category_id": OBJ_ID,
                    "iscrowd": 0,
                    "area": inst.px_count_visib,
                    "bbox": list(inst.bbox_visib),
                    "segmentation": rle(inst.modal),
                    "width": w,
                    "height": h,
                    "ignore": False,
                    "gt_id": gt_id,
                    "visib_fract": inst.visib_fract,
                    "graspable": inst.graspable,
                    "bbox_obj": list(inst.bbox_obj),
                }
            )

    def close(self) -> None:
        dump_json(
            self.path,
            {
                "info": {"description": "jenga-stream synthetic stacked bricks", "version": "1"},
                "licenses": [],
                "categories": self.categories,
                "images": self.images,
                "annotations": self.annotations,
            },
        )
