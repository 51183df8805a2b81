"""Perfect-pose all-poses and random rows: neighbours of a graspable brick earn a random
pick credit that one-to-one matching gives once."""

import numpy as np
import pytest
from helpers import DIAMETER, H, dense_model

from jenga_stream.dataset.reader import ImageTruth
from jenga_stream.evaluation.matching import THRESHOLDS
from jenga_stream.evaluation.neighbour_credit import image_credit, split_credit

K = np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]])


def _truth(offsets: list[list[float]], graspable: list[bool], visib: list[float]) -> ImageTruth:
    n = len(offsets)
    t = np.array(offsets) + [0.0, 0.0, 1.5]
    return ImageTruth(
        0, 0, K, np.repeat(np.eye(3)[None], n, 0), t, np.array(graspable), np.array(visib), None
    )


def test_a_far_non_graspable_brick_earns_nothing() -> None:
    model = dense_model()
    # graspable brick and one 1 m away: each pick is right or wrong at every threshold
    c = image_credit(model, _truth([[0, 0, 0], [1.0, 0, 0]], [True, False], [1.0, 1.0]))
    assert (c.n_candidates, c.n_graspable) == (2, 1)
    assert c.matched.tolist() == [1.0, 1.0]
    assert c.within.tolist() == [1.0, 1.0]


def test_the_brick_under_a_graspable_one_is_credited_to_a_random_pick() -> None:
    model = dense_model()
    # one layer below (along the camera axis here: only the offset matters): its ADD-S to
    # the graspable brick is a fraction of the brick height, under most thresholds
    c = image_credit(model, _truth([[0, 0, 0], [0, 0, H]], [True, False], [1.0, 1.0]))
    assert c.matched.tolist() == [1.0, 1.0]  # one graspable brick: one match
    assert c.within[0] > 1.5  # ADD-S: the neighbour passes most thresholds too
    # MSSD of a 71 mm shift is 71 mm: it passes the thresholds above 0.258 d only
    assert c.within[1] == pytest.approx(1.0 + (THRESHOLDS * DIAMETER > H).mean())
    s = split_credit(model, [_truth([[0, 0, 0], [0, 0, H]], [True, False], [1.0, 1.0])])
    assert s.all_poses.tolist() == [0.5, 0.5]
    assert np.all(s.random > s.all_poses)
    assert np.all(s.credit_ratio > 1.0)


def test_barely_visible_bricks_are_not_candidates() -> None:
    model = dense_model()
    c = image_credit(model, _truth([[0, 0, 0], [0, 0, H]], [True, False], [1.0, 0.05]))
    assert c.n_candidates == 1
    assert c.within.tolist() == c.matched.tolist() == [1.0, 1.0]


def test_random_is_a_mean_over_images_and_all_poses_a_split_precision() -> None:
    model = dense_model()
    one = _truth([[0, 0, 0], [1.0, 0, 0]], [True, False], [1.0, 1.0])  # 1 of 2 graspable
    four = _truth([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]], [True] + [False] * 3, [1.0] * 4)
    s = split_credit(model, [one, four])
    assert s.all_poses.tolist() == pytest.approx([2 / 6, 2 / 6])
    assert s.random.tolist() == pytest.approx([(1 / 2 + 1 / 4) / 2] * 2)
    assert s.credit_ratio.tolist() == [1.0, 1.0]
    assert (s.n_images, s.n_candidates, s.n_graspable) == (2, 6, 2)
