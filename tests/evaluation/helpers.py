"""Synthetic truths and candidates for evaluation tests (no rendering)."""

from __future__ import annotations

import itertools

import numpy as np

from jenga_stream.dataset.reader import ImageTruth
from jenga_stream.evaluation.errors import ErrorModel, symmetric_points
from jenga_stream.evaluation.predictions import Candidates
from jenga_stream.evaluation.strategies import Context
from jenga_stream.geometry import axis_angle
from jenga_stream.selection.filters import ObjectBox

L, W, H = 0.240, 0.115, 0.071
CORNERS = np.array(list(itertools.product((-L / 2, L / 2), (-W / 2, W / 2), (-H / 2, H / 2))))
SYMS = np.stack(
    [np.eye(4), np.diag([1.0, -1, -1, 1]), np.diag([-1.0, 1, -1, 1]), np.diag([-1.0, -1, 1, 1])]
)
DIAMETER = float(np.linalg.norm([L, W, H]))
BOX = ObjectBox.from_vertices(np.array([[-L / 2, -W / 2, -H / 2], [L / 2, W / 2, H / 2]]))


def corner_model() -> ErrorModel:
    """The brick as its 8 corners: every hand-derived value below uses these points."""
    return ErrorModel(points=CORNERS, vertices=CORNERS, symmetries=SYMS, diameter=DIAMETER)


def dense_model(n: int = 400, seed: int = 0) -> ErrorModel:
    rng = np.random.default_rng(seed)
    faces = []
    for _ in range(n // 4):
        p = rng.uniform(-0.5, 0.5, 3) * [L, W, H]
        axis = rng.integers(3)
        p[axis] = np.sign(rng.uniform(-1, 1)) * [L, W, H][axis] / 2
        faces.append(p)
    return ErrorModel(symmetric_points(np.array(faces), SYMS), CORNERS, SYMS, DIAMETER)


def random_truth(rng: np.random.Generator, n: int = 12, scene: int = 0, im: int = 0) -> ImageTruth:
    """A 3 x 4 grid of bricks seen from about 1 m, random camera tilt; some graspable."""
    tilt = axis_angle(rng.normal(size=3), rng.uniform(0.2, 1.0))
    grid = np.array([[(i - 1) * 0.25, (j - 1.5) * 0.12, 0.0] for i in range(3) for j in range(4)])[
        :n
    ]
    t = grid @ tilt.T + [0, 0, 1.2]
    r = np.stack([tilt @ axis_angle([0, 0, 1], rng.normal(0, 0.02)) for _ in range(n)])
    graspable = rng.random(n) < 0.4
    graspable[0] = True
    return ImageTruth(
        scene,
        im,
        np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]]),
        r,
        t,
        graspable,
        rng.uniform(0.3, 1.0, n),
        tilt @ [0, 0, 1.0],
    )


def noisy_candidates(
    rng: np.random.Generator, truth: ImageTruth, noise_m: float = 0.01
) -> Candidates:
    n = len(truth.graspable)
    r = np.stack(
        [rot @ axis_angle(rng.normal(size=3), rng.normal(0, 0.03)) for rot in truth.rotations]
    )
    t = truth.translations + rng.normal(0, noise_m, (n, 3))
    return Candidates(
        r,
        t,
        rng.uniform(0.2, 1.0, n),
        {"visib_ratio": np.clip(truth.visib_fract + rng.normal(0, 0.05, n), 0, 1)},
    )


def gated_candidates(n_inliers: np.ndarray | None) -> tuple[Candidates, Context]:
    """12 bricks with row 5 far above the others, the best detector score and a full
    visibility ratio: the pick of inertial only, confidence and vision only alike."""
    rng = np.random.default_rng(3)
    truth = random_truth(rng)
    n = len(truth.graspable)
    t = truth.translations.copy()
    up = truth.up_cam
    assert up is not None
    t[5] += 0.3 * up  # row 5: a pose far above the others ...
    scores = np.linspace(0.5, 0.9, n)
    scores[5] = 0.99  # ... with the best detector score and a full visibility ratio
    ratio = np.full(n, 0.85)
    ratio[5] = 1.0
    attrs = {"visib_ratio": ratio}
    if n_inliers is not None:
        attrs["n_inliers"] = n_inliers.astype(np.float64)
    c = Candidates(truth.rotations.copy(), t, scores, attrs)
    ctx = Context(truth=truth, rng=rng, diameter=DIAMETER, box=BOX)
    return c, ctx


def with_unexplained(c: Candidates, rows: slice | list[int], share: float) -> Candidates:
    """``c`` with ``share`` of the masks of ``rows`` outside their silhouettes."""
    unexplained = np.zeros(len(c))
    unexplained[rows] = share
    attrs = {**c.attrs, "unexplained_px": unexplained * 500.0, "visible_px": np.full(len(c), 500.0)}
    return Candidates(c.rotations, c.translations, c.scores, attrs)


def with_contradicted(c: Candidates, rows: slice | list[int], share: float) -> Candidates:
    """``c`` with ``share`` of the silhouettes of ``rows`` on a farther brick's mask."""
    contradicted = np.zeros(len(c))
    contradicted[rows] = share
    attrs = {
        **c.attrs,
        "contradicted_px": contradicted * 1000.0,
        "amodal_px": np.full(len(c), 1000.0),
    }
    return Candidates(c.rotations, c.translations, c.scores, attrs)
