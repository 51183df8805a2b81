"""Decoding and NMS in plain numpy: cases with known answers."""

import numpy as np
import pytest

from jenga_stream.detector.postprocess import decode, iou_matrix, nms, peaks
from jenga_stream.detector.targets import gaussian_radius, make_targets


def test_iou_by_hand() -> None:
    a = np.array([[0, 0, 10, 10]], np.float32)
    b = np.array([[5, 0, 15, 10], [20, 20, 30, 30], [0, 0, 10, 10]], np.float32)
    # overlap 5x10 = 50, union 150 -> 1/3; disjoint -> 0; identical -> 1
    assert iou_matrix(a, b)[0].tolist() == pytest.approx([1 / 3, 0.0, 1.0])


def test_nms_keeps_the_best_of_each_cluster() -> None:
    boxes = np.array([[0, 0, 10, 10], [1, 0, 11, 10], [50, 50, 60, 60], [0, 1, 10, 11]], np.float32)
    scores = np.array([0.6, 0.9, 0.5, 0.3], np.float32)
    # IoU(1, 0) = 90 / 110 = 0.82; IoU(1, 3) = 81 / 119 = 0.68; box 2 is alone
    assert nms(boxes, scores, 0.6).tolist() == [1, 2]
    assert nms(boxes, scores, 0.7).tolist() == [1, 2, 3]
    # a threshold above every IoU suppresses nothing
    assert sorted(nms(boxes, scores, 0.99).tolist()) == [0, 1, 2, 3]


def test_peaks_are_local_maxima_in_score_order() -> None:
    heat = np.zeros((8, 8), np.float32)
    heat[2, 3], heat[2, 4] = 0.9, 0.5  # 0.5 is next to a higher value: not a peak
    heat[6, 6] = 0.7
    rows, cols, scores = peaks(heat, k=10)
    assert list(zip(rows.tolist(), cols.tolist(), strict=True))[:2] == [(2, 3), (6, 6)]
    assert scores[:2].tolist() == pytest.approx([0.9, 0.7])
    assert (2, 4) not in list(zip(rows.tolist(), cols.tolist(), strict=True))


def test_a_diagonal_neighbour_is_its_own_peak() -> None:
    # two bricks' peaks in diagonal cells (one peeking out beside the other): both kept;
    # a lower cell straight beside a peak is not one
    heat = np.zeros((8, 8), np.float32)
    heat[3, 3], heat[4, 4], heat[3, 4] = 0.9, 0.6, 0.5
    found = set(zip(*(a.tolist() for a in peaks(heat, k=10)[:2]), strict=True))
    assert {(3, 3), (4, 4)} <= found
    assert (3, 4) not in found


def test_targets_decode_back_to_the_boxes() -> None:
    boxes = np.array([[10.3, 20.7, 60.2, 45.9], [100, 100, 180, 150]], np.float32)
    gw, gh, stride = 96, 72, 4
    t = make_targets(boxes, np.zeros((0, 4)), gw, gh, stride)
    assert t.heatmap.max() == 1.0 and (t.heatmap == 1.0).sum() == 2
    p = np.clip(t.heatmap, 1e-6, 1 - 1e-6)
    logit = np.log(p / (1 - p))
    size = np.zeros((2, gh, gw), np.float32)
    off = np.zeros((2, gh, gw), np.float32)
    for k, i in enumerate(t.index):
        r, c = divmod(int(i), gw)
        size[:, r, c], off[:, r, c] = t.size[k], t.offset[k]
    scale = np.array([640 / 384, 480 / 288] * 2)
    d = decode(logit, size, off, stride=stride, scale_x=640 / 384, scale_y=480 / 288, min_score=0.5)
    order = np.argsort(d.xyxy[:, 0])
    assert np.allclose(d.xyxy[order], boxes * scale, atol=1e-3)


def test_ignore_regions_zero_the_loss_weight_but_not_centres() -> None:
    t = make_targets(np.array([[40, 40, 80, 80]]), np.array([[0, 0, 256, 256]]), 64, 64, 4)
    assert t.weight.sum() == 1.0  # everything ignored except the one real centre
    partial = make_targets(np.zeros((0, 4)), np.array([[0, 0, 200, 200]]), 64, 64, 4)
    assert partial.weight.sum() == 64 * 64 - 50 * 50  # the ignore box covers 50 x 50 cells
    r, c = divmod(int(t.index[0]), 64)
    assert t.weight[0, r, c] == 1.0


def test_gaussian_radius_grows_with_box_size() -> None:
    assert 0 < gaussian_radius(10, 10) < gaussian_radius(20, 20) < gaussian_radius(40, 40)
