"""Decode network outputs to boxes (numpy), and class-agnostic NMS."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from jenga_stream.detections import Detections

F32 = NDArray[np.float32]


#: Decoding defaults, chosen on val (all 500 images, docs/detector.md):
#: peaks over the 4-neighbourhood with box NMS at IoU 0.8 gave AP 0.766 / AP50 0.951,
#: against 0.758 / 0.944 for 3x3 peaks with NMS 0.7. A brick peeking out beside another
#: has its peak in a diagonal cell of the other's; a 3x3 maximum drops it, and the box NMS
#: at 0.8 still removes the duplicates the looser peak rule lets through. At the shipped
#: 576x448 input, 0.65-0.75 read AP50 0.002-0.003 higher on val, but on the two fresh
#: test splits 0.7 reads +0.002 and -0.001, at 0.003 less AP (docs/detector.md, "The NMS
#: threshold at the shipped input size").
NMS_IOU = 0.8


def peaks(heat: np.ndarray, k: int) -> tuple[NDArray[np.int64], NDArray[np.int64], F32]:
    """Top-``k`` local maxima of a (h, w) score map over the 4-neighbourhood (a cell at
    least as high as the cells above, below, left and right of it): rows, cols, scores
    (descending)."""
    h, w = heat.shape
    padded = np.pad(heat, 1, constant_values=-np.inf)
    neighbourhood = np.max(
        np.stack(
            [
                padded[0:h, 1 : w + 1],
                padded[2 : h + 2, 1 : w + 1],
                padded[1 : h + 1, 0:w],
                padded[1 : h + 1, 2 : w + 2],
            ]
        ),
        axis=0,
    )
    is_peak = heat >= neighbourhood
    flat = np.flatnonzero(is_peak)
    scores = heat.ravel()[flat]
    order = np.argsort(-scores, kind="stable")[:k]
    flat = flat[order]
    return (
        (flat // w).astype(np.int64),
        (flat % w).astype(np.int64),
        scores[order].astype(np.float32),
    )


def box_iou(a: np.ndarray, b: np.ndarray) -> F32:
    """IoU of xyxy boxes ``(..., 4)``, broadcast against each other."""
    lt = np.maximum(a[..., :2], b[..., :2])
    rb = np.minimum(a[..., 2:], b[..., 2:])
    inter = np.clip(rb - lt, 0, None).prod(axis=-1)
    area_a = (a[..., 2:] - a[..., :2]).clip(0).prod(axis=-1)
    area_b = (b[..., 2:] - b[..., :2]).clip(0).prod(axis=-1)
    union = area_a + area_b - inter
    return np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0).astype(np.float32)


def iou_matrix(a: np.ndarray, b: np.ndarray) -> F32:
    """IoU of (N, 4) and (M, 4) xyxy boxes."""
    return box_iou(a[:, None], b[None])


#: Boxes up to which the NMS computes every IoU at once (cheapest for a frame's few dozen
#: boxes at the operating threshold)
NMS_FULL_MATRIX = 256


def nms(
    boxes: np.ndarray, scores: np.ndarray, iou_threshold: float, limit: int | None = None
) -> NDArray[np.int64]:
    """Greedy NMS: indices kept, by descending score; the first ``limit`` only (None: all).
    Up to ``NMS_FULL_MATRIX`` boxes the IoUs are one matrix; above, each kept box's IoUs
    with the rest are computed when it is kept (the boxes kept times the boxes in, not
    the square of the boxes in)."""
    order = np.argsort(-scores, kind="stable")
    ordered = np.asarray(boxes)[order]
    full = iou_matrix(ordered, ordered) if len(order) <= NMS_FULL_MATRIX else None
    keep: list[int] = []
    suppressed = np.zeros(len(order), bool)
    for i in range(len(order)):
        if suppressed[i]:
            continue
        keep.append(int(order[i]))
        if limit is not None and len(keep) >= limit:
            break
        row = (
            full[i, i + 1 :]
            if full is not None
            else iou_matrix(ordered[i : i + 1], ordered[i + 1 :])[0]
        )
        suppressed[i + 1 :] |= row > iou_threshold
    return np.asarray(keep, np.int64)


#: At most this many boxes a frame, after the NMS: what COCO's AP counts (maxDets 100).
MAX_DETECTIONS = 100
#: The peaks decoded and put through the NMS, highest first. Well above MAX_DETECTIONS:
#: the NMS removes duplicates and crossed boxes, so cutting at 100 peaks before it leaves
#: a crowded frame 79 boxes at the median (`data/bricks_s11`, the 123 of 300 frames with
#: more than 100 peaks above 0.05). There 100 peaks read AP50 0.9449, this 0.9484; on
#: val, s4 and s2 AP50 moves by at most 0.0002, AP by at most 0.0004 (docs/detector.md).
#: At the operating threshold the default scenes' frames hold at most 61 peaks; a 6 x 6
#: pallet can pass 100.
NMS_CANDIDATES = 1000

#: Box voting: a peak's box is the mean of the boxes its 3x3 cells predict, each weighted
#: by its score squared, over the cells whose box overlaps the peak's own at IoU >= this.
#: The cells around a centre each regress the whole box; their mean is steadier than the
#: peak's one guess, and the gate keeps a neighbouring brick's cells out. Chosen on val
#: (all 1000 images, raw outputs cached): AP50 0.9589 against 0.9563 without, AP 0.7833
#: against 0.7774; the same on the fresh splits s4 and s2 (docs/detector.md, "Decoding").
VOTE_IOU = 0.5
_DR, _DC = np.divmod(np.arange(9), 3)
_DR, _DC = _DR - 1, _DC - 1  # the 3x3 cells' row and column offsets; index 4 is the peak's


def cell_boxes(
    size: np.ndarray, offset: np.ndarray, rows: np.ndarray, cols: np.ndarray, stride: int
) -> F32:
    """The xyxy box (network-input pixels) each cell (rows[i], cols[i]) predicts."""
    cx = (cols + offset[0, rows, cols]) * stride
    cy = (rows + offset[1, rows, cols]) * stride
    w = np.maximum(size[0, rows, cols], 0) * stride
    h = np.maximum(size[1, rows, cols], 0) * stride
    return np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=-1).astype(np.float32)


def voted_boxes(
    heat: np.ndarray,
    size: np.ndarray,
    offset: np.ndarray,
    rows: np.ndarray,
    cols: np.ndarray,
    stride: int,
    min_iou: float = VOTE_IOU,
) -> F32:
    """Each peak's box voted over its 3x3 cells (``VOTE_IOU``); cells off the grid do not
    vote, and the peak's own cell always does."""
    h, w = heat.shape
    own = cell_boxes(size, offset, rows, cols, stride)
    if len(own) == 0:
        return own
    r, c = rows[:, None] + _DR, cols[:, None] + _DC
    on_grid = (r >= 0) & (r < h) & (c >= 0) & (c < w)
    r, c = np.clip(r, 0, h - 1), np.clip(c, 0, w - 1)
    votes = cell_boxes(size, offset, r, c, stride)  # (n, 9, 4)
    weight = heat[r, c] ** 2 * (on_grid & (box_iou(votes, own[:, None]) >= min_iou))
    weight[:, 4] = heat[rows, cols] ** 2  # the peak's own cell: a zero-size box still votes
    total = weight.sum(axis=1, keepdims=True)
    voted = (votes * weight[..., None]).sum(axis=1) / np.maximum(total, 1e-12)
    return np.where(total > 0, voted, own).astype(np.float32)


def decode(
    heat_logit: np.ndarray,
    size: np.ndarray,
    offset: np.ndarray,
    *,
    stride: int,
    scale_x: float,
    scale_y: float,
    k: int = MAX_DETECTIONS,
    candidates: int = NMS_CANDIDATES,
    min_score: float = 0.05,
    nms_iou: float = NMS_IOU,
    vote: bool = True,
) -> Detections:
    """(1|h|w) logits, (2, h, w) size and offset (grid units) -> boxes in image pixels.

    The ``candidates`` highest peaks at or above ``min_score`` are decoded and go through
    the NMS; the ``k`` highest boxes it keeps are returned. ``scale_x/y``: image pixels
    per network-input pixel. ``vote``: each box voted over its peak's 3x3 cells
    (:func:`voted_boxes`); off, the peak cell's box alone.
    """
    heat = 1.0 / (1.0 + np.exp(-np.asarray(heat_logit, np.float32).reshape(heat_logit.shape[-2:])))
    rows, cols, scores = peaks(heat, candidates)
    keep = scores >= min_score
    rows, cols, scores = rows[keep], cols[keep], scores[keep]
    if vote:
        boxes = voted_boxes(heat, size, offset, rows, cols, stride)
    else:
        boxes = cell_boxes(size, offset, rows, cols, stride)
    xyxy = (boxes.reshape(-1, 4) * [scale_x, scale_y, scale_x, scale_y]).astype(np.float32)
    if len(xyxy) and nms_iou < 1.0:
        kept = nms(xyxy, scores, nms_iou, limit=k)
        xyxy, scores = xyxy[kept], scores[kept]
    # both the peaks and the NMS keep the scores' descending order
    return Detections(xyxy[:k].reshape(-1, 4), scores[:k].astype(np.float32))
