"""What the all-poses and random rows of a split read with perfect poses, and why they differ.

Take every brick at least ``MIN_VISIB`` visible at its GT pose as a candidate (what a
perfect detector and pose stage would hand the protocol). Then, per image and for each
error type and threshold (SPEC section 7):

- **all poses** selects every candidate: one Hungarian assignment to the graspable set Q,
  so each graspable brick credits at most one candidate. The row's precision is
  ``sum TP / sum |G|`` over the split.
- **random** selects one candidate. It is a TP when its error to *some* graspable brick is
  under the threshold: nothing else competes for that brick. Its expected precision is the
  mean over images of the share of candidates within the threshold of Q.

The two would agree if only graspable bricks were ever within a threshold of a graspable
brick. On a stack they are not: the brick under a graspable one, or beside it, is within
the looser thresholds of it (ADD-S, a closest-point distance, most of all). A random pick
on such a neighbour earns credit that the one-to-one matching of all poses gives only
once. :attr:`SplitCredit.credit_ratio` is that factor per error type; ``random / all``
also carries the weighting (a micro precision against a mean over images).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from jenga_stream.dataset.reader import ImageTruth
from jenga_stream.evaluation.errors import ErrorModel
from jenga_stream.evaluation.matching import THRESHOLDS, protocol_errors, true_positives

#: candidates: bricks at least this visible (the benchmark's "seen" bricks)
MIN_VISIB = 0.1


@dataclass(frozen=True)
class ImageCredit:
    """One image's candidates and, per error type, TP counts averaged over thresholds."""

    n_candidates: int
    n_graspable: int
    matched: NDArray[np.float64]  # (2,) one-to-one TPs (ADD-S, MSSD), mean over thresholds
    within: NDArray[np.float64]  # (2,) candidates within the threshold of some graspable


@dataclass(frozen=True)
class SplitCredit:
    n_images: int
    n_candidates: int
    n_graspable: int
    all_poses: NDArray[np.float64]  # (2,) precision of all poses, ADD-S and MSSD
    random: NDArray[np.float64]  # (2,) expected precision of one uniform pick
    credit_ratio: NDArray[np.float64]  # (2,) sum within / sum matched

    @property
    def all_poses_map(self) -> float:
        return float(self.all_poses.mean())

    @property
    def random_map(self) -> float:
        return float(self.random.mean())


def image_credit(
    model: ErrorModel, truth: ImageTruth, *, min_visib: float = MIN_VISIB
) -> ImageCredit:
    seen = truth.visib_fract >= min_visib
    cand = np.flatnonzero(seen)
    q = np.flatnonzero(seen & truth.graspable)
    matched, within = np.zeros(2), np.zeros(2)
    if len(cand) and len(q):
        limits = THRESHOLDS * model.diameter
        pair = protocol_errors(
            model,
            truth.rotations[cand],
            truth.translations[cand],
            truth.rotations[q],
            truth.translations[q],
        )
        for k, e in enumerate(pair):
            matched[k] = true_positives(e, limits).mean()
            within[k] = (e.min(axis=1)[None] < limits[:, None]).sum(axis=1).mean()
    return ImageCredit(len(cand), len(q), matched, within)


def split_credit(model: ErrorModel, truths: Iterable[ImageTruth]) -> SplitCredit:
    per = [image_credit(model, t) for t in truths]
    n = np.array([p.n_candidates for p in per], dtype=np.float64)
    matched = np.array([p.matched for p in per]).reshape(-1, 2)
    within = np.array([p.within for p in per]).reshape(-1, 2)
    some = n > 0
    total = max(float(n.sum()), 1.0)
    random = (within[some] / n[some, None]).mean(axis=0) if some.any() else np.zeros(2)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = within.sum(axis=0) / matched.sum(axis=0)
    return SplitCredit(
        n_images=len(per),
        n_candidates=int(n.sum()),
        n_graspable=int(sum(p.n_graspable for p in per)),
        all_poses=matched.sum(axis=0) / total,
        random=random,
        credit_ratio=ratio,
    )
