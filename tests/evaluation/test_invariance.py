"""Seeded random sweeps: row order never matters; a duplicate of a correct pose is an FP."""

import numpy as np
import pytest
from helpers import dense_model, noisy_candidates, random_truth

from jenga_stream.dataset.reader import ImageTruth
from jenga_stream.evaluation.predictions import Candidates
from jenga_stream.evaluation.run import evaluate_images

MODEL = dense_model()
FIELDS = ("ap_adds", "ap_mssd", "map", "coverage", "recall", "top1_success")


def scores_of(images):
    scores, unavailable = evaluate_images(MODEL, images, bootstrap=0)
    assert not unavailable
    return {name: tuple(getattr(s, f) for f in FIELDS) for name, s in scores.items()}


def shuffled_candidates(c: Candidates, perm: np.ndarray) -> Candidates:
    return c.take(perm)


def shuffled_truth(t: ImageTruth, perm: np.ndarray) -> ImageTruth:
    return ImageTruth(
        t.scene_id,
        t.im_id,
        t.camera_matrix,
        t.rotations[perm],
        t.translations[perm],
        t.graspable[perm],
        t.visib_fract[perm],
        t.up_cam,
    )


@pytest.mark.parametrize("seed", range(4))
def test_shuffling_predictions_or_gt_changes_no_score(seed: int) -> None:
    rng = np.random.default_rng(seed)
    images = []
    for im in range(6):
        truth = random_truth(rng, im=im)
        images.append((truth, noisy_candidates(rng, truth, noise_m=0.02)))
    base = scores_of(images)
    pred_shuffled = [(t, shuffled_candidates(c, rng.permutation(len(c)))) for t, c in images]
    gt_shuffled = [(shuffled_truth(t, rng.permutation(len(t.graspable))), c) for t, c in images]
    image_order = [images[i] for i in rng.permutation(len(images))]
    for variant in (pred_shuffled, gt_shuffled, image_order):
        other = scores_of(variant)
        assert other.keys() == base.keys()
        for name in base:
            assert other[name] == pytest.approx(base[name], abs=1e-12), name


@pytest.mark.parametrize("seed", range(3))
def test_duplicating_a_correct_prediction_adds_a_false_positive(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    grid = random_truth(rng)
    q = int(rng.integers(len(grid.graspable)))
    only_q = np.arange(len(grid.graspable)) == q  # a single graspable brick: no neighbour can match
    truth = ImageTruth(
        grid.scene_id,
        grid.im_id,
        grid.camera_matrix,
        grid.rotations,
        grid.translations,
        only_q,
        grid.visib_fract,
        grid.up_cam,
    )
    exact = Candidates(
        truth.rotations[[q]],
        truth.translations[[q]],
        np.array([0.9]),
        {"visib_ratio": np.array([1.0])},
    )
    doubled = exact.take(np.array([0, 0]))
    one = evaluate_images(MODEL, [(truth, exact)], bootstrap=0)[0]["all_poses"]
    two = evaluate_images(MODEL, [(truth, doubled)], bootstrap=0)[0]["all_poses"]
    assert one.ap_adds == one.ap_mssd == 1.0
    # same TP (one GT can match once), one more selection: precision halves at every threshold
    assert two.precision_adds == pytest.approx([0.5] * 10)
    assert two.precision_mssd == pytest.approx([0.5] * 10)
    assert two.recall == one.recall


def test_random_strategy_is_seeded_and_uniform() -> None:
    rng = np.random.default_rng(5)
    images = [(t, noisy_candidates(rng, t)) for t in (random_truth(rng, im=i) for i in range(40))]
    a = evaluate_images(MODEL, images, seed=3, bootstrap=0)[0]["random"]
    b = evaluate_images(MODEL, images, seed=3, bootstrap=0)[0]["random"]
    c = evaluate_images(MODEL, images, seed=4, bootstrap=0)[0]["random"]
    assert a == b and a.ap_mssd != c.ap_mssd


def test_each_method_draws_on_its_own_and_the_accepted_variant_is_a_subset_draw() -> None:
    """A method's draws do not depend on which other methods run (each gets the image's
    seed afresh); with every pose accepted the accepted variant equals the paper's."""
    from jenga_stream.evaluation.run import Evaluation
    from jenga_stream.evaluation.strategies import STRATEGIES

    rng = np.random.default_rng(6)
    images = [(t, noisy_candidates(rng, t)) for t in (random_truth(rng, im=i) for i in range(30))]

    def random_alone(names: tuple[str, ...]) -> dict:
        ev = Evaluation(MODEL, seed=2, strategies={n: STRATEGIES[n] for n in names}, oracle_pose={})
        for truth, c in images:
            ev.update(truth, c)
        return ev.compute(bootstrap=0)

    alone = random_alone(("random",))["random"]
    together = random_alone(("all_poses", "random_accepted", "confidence", "random"))
    assert alone == together["random"]
    # noisy_candidates carry no n_inliers or mask columns: every pose is accepted
    assert together["random_accepted"] == alone
