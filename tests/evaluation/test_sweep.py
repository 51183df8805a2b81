"""The sweep's choice rule: best mAP among configurations that surely cover 95% of images."""

import math
from dataclasses import replace
from itertools import product

import numpy as np
import pytest

from jenga_stream.evaluation.matching import THRESHOLDS, ImageMatch
from jenga_stream.evaluation.scores import (
    MethodAccumulator,
    MethodScores,
    paired_map_difference,
    pooled,
)
from jenga_stream.evaluation.sweep import (
    MAX_CONTRADICTED,
    MAX_UNEXPLAINED,
    MIN_COVERAGE,
    TIERS,
    best,
    coverage_lower_bound,
    fallback_grid,
    grid,
    isolation_grid,
    label,
    pose_rule_grid,
    tier_grid,
)
from jenga_stream.selection.select import TIER_KEYS, SelectionConfig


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


def test_the_fallback_stage_adds_ladders_below_each_threshold() -> None:
    strict = SelectionConfig(steps=("vision", "structural"), eps_vis=0.9)
    loose = SelectionConfig(steps=("vision",), eps_vis=0.75)
    no_vision = SelectionConfig(steps=("structural",))
    out = fallback_grid([strict, loose, no_vision])
    ladders = {(c.eps_vis, c.eps_vis_fallback) for c in out}
    assert ladders == {
        (0.9, (0.8,)),
        (0.9, (0.8, 0.7)),
        (0.9, (0.8, 0.7, 0.6, 0.5)),
        (0.75, (0.7,)),
        (0.75, (0.7, 0.6, 0.5)),
    }
    assert all(c.steps != ("structural",) for c in out)  # nothing to relax without vision
    assert len({label(c) for c in [strict, loose, *out]}) == len(out) + 2
    assert "eps=0.9 then 0.8,0.7 " in label(replace(strict, eps_vis_fallback=(0.8, 0.7)))


def test_the_tier_stage_changes_only_the_ranking() -> None:
    base = SelectionConfig(steps=("vision", "structural"), eps_vis=0.8, tier_m=0.0)
    tiered = replace(base, tier_m=TIERS[0], tier_key=TIER_KEYS[0])
    out = tier_grid([base, tiered])
    n = len(TIERS) * len(TIER_KEYS)
    # each tier but its own for both, and the height ranking for the tiered one
    assert len(out) == 2 * n
    assert {(c.tier_m, c.tier_key) for c in out[:n]} == set(product(TIERS, TIER_KEYS))
    assert replace(tiered, tier_m=0.0) in out[n:]
    assert all(replace(c, tier_m=0.0, tier_key=base.tier_key) == base for c in out)
    assert len({label(c) for c in out[:n]}) == n
    assert "top 35mm by axis" in label(replace(base, tier_m=0.035, tier_key="axis"))
    assert " by " not in label(base)  # 0: the height ranking


def test_the_isolation_stage_changes_only_the_isolation_gap() -> None:
    from jenga_stream.evaluation.sweep import ISOLATIONS

    base = SelectionConfig(tier_m=0.05, tier_key="detector")
    isolating = replace(base, isolation_m=ISOLATIONS[1])
    out = isolation_grid([base, isolating])
    assert [c.isolation_m for c in out[: len(ISOLATIONS)]] == list(ISOLATIONS)
    # the isolating one: the rule off and every other gap
    assert [c.isolation_m for c in out[len(ISOLATIONS) :]] == [
        0.0,
        *(m for m in ISOLATIONS if m != ISOLATIONS[1]),
    ]
    assert all(replace(c, isolation_m=0.0) == base for c in out)
    assert "isolated>30mm last" in label(isolating) and "isolated" not in label(base)


def test_the_verdict_puts_coverage_first() -> None:
    from jenga_stream.evaluation.sweep_verdict import replaces

    better, level, worse = (0.001, 0.02), (-0.01, 0.01), (-0.02, -0.001)
    # an incumbent that covers enough: only a measurably better one that also covers
    assert replaces(better, True, True)
    assert not replaces(level, True, True) and not replaces(worse, True, True)
    assert not replaces(better, True, False)
    # one that does not: a challenger that does wins unless measurably worse
    assert replaces(level, False, True) and replaces(better, False, True)
    assert not replaces(worse, False, True)
    # neither covers: the mAP rule alone
    assert replaces(better, False, False) and not replaces(level, False, False)


def _accumulator(tp: list[int]) -> MethodAccumulator:
    """One selection per image, a TP at every threshold where tp[i] is 1."""
    acc = MethodAccumulator()
    t = len(THRESHOLDS)
    for ok in tp:
        hits = np.full(t, ok, np.int64)
        acc.update(ImageMatch(1, 1, hits, hits.copy(), bool(ok)))
    return acc


def test_the_paired_difference_of_two_selections() -> None:
    rng = np.random.default_rng(0)
    noisy = [int(v) for v in rng.integers(0, 2, 200)]
    same = paired_map_difference(_accumulator(noisy), _accumulator(noisy))
    assert same == (0.0, 0.0, 0.0)  # resampled together: no spread at all
    better = [1] * 200
    diff, lo, hi = paired_map_difference(_accumulator(better), _accumulator(noisy))
    assert diff == pytest.approx(1 - np.mean(noisy))
    assert 0 < lo < diff < hi  # a clear gain: the interval excludes 0
    # one image of 200 changed: too little to replace anything
    nudged = [1, *noisy[1:]] if noisy[0] == 0 else [0, *noisy[1:]]
    diff, lo, hi = paired_map_difference(_accumulator(nudged), _accumulator(noisy))
    assert abs(diff) == pytest.approx(1 / 200)
    assert lo <= 0 <= hi
    with pytest.raises(ValueError, match="same images"):
        paired_map_difference(_accumulator(noisy), _accumulator(noisy[:10]))


def test_pooled_splits_keep_their_scenes_apart() -> None:
    """Scene 0 of one split is not scene 0 of another: pooled, they are two clusters."""
    a, b = MethodAccumulator(), MethodAccumulator()
    t = len(THRESHOLDS)
    for acc, ok in ((a, 1), (b, 0)):
        for scene in (0, 0, 1):
            hits = np.full(t, ok, np.int64)
            acc.update(ImageMatch(1, 1, hits, hits.copy(), bool(ok)), scene)
    both = pooled([a, b])
    assert len(both) == 6
    assert len(np.unique(both.groups)) == 4
    assert both.compute(bootstrap=0).map == pytest.approx(0.5)
    # the same images as one split, in order: the pooled difference is paired image by image
    diff, lo, hi = paired_map_difference(pooled([a, a]), pooled([a, a]))
    assert (diff, lo, hi) == (0.0, 0.0, 0.0)
