"""The sweep's choice rule: best mAP among configurations that surely cover 95% of images."""

import math

import pytest

from jenga_stream.evaluation.scores import MethodScores
from jenga_stream.evaluation.sweep import (
    MAX_CONTRADICTED,
    MAX_UNEXPLAINED,
    MIN_COVERAGE,
    best,
    coverage_lower_bound,
    grid,
    label,
    pose_rule_grid,
)
from jenga_stream.selection.select import SelectionConfig


def scores(map_: float, coverage: float, n: int) -> MethodScores:
    return MethodScores(map_, map_, map_, coverage, 0.1, 0.5, n, (map_,), (map_,))


def test_wilson_lower_bound() -> None:
    # hand-computed: p = 0.97, n = 500, z = 1.96
    assert coverage_lower_bound(scores(0.8, 0.97, 500)) == pytest.approx(0.9511, abs=1e-4)
    assert coverage_lower_bound(scores(0.8, 1.0, 500)) == pytest.approx(1 / (1 + 1.96**2 / 500))
    assert coverage_lower_bound(scores(0.8, 0.5, 0)) == 0.0
    # it tends to the coverage as the split grows
    big = coverage_lower_bound(scores(0.8, 0.96, 10**7))
    assert 0.96 - 1e-3 < big < 0.96 and not math.isnan(big)


def test_a_config_just_above_the_line_on_a_small_split_is_not_chosen() -> None:
    a, b = SelectionConfig(eps_vis=0.9), SelectionConfig(eps_vis=0.8)
    results = [(a, scores(0.85, 0.955, 500)), (b, scores(0.82, 0.99, 500))]
    assert best(results)[0] == b
    # on a split large enough to be sure, the higher mAP wins
    results = [(a, scores(0.85, 0.955, 100_000)), (b, scores(0.82, 0.99, 100_000))]
    assert best(results)[0] == a
    # none admissible: the best mAP of all
    results = [(a, scores(0.85, 0.5, 500)), (b, scores(0.82, 0.6, 500))]
    assert best(results, MIN_COVERAGE)[0] == a


def test_the_grid_varies_the_inlier_threshold_and_labels_say_so() -> None:
    configs = grid()
    assert {c.min_inliers for c in configs} >= {0, 150}
    assert len({label(c) for c in configs}) == len(configs)  # every row is told apart
    assert "inliers>=150" in label(SelectionConfig(min_inliers=150))
    # the first stage has the pose-mask checks off; the second crosses them in
    assert {(c.max_contradicted, c.max_unexplained) for c in configs} == {(1.0, 1.0)}
    refined = pose_rule_grid(configs[:2])
    assert len(refined) == 2 * (len(MAX_CONTRADICTED) * len(MAX_UNEXPLAINED) - 1)
    assert {c.max_contradicted for c in refined} >= {1.0, 0.2}
    assert {c.max_unexplained for c in refined} >= {1.0, 0.1}
    assert len({label(c) for c in configs + refined}) == len(configs) + len(refined)
    assert "contradicted<=0.2" in label(SelectionConfig(max_contradicted=0.2))
    assert "contradicted" not in label(SelectionConfig(max_contradicted=1.0))  # 1: off
    assert "unexplained<=0.1" in label(SelectionConfig(max_unexplained=0.1))
