"""Graspable recall: one-to-one matching, the score threshold, and the visible-fraction floor."""

from pathlib import Path

import numpy as np
import pytest

from jenga_stream.detections import Detections
from jenga_stream.detector.data import ImageBoxes
from jenga_stream.detector.evaluate import graspable_recall


def item(boxes: list[list[float]], visib: list[float], graspable: list[bool]) -> ImageBoxes:
    return ImageBoxes(
        (0, 0),
        Path("unused.jpg"),
        np.array(boxes, np.float32),
        np.array(visib, np.float32),
        np.array(graspable, bool),
    )


GT = item(
    [[0, 0, 10, 10], [20, 0, 30, 10], [0, 40, 2, 41], [50, 50, 60, 60]],
    [1.0, 0.9, 0.02, 1.0],
    [True, True, True, False],
)


def dets(boxes: list[list[float]], scores: list[float]) -> Detections:
    return Detections(np.array(boxes, np.float32).reshape(-1, 4), np.array(scores, np.float32))


def test_bricks_below_the_visible_floor_leave_the_denominator() -> None:
    d = dets([[0, 0, 10, 10], [20, 0, 30, 10], [50, 50, 60, 60]], [0.9, 0.8, 0.9])
    assert graspable_recall(d, GT, 0.3, min_visib=0.1) == (2, 2)
    assert graspable_recall(d, GT, 0.3) == (2, 3)  # the 2x1 px sliver counts as a miss


def test_one_detection_matches_one_brick_and_low_scores_do_not_count() -> None:
    # one box over both bricks' union matches neither at IoU 0.5; a duplicate of brick 0
    # cannot be matched twice; brick 1's box is below the operating threshold
    d = dets([[0, 0, 10, 10], [0, 0, 10, 10], [20, 0, 30, 10]], [0.9, 0.85, 0.2])
    assert graspable_recall(d, GT, 0.3, min_visib=0.1) == (1, 2)
    assert graspable_recall(dets([[0, 0, 30, 10]], [0.9]), GT, 0.3, min_visib=0.1) == (0, 2)
    assert graspable_recall(Detections.empty(), GT, 0.3, min_visib=0.1) == (0, 2)


def test_operating_threshold_is_the_highest_whose_recall_bound_reaches_the_target() -> None:
    from jenga_stream.detector.train import OPERATING_RECALL, choose_operating_threshold
    from jenga_stream.stats import wilson_lower_bound

    # 100 images, one graspable brick each, found with score 0.01 * image number: at
    # threshold th the recall is the share of images numbered >= 100 th
    images = [item([[0, 0, 10, 10]], [1.0], [True]) for _ in range(100)]
    scores = {id(it): 0.01 * (i + 1) for i, it in enumerate(images)}

    def detect(it: ImageBoxes) -> Detections:
        return dets([[0, 0, 10, 10]], [scores[id(it)]])

    th, recall, bound = choose_operating_threshold(detect, images, 0.1)
    assert recall["0.50"] == pytest.approx(0.51) and recall["0.10"] == pytest.approx(0.91)
    assert bound["0.10"] == pytest.approx(wilson_lower_bound(0.91, 100))
    assert th == 0.1  # nothing reaches 0.98: the lowest of the grid

    def split(n: int, found_share: float) -> list[ImageBoxes]:
        found = [item([[0, 0, 10, 10]], [1.0], [True]) for _ in range(round(n * found_share))]
        missed = [item([[0, 0, 10, 10]], [1.0], [True]) for _ in range(n - len(found))]
        scores.update({**{id(it): 0.42 for it in found}, **{id(it): 0.01 for it in missed}})
        return found + missed

    # a recall exactly at the target on 100 bricks is not enough: its bound is far below
    th, recall, bound = choose_operating_threshold(detect, split(100, OPERATING_RECALL), 0.1)
    assert recall["0.40"] == pytest.approx(OPERATING_RECALL) and bound["0.40"] < 0.95
    assert th == 0.1
    # 99.5% of 2000 bricks: the bound (0.991) clears it at 0.4, and 0.45 finds nothing
    th, recall, bound = choose_operating_threshold(detect, split(2000, 0.995), 0.1)
    assert bound["0.40"] >= OPERATING_RECALL and recall["0.45"] == 0.0
    assert th == 0.4
