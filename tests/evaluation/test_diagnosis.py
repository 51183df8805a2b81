"""The selection diagnosis: rays tie candidates to bricks, the depth what-if, pick outcomes."""

import numpy as np
import pytest
from helpers import DIAMETER, dense_model, random_truth

from jenga_stream.evaluation.diagnosis import (
    OutcomeTally,
    depth_toward_truth,
    pick_outcome,
    ray_match,
)
from jenga_stream.evaluation.predictions import Candidates


def _scaled(truth, scales: np.ndarray, extra: np.ndarray | None = None) -> Candidates:
    """GT poses with each distance scaled along its ray; ``extra`` rows appended."""
    t = truth.translations * scales[:, None]
    r = truth.rotations
    if extra is not None:
        t = np.vstack([t, extra])
        r = np.concatenate([r, np.repeat(np.eye(3)[None], len(extra), axis=0)])
    n = len(t)
    return Candidates(r, t, np.linspace(0.9, 0.5, n), {"height_mm": np.zeros(n)})


def test_rays_find_the_brick_a_pose_was_made_for_whatever_its_depth() -> None:
    truth = random_truth(np.random.default_rng(0))
    n = len(truth.graspable)
    scales = np.linspace(0.9, 1.1, n)
    c = _scaled(truth, scales, extra=np.array([[0.8, -0.6, 1.0]]))  # off every ray
    m = ray_match(c, truth)
    assert m.gt[:n].tolist() == list(range(n))
    np.testing.assert_allclose(m.relative_depth_error[:n], scales - 1, atol=1e-12)
    assert m.gt[n] == -1 and np.isnan(m.relative_depth_error[n])


def test_the_what_if_moves_the_chosen_part_of_the_way_and_nothing_else() -> None:
    truth = random_truth(np.random.default_rng(1))
    n = len(truth.graspable)
    scales = np.full(n, 1.08)
    c = _scaled(truth, scales, extra=np.array([[0.8, -0.6, 1.0]]))
    exact = depth_toward_truth(c, truth, 1.0)
    np.testing.assert_allclose(exact.translations[:n], truth.translations, atol=1e-12)
    np.testing.assert_array_equal(exact.translations[n], c.translations[n])  # stray: kept
    np.testing.assert_array_equal(exact.rotations, c.rotations)
    assert "height_mm" not in exact.attrs  # heights must follow the moved poses
    half = depth_toward_truth(c, truth, 0.5)
    np.testing.assert_allclose(
        np.linalg.norm(half.translations[:n], axis=1),
        np.linalg.norm(truth.translations, axis=1) * np.sqrt(1.08),
    )
    np.testing.assert_array_equal(depth_toward_truth(c, truth, 0.0).translations, c.translations)
    hidden = truth.visib_fract < 0.6
    assert hidden.any() and (~hidden).any()
    part = depth_toward_truth(c, truth, 1.0, below_visib=0.6)
    np.testing.assert_allclose(part.translations[:n][hidden], truth.translations[hidden])
    np.testing.assert_array_equal(part.translations[:n][~hidden], c.translations[:n][~hidden])
    with pytest.raises(ValueError, match="fraction"):
        depth_toward_truth(c, truth, 1.5)


def test_pick_outcomes_and_their_credit() -> None:
    model = dense_model()
    truth = random_truth(np.random.default_rng(2))
    n = len(truth.graspable)
    c = _scaled(truth, np.ones(n), extra=np.array([[0.0, 0.0, 3.0]]))
    g = int(np.flatnonzero(truth.graspable)[0])
    exact = pick_outcome(c, np.array([g]), truth, model)
    assert exact.kind == "graspable" and exact.credit == 1.0
    ng = int(np.flatnonzero(~truth.graspable)[0])
    assert pick_outcome(c, np.array([ng, g]), truth, model).kind == "not_graspable"  # first only
    far = pick_outcome(c, np.array([n]), truth, model)
    assert far.kind == "stray" and far.credit == 0.0
    assert pick_outcome(c, np.zeros(0, np.int64), truth, model).kind == "none"
    # 0.12 d too far along the ray: MSSD 0.12 d passes 8 of the 10 thresholds, ADD-S
    # (closest points) at least those
    off = _scaled(truth, np.ones(n))
    t = off.translations.copy()
    t[g] += 0.12 * DIAMETER * t[g] / np.linalg.norm(t[g])
    moved = pick_outcome(Candidates(off.rotations, t, off.scores), np.array([g]), truth, model)
    assert moved.kind == "graspable" and 0.8 <= moved.credit <= 0.9
    tally = OutcomeTally()
    for o in (exact, far, moved):
        tally.add(o)
    assert tally.images == 3 and tally.share("graspable") == pytest.approx(2 / 3)
    assert tally.mean_credit() == pytest.approx((1.0 + 0.0 + moved.credit) / 3)
