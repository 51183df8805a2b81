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


def _maps(h: int = 8, w: int = 8) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Score map (probabilities), size and offset maps (grid units), all zero."""
    return np.zeros((h, w), np.float32), np.zeros((2, h, w), np.float32), np.zeros((2, h, w))


def _logit(p: np.ndarray) -> np.ndarray:
    q = np.clip(p, 1e-6, 1 - 1e-6)
    return np.log(q / (1 - q))


def test_box_voting_is_the_score_squared_mean_of_the_agreeing_cells() -> None:
    heat, size, off = _maps()
    # the peak (3, 3): a 4 x 2 cell box centred on its cell; the cell right of it sees the
    # same brick 1 cell further right (IoU 0.6); the cell above sees another, far smaller
    # brick (IoU 0.06 with the peak's): it must not vote
    heat[3, 3], heat[3, 4], heat[2, 3] = 0.9, 0.6, 0.5
    size[:, 3, 3], size[:, 3, 4], size[:, 2, 3] = (4, 2), (4, 2), (1, 1)
    off[0, 3, 4] = 0.0  # centre at column 4: one cell right of the peak's centre
    stride = 4
    d = decode(_logit(heat), size, off, stride=stride, scale_x=1.0, scale_y=1.0, min_score=0.55)
    own = np.array([3 - 2, 3 - 1, 3 + 2, 3 + 1], np.float64) * stride
    right = own + [stride, 0, stride, 0]
    expected = (0.9**2 * own + 0.6**2 * right) / (0.9**2 + 0.6**2)
    peak = int(np.argmax(d.scores))
    assert d.scores[peak] == pytest.approx(0.9)
    assert np.allclose(d.xyxy[peak], expected, atol=1e-3)
    plain = decode(
        _logit(heat), size, off, stride=stride, scale_x=1.0, scale_y=1.0, min_score=0.55, vote=False
    )
    assert np.allclose(plain.xyxy[int(np.argmax(plain.scores))], own, atol=1e-3)


def test_cells_off_the_grid_do_not_vote() -> None:
    heat, size, off = _maps()
    # a peak on the top edge, (0, 1), with two agreeing cells: (0, 2) beside it and (1, 1)
    # below it. Clamping the cells above the grid onto row 0 would count (0, 2) twice.
    heat[0, 1], heat[0, 2], heat[1, 1] = 0.9, 0.5, 0.4
    for r, c in ((0, 1), (0, 2), (1, 1)):
        size[:, r, c] = (6, 6)
        off[:, r, c] = (1 - c, 0 - r)  # every cell points at the centre of cell (0, 1)
    off[0, 0, 2] += 0.5  # ... but (0, 2) half a cell right, (1, 1) half a cell down
    off[1, 1, 1] += 0.5
    stride = 4
    d = decode(_logit(heat), size, off, stride=stride, scale_x=1.0, scale_y=1.0, min_score=0.85)
    assert len(d) == 1
    own = np.array([1 - 3, 0 - 3, 1 + 3, 0 + 3], np.float64) * stride
    w0, w2, w11 = 0.9**2, 0.5**2, 0.4**2
    shift_x = np.array([2, 0, 2, 0]) * 1.0
    shift_y = np.array([0, 2, 0, 2]) * 1.0
    expected = own + (w2 * shift_x + w11 * shift_y) / (w0 + w2 + w11)
    assert np.allclose(d.xyxy[0], expected, atol=1e-3)


def test_duplicates_do_not_use_up_the_detections_a_frame_keeps() -> None:
    """120 bricks, each with a duplicate peak of the same box in the diagonal cell, the
    duplicates interleaved in score: the NMS removes them, and the frame keeps its 100
    best bricks. Cutting at 100 peaks before the NMS (``candidates=100``) leaves 50."""
    h, w = 48, 48
    heat, size, off = _maps(h, w)
    cells = [(r, c) for r in range(1, h - 2, 4) for c in range(1, w - 2, 4)][:120]
    for i, (r, c) in enumerate(cells):
        brick = 0.95 - 0.005 * i
        heat[r, c], heat[r + 1, c + 1] = brick, brick - 0.002  # 4-neighbourhood peaks both
        size[:, r, c] = size[:, r + 1, c + 1] = (2, 2)
        off[:, r + 1, c + 1] = (-1, -1)  # the duplicate points at the brick's own centre
    args = {"stride": 4, "scale_x": 1.0, "scale_y": 1.0, "min_score": 0.05, "vote": False}
    d = decode(_logit(heat), size, off, **args)
    assert len(d) == 100
    assert d.scores.tolist() == pytest.approx([0.95 - 0.005 * i for i in range(100)], abs=1e-5)
    assert len(decode(_logit(heat), size, off, candidates=100, **args)) == 50
    assert len(decode(_logit(heat), size, off, k=30, **args)) == 30


def test_the_nms_keeps_the_same_boxes_by_matrix_and_row_by_row(monkeypatch) -> None:
    from jenga_stream.detector import postprocess

    rng = np.random.default_rng(3)
    xy = rng.uniform(0, 300, (300, 2))
    boxes = np.concatenate([xy, xy + rng.uniform(10, 60, (300, 2))], axis=1).astype(np.float32)
    scores = rng.random(300).astype(np.float32)
    by_matrix = nms(boxes, scores, 0.5)
    monkeypatch.setattr(postprocess, "NMS_FULL_MATRIX", 10)
    assert nms(boxes, scores, 0.5).tolist() == by_matrix.tolist()
    assert nms(boxes, scores, 0.5, limit=7).tolist() == by_matrix[:7].tolist()
    assert len(by_matrix) > 7
