"""Split-level scores from per-image matches, with bootstrap intervals over images.

Precision(theta) = sum TP / sum |G| over the split (micro; 0 when nothing is
selected anywhere). AP_e = mean over thresholds; mAP = mean of AP_ADD-S and
AP_MSSD. Coverage = images with >= 1 selected candidate. Recall = sum TP /
sum |Q|, averaged over thresholds and both errors. Top-1 success = images
whose first candidate is within ``TOP1_THRESHOLD`` x diameter (MSSD) of a
graspable brick; an image with no candidate is a failure.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from jenga_stream.evaluation.matching import THRESHOLDS, ImageMatch

METRICS = ("ap_adds", "ap_mssd", "map", "coverage", "recall", "top1_success")


@dataclass(frozen=True)
class MethodScores:
    ap_adds: float
    ap_mssd: float
    map: float
    coverage: float
    recall: float
    top1_success: float
    n_images: int
    precision_adds: tuple[float, ...]
    precision_mssd: tuple[float, ...]
    ci95: dict[str, tuple[float, float]] = field(default_factory=dict)

    def __str__(self) -> str:
        return " ".join(f"{m}={getattr(self, m):.3f}" for m in METRICS) + f" n={self.n_images}"


def _scores(
    sel: np.ndarray, q: np.ndarray, tpa: np.ndarray, tpm: np.ndarray, top1: np.ndarray
) -> dict[str, np.ndarray]:
    """Vectorised over a leading resample axis: sel/q/top1 (B, N), tp (B, N, T)."""
    n_sel = sel.sum(axis=-1)[..., None]
    n_q = q.sum(axis=-1)[..., None]
    with np.errstate(invalid="ignore", divide="ignore"):
        prec_a = np.where(n_sel > 0, tpa.sum(axis=-2) / n_sel, 0.0)
        prec_m = np.where(n_sel > 0, tpm.sum(axis=-2) / n_sel, 0.0)
        rec = np.where(n_q > 0, (tpa.sum(axis=-2) + tpm.sum(axis=-2)) / (2 * n_q), 0.0)
    ap_a, ap_m = prec_a.mean(axis=-1), prec_m.mean(axis=-1)
    return {
        "ap_adds": ap_a,
        "ap_mssd": ap_m,
        "map": (ap_a + ap_m) / 2,
        "coverage": (sel > 0).mean(axis=-1),
        "recall": rec.mean(axis=-1),
        "top1_success": top1.mean(axis=-1),
        "_prec_a": prec_a,
        "_prec_m": prec_m,
    }


def _resamples(n: int, bootstrap: int, seed: int) -> Iterator[np.ndarray]:
    """``bootstrap`` resamples of n images with replacement, 250 at a time (bounds memory):
    index arrays (B, n)."""
    rng = np.random.default_rng(seed)
    for start in range(0, bootstrap, 250):
        yield rng.integers(0, n, size=(min(250, bootstrap - start), n))


class MethodAccumulator:
    """``update`` with each image's match, then ``compute``."""

    def __init__(self) -> None:
        self._matches: list[ImageMatch] = []

    def update(self, match: ImageMatch) -> None:
        self._matches.append(match)

    def __len__(self) -> int:
        return len(self._matches)

    def arrays(self) -> tuple[np.ndarray, ...]:
        m = self._matches
        t = len(THRESHOLDS)
        return (
            np.array([x.n_selected for x in m], dtype=np.float64),
            np.array([x.n_graspable for x in m], dtype=np.float64),
            np.array([x.tp_adds for x in m], dtype=np.float64).reshape(-1, t),
            np.array([x.tp_mssd for x in m], dtype=np.float64).reshape(-1, t),
            np.array([x.top1_ok for x in m], dtype=np.float64),
        )

    def compute(self, *, bootstrap: int = 1000, seed: int = 0) -> MethodScores:
        if not self._matches:
            raise ValueError("no images were scored")
        sel, q, tpa, tpm, top1 = self.arrays()
        point = _scores(sel, q, tpa, tpm, top1)
        ci: dict[str, tuple[float, float]] = {}
        if bootstrap > 0:
            chunks = [
                _scores(sel[idx], q[idx], tpa[idx], tpm[idx], top1[idx])
                for idx in _resamples(len(sel), bootstrap, seed)
            ]
            for metric in METRICS:
                values = np.concatenate([c[metric] for c in chunks])
                lo, hi = np.percentile(values, [2.5, 97.5])
                ci[metric] = (float(lo), float(hi))
        return MethodScores(
            ap_adds=float(point["ap_adds"]),
            ap_mssd=float(point["ap_mssd"]),
            map=float(point["map"]),
            coverage=float(point["coverage"]),
            recall=float(point["recall"]),
            top1_success=float(point["top1_success"]),
            n_images=len(sel),
            precision_adds=tuple(float(v) for v in point["_prec_a"]),
            precision_mssd=tuple(float(v) for v in point["_prec_m"]),
            ci95=ci,
        )


def paired_map_difference(
    a: MethodAccumulator, b: MethodAccumulator, *, bootstrap: int = 2000, seed: int = 0
) -> tuple[float, float, float]:
    """mAP(a) - mAP(b) and its percentile 95% interval, the images resampled together:
    both accumulators must hold the same images in the same order."""
    xa, xb = a.arrays(), b.arrays()
    n = len(xa[0])
    if n == 0 or n != len(xb[0]):
        raise ValueError(f"paired scores need the same images on both sides ({n}, {len(xb[0])})")
    point = float(_scores(*xa)["map"] - _scores(*xb)["map"])
    diffs = [
        _scores(*(x[idx] for x in xa))["map"] - _scores(*(x[idx] for x in xb))["map"]
        for idx in _resamples(n, bootstrap, seed)
    ]
    lo, hi = np.percentile(np.concatenate(diffs), [2.5, 97.5])
    return point, float(lo), float(hi)
