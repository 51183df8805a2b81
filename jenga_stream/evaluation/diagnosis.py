"""Why a strategy's first pick fails, and what a better depth would buy (a diagnosis of a
predictions file against its split; not part of the protocol's tables).

Each candidate is tied to the GT brick whose origin lies on the same viewing ray (the
smallest angle between the two directions from the camera, within ``max_angle_deg``):
the pose stage gets the image position of a brick right and, most often, its distance
along that ray wrong (docs/pose.md), so the ray finds the brick a candidate was made
for even when its depth is far off. A candidate with no brick on its ray is left as it is
by the "what if" below.

A first pick is then one of
    graspable      its nearest GT brick (by MSSD) is graspable
    not_graspable  its nearest GT brick is not
    stray          no GT brick within half a diameter (MSSD)
    none           no pick at all
and earns the image's top-1 credit: the share of the protocol's thresholds its ADD-S and
its MSSD pass against the graspable bricks (``matching.match_image``), the two averaged.
With one pick in every image, the mean credit is the method's mAP.

:func:`depth_toward_truth` is the "what if" of the depth: every candidate on a GT brick's
ray moves along that ray by ``fraction`` of the way (in log distance) to the brick's
distance; rotations and image positions stay as estimated.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from jenga_stream.dataset.reader import ImageTruth
from jenga_stream.evaluation import errors
from jenga_stream.evaluation.errors import ErrorModel
from jenga_stream.evaluation.matching import match_image
from jenga_stream.evaluation.predictions import Candidates
from jenga_stream.evaluation.strategies import Posed, indices

F64 = NDArray[np.float64]
KINDS = ("graspable", "not_graspable", "stray", "none")
#: a candidate and a GT brick whose viewing rays are within this angle belong together
RAY_ANGLE_DEG = 1.5


@dataclass(frozen=True)
class RayMatch:
    """Per candidate: its GT brick on the same ray (-1: none), and its relative distance
    error ``|t| / |t_gt| - 1`` (NaN where no brick)."""

    gt: NDArray[np.int64]
    relative_depth_error: F64


def ray_match(
    c: Candidates, truth: ImageTruth, *, max_angle_deg: float = RAY_ANGLE_DEG
) -> RayMatch:
    n = len(c)
    if n == 0 or len(truth.translations) == 0:
        return RayMatch(np.full(n, -1, np.int64), np.full(n, np.nan))
    t, t_gt = c.translations, truth.translations
    d, d_gt = np.linalg.norm(t, axis=1), np.linalg.norm(t_gt, axis=1)
    cos = (t / d[:, None]) @ (t_gt / d_gt[:, None]).T
    g = cos.argmax(axis=1)
    on_ray = np.degrees(np.arccos(np.clip(cos[np.arange(n), g], -1.0, 1.0))) < max_angle_deg
    gt = np.where(on_ray, g, -1).astype(np.int64)
    rel = np.where(on_ray, d / d_gt[g] - 1.0, np.nan)
    return RayMatch(gt, rel)


def depth_toward_truth(
    c: Candidates,
    truth: ImageTruth,
    fraction: float,
    *,
    below_visib: float = np.inf,
    max_angle_deg: float = RAY_ANGLE_DEG,
) -> Candidates:
    """``c`` with each candidate on the ray of a GT brick whose visible fraction is below
    ``below_visib`` moved ``fraction`` of the way (log distance) to that brick's distance.

    ``height_mm`` is dropped (heights then follow the moved translations)."""
    if not 0.0 <= fraction <= 1.0:
        raise ValueError(f"fraction must be in [0, 1], got {fraction}")
    match = ray_match(c, truth, max_angle_deg=max_angle_deg)
    move = match.gt >= 0
    move[move] &= truth.visib_fract[match.gt[move]] < below_visib
    t = c.translations.copy()
    t[move] *= ((1.0 + match.relative_depth_error[move]) ** -fraction)[:, None]
    attrs = {k: v for k, v in c.attrs.items() if k != "height_mm"}
    return Candidates(c.rotations, t, c.scores, attrs)


@dataclass(frozen=True)
class PickOutcome:
    kind: str  # one of KINDS
    credit: float  # in [0, 1]


def pick_outcome(
    c: Candidates, picks: NDArray[np.int64] | Posed, truth: ImageTruth, model: ErrorModel
) -> PickOutcome:
    """What the first of ``picks`` (indices into ``c``, best first; or a strategy's
    :class:`Posed` picks, at their own poses) is, and its credit."""
    first = indices(picks)
    if len(first) == 0:
        return PickOutcome("none", 0.0)
    i = int(first[0])
    r, t = c.rotations[i : i + 1], c.translations[i : i + 1]
    if isinstance(picks, Posed):
        r, t = picks.rotations[:1], picks.translations[:1]
    if len(truth.translations) == 0:
        return PickOutcome("stray", 0.0)
    e_mssd = errors.mssd(model, r, t, truth.rotations, truth.translations)[0]
    nearest = int(e_mssd.argmin())
    if e_mssd[nearest] > 0.5 * model.diameter:
        kind = "stray"
    else:
        kind = "graspable" if truth.graspable[nearest] else "not_graspable"
    q = np.flatnonzero(truth.graspable)
    if len(q) == 0:
        return PickOutcome(kind, 0.0)
    e_adds = errors.adds(model, r, t, truth.rotations[q], truth.translations[q])
    match = match_image(e_adds, e_mssd[None, q], model.diameter)
    return PickOutcome(kind, float(match.tp_adds.mean() + match.tp_mssd.mean()) / 2)


@dataclass
class OutcomeTally:
    """First-pick outcomes of one strategy over a split."""

    credits: dict[str, list[float]] = field(default_factory=lambda: {k: [] for k in KINDS})

    def add(self, outcome: PickOutcome) -> None:
        self.credits[outcome.kind].append(outcome.credit)

    @property
    def images(self) -> int:
        return sum(len(v) for v in self.credits.values())

    def share(self, kind: str) -> float:
        return len(self.credits[kind]) / self.images if self.images else float("nan")

    def mean_credit(self, kind: str | None = None) -> float:
        values = (
            [x for v in self.credits.values() for x in v] if kind is None else self.credits[kind]
        )
        return float(np.mean(values)) if values else float("nan")
