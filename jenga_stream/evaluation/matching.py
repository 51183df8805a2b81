"""Per-image matching of selected candidates G to the graspable GT set Q (SPEC section 7).

One optimal assignment per error type (Hungarian, ``linear_sum_assignment``)
on the cost matrix of errors; at threshold theta a matched pair with
error < theta * diameter is a TP, every other selected candidate an FP.
Errors are clipped at the largest threshold before the assignment (pairs past
it can never be a TP, so they are interchangeable) - recorded in the report's
``protocol``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from jenga_stream.evaluation import errors
from jenga_stream.evaluation.errors import ErrorModel

#: Fractions of the object diameter (BOP-style): 0.05, 0.10, ..., 0.50.
THRESHOLDS: NDArray[np.float64] = np.round(np.arange(1, 11) * 0.05, 2)
#: Top-1 success: the first-ranked candidate is within this MSSD of a graspable brick.
TOP1_THRESHOLD = 0.10


@dataclass(frozen=True)
class ImageMatch:
    n_selected: int
    n_graspable: int
    tp_adds: NDArray[np.int64]  # (T,) TP count per threshold
    tp_mssd: NDArray[np.int64]
    top1_ok: bool


def protocol_errors(
    model: ErrorModel, r_e: np.ndarray, t_e: np.ndarray, r_g: np.ndarray, t_g: np.ndarray
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """ADD-S and MSSD, each (P, G) metres, of the estimates against the GT poses, clipped at
    the largest threshold (see above)."""
    cap = float(THRESHOLDS[-1]) * model.diameter
    adds = errors.adds(model, r_e, t_e, r_g, t_g, cap=cap)
    return adds, np.minimum(errors.mssd(model, r_e, t_e, r_g, t_g), cap)


def true_positives(cost: np.ndarray, limits: np.ndarray) -> NDArray[np.int64]:
    """TP count per limit (metres) of one optimal assignment on ``cost`` (G, Q)."""
    if cost.size == 0:
        return np.zeros(len(limits), np.int64)
    rows, cols = linear_sum_assignment(cost)
    matched = cost[rows, cols]
    return (matched[None, :] < limits[:, None]).sum(axis=1).astype(np.int64)


def match_image(
    adds: np.ndarray, mssd: np.ndarray, diameter: float, *, thresholds: np.ndarray = THRESHOLDS
) -> ImageMatch:
    """``adds``/``mssd``: (G, Q) errors in metres of the selected candidates, best first."""
    limits = np.asarray(thresholds) * diameter
    n_sel, n_q = adds.shape
    top1 = bool(n_sel > 0 and n_q > 0 and mssd[0].min() < TOP1_THRESHOLD * diameter)
    return ImageMatch(n_sel, n_q, true_positives(adds, limits), true_positives(mssd, limits), top1)
