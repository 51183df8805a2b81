"""Assignment and scores worked out by hand."""

import numpy as np
import pytest

from jenga_stream.evaluation.matching import THRESHOLDS, match_image, true_positives
from jenga_stream.evaluation.scores import MethodAccumulator


def test_thresholds_are_bop_style() -> None:
    assert THRESHOLDS.tolist() == [0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5]


def test_2x2_optimal_not_greedy() -> None:
    # greedy would take (0,0)=0.01 then (1,1)=0.5 -> one pair under 0.1; the optimum is
    # (0,1)+(1,0) = 0.02 + 0.015 = 0.035 < 0.51 -> both pairs under 0.1
    cost = np.array([[0.01, 0.02], [0.015, 0.5]])
    assert true_positives(cost, np.array([0.016, 0.1])).tolist() == [1, 2]


def test_3x2_leaves_one_prediction_unmatched() -> None:
    # rows {0,2}: 0->1 (0.01) + 2->0 (0.015) = 0.025 beats rows {0,1} (0.03) and {1,2} (0.036)
    cost = np.array([[0.3, 0.01], [0.02, 0.4], [0.015, 0.016]])
    tp = true_positives(cost, np.array([0.012, 0.018, 0.5]))
    assert tp.tolist() == [1, 2, 2]  # 3 predictions, at most 2 TP: the third is an FP


def _match(err: list[list[float]], n_q: int) -> object:
    e = np.array(err, dtype=float).reshape(-1, n_q) if err else np.zeros((0, n_q))
    return match_image(e, e, 1.0)  # diameter 1 m: thresholds are metres


def test_ap_over_three_images_by_hand() -> None:
    acc = MethodAccumulator()
    # img 1: one selection, two graspable, matched error 0.07 -> TP for theta >= 0.10 (9 of 10)
    acc.update(_match([[0.07, 0.9]], 2))
    # img 2: two selections, one graspable; the first-ranked one matches with 0.22 ->
    # TP for theta >= 0.25 (6 of 10), the other selection is always an FP
    acc.update(_match([[0.22], [0.9]], 1))
    # img 3: nothing selected, three graspable: no FP, but no coverage, no top-1 success
    acc.update(_match([], 3))
    s = acc.compute(bootstrap=0)
    # sum selected = 3. Precision: 0/3 at 0.05; 1/3 at 0.10-0.20 (3 thresholds); 2/3 at
    # 0.25-0.50 (6). AP = (0 + 3 * 1/3 + 6 * 2/3) / 10 = 0.5
    assert s.precision_adds == pytest.approx([0] + [1 / 3] * 3 + [2 / 3] * 6)
    assert s.ap_adds == pytest.approx(0.5) and s.map == pytest.approx(0.5)
    assert s.coverage == pytest.approx(2 / 3)
    # top-1: image 1's first candidate is within 0.1 d (0.07), image 2's not (0.22), image 3: none
    assert s.top1_success == pytest.approx(1 / 3)
    # recall: TP sums per threshold 0,1,1,1,2,2,2,2,2,2 over sum |Q| = 6 -> mean 15/10/6 = 0.25
    assert s.recall == pytest.approx(0.25)
    assert s.n_images == 3


def test_returning_nothing_does_not_look_good() -> None:
    empty, one = MethodAccumulator(), MethodAccumulator()
    for _ in range(4):
        empty.update(_match([], 2))
        one.update(_match([[0.01, 0.5]], 2))
    e, o = empty.compute(bootstrap=0), one.compute(bootstrap=0)
    assert e.map == 0 and e.coverage == 0 and e.top1_success == 0 and e.recall == 0
    assert o.map == 1 and o.coverage == 1 and o.top1_success == 1


def test_bootstrap_interval_brackets_the_estimate() -> None:
    rng = np.random.default_rng(0)
    acc = MethodAccumulator()
    for _ in range(200):
        acc.update(_match([[float(rng.uniform(0, 0.6))]], 1))
    s = acc.compute(bootstrap=500, seed=1)
    for m in ("ap_adds", "map", "top1_success"):
        lo, hi = s.ci95[m]
        assert lo < getattr(s, m) < hi and hi - lo < 0.2
    assert acc.compute(bootstrap=500, seed=1).ci95 == s.ci95  # seeded


def test_the_bootstrap_resamples_whole_scenes() -> None:
    """20 scenes of 10 images whose outcomes go together (a scene is all hits or all
    misses): resampling images would see 200 independent outcomes and an interval about
    sqrt(10) too narrow; resampling scenes sees 20."""
    rng = np.random.default_rng(0)
    by_scene, by_image = MethodAccumulator(), MethodAccumulator()
    for scene in range(20):
        err = float(rng.choice([0.01, 0.9]))
        for _ in range(10):
            by_scene.update(_match([[err]], 1), scene)
            by_image.update(_match([[err]], 1))  # no scene: each image its own cluster
    s, i = by_scene.compute(bootstrap=1000, seed=2), by_image.compute(bootstrap=1000, seed=2)
    assert s.map == i.map  # the point estimate does not depend on the clusters
    width = {k: x.ci95["map"][1] - x.ci95["map"][0] for k, x in (("scene", s), ("image", i))}
    assert width["scene"] > 2.5 * width["image"]
    # binomial over 20 scenes: the 95% interval of a proportion near 1/2 spans about 0.44
    assert 0.3 < width["scene"] < 0.6


def test_weights_score_what_the_resampled_images_score() -> None:
    from jenga_stream.evaluation.scores import _scores

    rng = np.random.default_rng(3)
    acc = MethodAccumulator()
    for _ in range(12):
        n_sel = int(rng.integers(0, 3))
        acc.update(_match([[float(rng.uniform(0, 0.6))] for _ in range(n_sel)], 1))
    arrays = acc.arrays()
    idx = rng.integers(0, 12, 12)
    weights = np.bincount(idx, minlength=12)[None].astype(float)
    by_weights = _scores(*arrays, weights=weights)
    by_index = _scores(*(x[idx] for x in arrays))
    for k in ("map", "coverage", "recall", "top1_success"):
        assert by_weights[k][0] == pytest.approx(by_index[k])
