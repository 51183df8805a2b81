"""The ablation rows choose among the poses the pose gate passes; the paper's baselines
and ours do not go through it."""

from dataclasses import replace

import numpy as np
import pytest
from helpers import (
    BOX,
    DIAMETER,
    gated_candidates,
    random_truth,
    with_contradicted,
    with_unexplained,
)

from jenga_stream.evaluation.gates import PoseGate
from jenga_stream.evaluation.predictions import Candidates
from jenga_stream.evaluation.strategies import (
    STRATEGIES,
    Context,
    Posed,
    accepted_poses,
    indices,
    on_accepted_poses,
    strategies_for,
)
from jenga_stream.selection.select import SelectionConfig


def test_poses_the_default_gate_rejects_are_no_baseline_s_choice() -> None:
    limit = PoseGate().max_contradicted
    assert limit < 1.0  # the default gate checks the masks
    c, ctx = gated_candidates(np.full(12, 400))
    c = with_contradicted(c, [5], min(1.0, limit + 0.1))
    assert 5 not in accepted_poses(c).tolist() and len(accepted_poses(c)) == 11
    for name in ("confidence_accepted", "inertial_only", "vision_only"):
        picked = STRATEGIES[name](c, ctx)
        assert len(picked) == 1 and picked[0] != 5, name
        assert picked[0] < len(c)  # an index into the full set
    assert 5 not in STRATEGIES["all_poses_accepted"](c, ctx).tolist()
    assert len(STRATEGIES["all_poses_accepted"](c, ctx)) == 11
    # the paper's baselines draw from every detection, the rejected pose too
    assert len(STRATEGIES["all_poses"](c, ctx)) == 12
    assert STRATEGIES["confidence"](c, ctx).tolist() == [int(np.argmax(c.scores))]
    # the same pose within the limit wins all three
    c2, ctx2 = gated_candidates(np.full(12, 400))
    c2 = with_contradicted(c2, [5], limit)
    for name in ("confidence_accepted", "inertial_only", "vision_only"):
        assert STRATEGIES[name](c2, ctx2).tolist() == [5], name


def test_a_mask_outside_its_silhouette_keeps_a_pose_from_the_ablation_rows() -> None:
    limit = PoseGate().max_unexplained
    c, ctx = gated_candidates(np.full(12, 400))
    assert STRATEGIES["inertial_only"](c, ctx).tolist() == [5]
    c = with_unexplained(c, [5], min(1.0, limit + 0.1))
    for name in ("confidence_accepted", "inertial_only", "vision_only"):
        picked = STRATEGIES[name](c, ctx)
        assert len(picked) == 1 and picked[0] != 5, name


def test_a_given_selection_is_ours_and_the_baselines_stay_the_same() -> None:
    c, ctx = gated_candidates(np.full(12, 400))
    c = with_contradicted(c, [5], 0.5)  # outside the default's and the default gate's limits
    lenient = SelectionConfig(steps=("vision",), eps_vis=0.9, max_contradicted=1.0)
    # "ours" is the given config: vision at 0.9 leaves only row 5 (ratio 1.0)
    assert indices(strategies_for(lenient)["ours_top1"](c, ctx)).tolist() == [5]
    assert indices(strategies_for(lenient)["ours_top3"](c, ctx)).tolist() == [5]
    assert 5 not in indices(STRATEGIES["ours_top3"](c, ctx)).tolist()
    # every other row is the default's: the same reference rows for any selection
    for name in STRATEGIES:
        if not name.startswith("ours"):
            got = strategies_for(lenient)[name](c, replace(ctx, rng=np.random.default_rng(1)))
            want = STRATEGIES[name](c, replace(ctx, rng=np.random.default_rng(1)))
            assert np.array_equal(got, want), name
    assert strategies_for(lenient)["inertial_only"](c, ctx).tolist() != [5]


def test_an_inlier_minimum_rejects_weak_poses() -> None:
    inliers = np.full(12, 300)
    inliers[5] = 199
    c, _ = gated_candidates(inliers)
    assert 5 not in accepted_poses(c, PoseGate(min_inliers=200)).tolist()
    assert len(accepted_poses(c, PoseGate(min_inliers=200))) == 11
    assert len(accepted_poses(c, PoseGate(min_inliers=199))) == 12  # at least


def test_contradicted_poses_are_no_baseline_s_choice() -> None:
    c, _ = gated_candidates(np.full(12, 400))
    share = np.zeros(12)
    share[5] = 0.5
    attrs = {**c.attrs, "contradicted_px": share * 1000.0, "amodal_px": np.full(12, 1000.0)}
    c = Candidates(c.rotations, c.translations, c.scores, attrs)
    assert accepted_poses(c, PoseGate(max_contradicted=1.0)).tolist() == list(range(12))
    assert 5 not in accepted_poses(c, PoseGate(max_contradicted=0.3)).tolist()
    assert len(accepted_poses(c, PoseGate(max_contradicted=0.3))) == 11
    assert accepted_poses(c, PoseGate(max_contradicted=0.5)).tolist() == list(range(12))  # at most
    attrs = {**c.attrs, "unexplained_px": share * 500.0, "visible_px": np.full(12, 500.0)}
    c = Candidates(c.rotations, c.translations, c.scores, attrs)
    assert 5 not in accepted_poses(c, PoseGate(max_contradicted=1.0, max_unexplained=0.2)).tolist()
    assert len(accepted_poses(c, PoseGate(max_contradicted=1.0, max_unexplained=1.0))) == 12


def test_without_an_inlier_column_every_row_is_a_hypothesis() -> None:
    c, ctx = gated_candidates(None)
    assert accepted_poses(c).tolist() == list(range(12))
    assert STRATEGIES["inertial_only"](c, ctx).tolist() == [5]


def test_indices_map_back_to_the_full_set() -> None:
    def last(c: Candidates, ctx: Context) -> np.ndarray:
        return np.array([len(c) - 1, 0])

    c, ctx = gated_candidates(np.full(12, 400))
    c = with_contradicted(c, slice(0, 6), 1.0)  # only rows 6.. are accepted
    assert on_accepted_poses(last)(c, ctx).tolist() == [11, 6]


def test_a_tier_by_a_missing_column_is_unavailable_and_a_tier_by_visibility_reads_it() -> None:
    import pytest

    from jenga_stream.evaluation.strategies import Unavailable, ours

    c, ctx = gated_candidates(None)
    by_inliers = SelectionConfig(steps=("structural",), tier_m=0.5, tier_key="inliers")
    with pytest.raises(Unavailable, match="n_inliers"):
        ours(c, ctx, cfg=by_inliers)
    # no vision step: the tier still ranks by the file's visibility ratios, not by height
    ratio = np.full(len(c), 0.5)
    ratio[0] = 0.99
    c = Candidates(c.rotations, c.translations, c.scores, {**c.attrs, "visib_ratio": ratio})
    steps = ("confidence",)  # row 5 floats far above the others: no isolation rule here
    tiered = SelectionConfig(steps=steps, tier_m=1.0, isolation_m=0.0)
    assert ours(c, ctx, cfg=tiered).index.tolist() == [0]
    assert ours(c, ctx, cfg=replace(tiered, tier_m=0.0)).index.tolist() == [5]


def test_a_method_is_scored_at_the_poses_it_hands_out() -> None:
    """Row 0 (graspable) is posed 0.4 d too far along its ray: picked as it is, it passes
    no MSSD threshold under 0.4 d; handed out at its true translation (Posed), every
    threshold. ``ours`` hands out its poses on their layers."""
    from helpers import corner_model

    from jenga_stream.evaluation.run import Evaluation
    from jenga_stream.evaluation.strategies import Posed, ours

    truth = random_truth(np.random.default_rng(3))
    t = truth.translations.copy()
    t[0] *= 1 + 0.4 * DIAMETER / np.linalg.norm(t[0])
    c = Candidates(truth.rotations, t, np.linspace(1, 0.5, len(t)), {})
    ev = Evaluation(
        corner_model(),
        strategies={
            "as_is": lambda c, ctx: np.array([0]),
            "posed": lambda c, ctx: Posed(
                np.array([0]), truth.rotations[:1], truth.translations[:1]
            ),
        },
        oracle_pose={},
    )
    ev.update(truth, c)
    scores = ev.compute(bootstrap=0)
    assert scores["posed"].map == pytest.approx(1.0)
    assert 0.0 < scores["as_is"].map < 0.5 and not any(scores["as_is"].precision_mssd[:7])
    ctx = Context(truth, np.random.default_rng(0), DIAMETER, BOX)
    cv = Candidates(c.rotations, c.translations, c.scores, {"visib_ratio": np.ones(len(t))})
    got = ours(cv, ctx, k=3)
    assert isinstance(got, Posed) and len(got.index) >= 1
    # the poses on their layer, as the selection gives them
    from jenga_stream.selection.select import select

    sel = select(
        c.rotations,
        c.translations,
        np.ones(len(t)),
        truth.up_cam,
        BOX,
        replace(SelectionConfig(), k=3),
    )
    assert sel.pick_poses is not None and got.index.tolist() == sel.picks.tolist()
    np.testing.assert_array_equal(got.rotations, sel.pick_poses[got.index, :3, :3])
    np.testing.assert_array_equal(got.translations, sel.pick_poses[got.index, :3, 3])


def test_the_oracle_pose_row_is_scored_at_the_exact_ground_truth() -> None:
    """GT poses seen through an IMU 0.5 degrees off: ``ours`` would turn them flat to that
    gravity; the oracle row keeps them as they are."""
    from jenga_stream.evaluation.strategies import ORACLE_POSE, gt_candidates, ours
    from jenga_stream.geometry import axis_angle

    truth = random_truth(np.random.default_rng(5))
    tilted_up = axis_angle([1.0, 0.0, 0.0], np.radians(0.5)) @ truth.up_cam
    truth = replace(truth, up_cam=tilted_up)
    gt = gt_candidates(truth)
    ctx = Context(truth, np.random.default_rng(0), DIAMETER, BOX)
    oracle = ORACLE_POSE["oracle_pose_top1"](gt, ctx)
    assert isinstance(oracle, Posed) and len(oracle.index) == 1
    np.testing.assert_array_equal(oracle.rotations, gt.rotations[oracle.index])
    np.testing.assert_array_equal(oracle.translations, gt.translations[oracle.index])
    turned = ours(gt, ctx, k=1)
    assert not np.array_equal(turned.rotations, gt.rotations[turned.index])
