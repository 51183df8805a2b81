"""Anchor points: the cell where a brick's heatmap peak is trained.

CenterNet trains the peak at the centre of the box. For a brick seen in pieces on
either side of an occluder, or peeking out from behind one, that centre lies on the
occluder. 40% of the bricks that are 10-30% visible have it there (docs/detector.md).
Their peaks then compete with the occluder's own peak.

The "visible" anchor keeps the centre when it lies on the brick's own visible mask.
Otherwise it takes the visible pixel nearest to the centre. The offset head regresses
from the anchor cell to the box centre, as it regresses the sub-cell offset for a
centred peak, so the network and the decoding do not change.

Cache: ``<scene>/detector_anchors.json``, ``{"gt_info_sha1": ..., "anchors": {im_id:
[null | [x, y], ...]}}`` per instance in ``scene_gt_info`` order. ``null`` means the box
centre. ``[x, y]`` is a pixel centre (col + 0.5, row + 0.5) in the continuous image
coordinates of ``detector/data.py``. It is written once per scene from ``mask_visib``,
and again when the scene's ``scene_gt_info.json`` changes (a regenerated scene).
"""

from __future__ import annotations

import hashlib
import json
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from jenga_stream.dataset.bop import load_json, scene_dirs

CACHE = "detector_anchors.json"


def visible_anchor(
    mask: NDArray[np.bool_], box_xywh: tuple[float, float, float, float]
) -> tuple[float, float] | None:
    """None when the centre of the box is on the mask (or the mask is empty), else the
    (x, y) centre of the mask pixel nearest to it."""
    x, y, w, h = box_xywh
    cx, cy = x + w / 2, y + h / 2
    r, c = min(int(cy), mask.shape[0] - 1), min(int(cx), mask.shape[1] - 1)
    if mask[max(r, 0), max(c, 0)]:  # most bricks: no search over the mask
        return None
    rows, cols = np.nonzero(mask)
    if rows.size == 0:
        return None
    d2 = (cols + 0.5 - cx) ** 2 + (rows + 0.5 - cy) ** 2
    k = int(np.argmin(d2))
    return float(cols[k] + 0.5), float(rows[k] + 0.5)


def scene_anchors(scene: Path) -> dict[str, list[list[float] | None]]:
    """The anchors of one scene's instances, read from its visible masks."""
    info = load_json(scene / "scene_gt_info.json")
    out: dict[str, list[list[float] | None]] = {}
    for im, items in info.items():
        row: list[list[float] | None] = []
        for k, it in enumerate(items):
            if it["px_count_visib"] <= 0:
                row.append(None)
                continue
            path = scene / "mask_visib" / f"{int(im):06d}_{k:06d}.png"
            mask = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
            if mask is None:
                raise FileNotFoundError(
                    f"{path} is missing: visible anchors need the split's mask_visib "
                    "(or train with --anchor centre)"
                )
            x, y, w, h = (float(v) for v in it["bbox_visib"])
            a = visible_anchor(mask > 0, (x, y, w, h))
            row.append(None if a is None else [a[0], a[1]])
        out[im] = row
    return out


def _fingerprint(scene: Path) -> str:
    return hashlib.sha1((scene / "scene_gt_info.json").read_bytes()).hexdigest()


def _cached(scene: Path) -> dict[str, Any] | None:
    """The scene's cache if it exists and belongs to its current ground truth."""
    path = scene / CACHE
    if not path.is_file():
        return None
    try:
        blob = json.loads(path.read_text())
    except json.JSONDecodeError:
        return None
    if not isinstance(blob, dict) or blob.get("gt_info_sha1") != _fingerprint(scene):
        return None
    return blob


def _write_scene(scene: Path) -> int:
    anchors = scene_anchors(scene)
    tmp = scene / f"{CACHE}.{os.getpid()}.tmp"  # two runs at once do not share it
    try:
        tmp.write_text(json.dumps({"gt_info_sha1": _fingerprint(scene), "anchors": anchors}))
        tmp.replace(scene / CACHE)  # a killed run leaves no half-written cache
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise PermissionError(
            f"cannot write the anchor cache {scene / CACHE} ({exc.strerror}); "
            "train from a writable copy of the dataset, or with --anchor centre"
        ) from None
    return sum(a is not None for row in anchors.values() for a in row)


def ensure_anchor_cache(split_dir: Path, *, workers: int = 2) -> int:
    """Write the anchor cache of every scene of a split that lacks a current one; returns
    the number of scenes written."""
    todo = [s for s in scene_dirs(split_dir) if _cached(s) is None]
    if not todo:
        return 0
    if workers > 1 and len(todo) > 1:
        with ProcessPoolExecutor(workers) as pool:
            list(pool.map(_write_scene, todo))
    else:
        for s in todo:
            _write_scene(s)
    return len(todo)


def load_scene_anchors(scene: Path) -> dict[str, list[list[float] | None]]:
    blob = _cached(scene)
    if blob is None:
        raise FileNotFoundError(
            f"{scene / CACHE} is missing or out of date: run ensure_anchor_cache on the split"
        )
    anchors: dict[str, list[list[float] | None]] = blob["anchors"]
    return anchors
