"""Split-level scores from per-image matches, with bootstrap intervals over scenes.

Precision(theta) = sum TP / sum |G| over the split (micro; 0 when nothing is
selected anywhere). AP_e = mean over thresholds; mAP = mean of AP_ADD-S and
AP_MSSD. Coverage = images with >= 1 selected candidate. Recall = sum TP /
sum |Q|, averaged over thresholds and both errors. Top-1 success = images
whose first candidate is within ``TOP1_THRESHOLD`` x diameter (MSSD) of a
graspable brick; an image with no candidate is a failure.

Intervals resample whole scenes (clusters), not images: the images of a scene are views
of one stack, and their outcomes go together: an image bootstrap gives the interval of a
paired difference about two thirds of the scene bootstrap's width (docs/benchmark.md).
Images given no scene are their own cluster.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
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
    sel: np.ndarray,
    q: np.ndarray,
    tpa: np.ndarray,
    tpm: np.ndarray,
    top1: np.ndarray,
    weights: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Per-image arrays sel/q/top1 (N,), tp (N, T); ``weights`` (B, N): how many times each
    image is in each of B resamples (None: the split itself, once)."""
    w = np.ones((1, len(sel))) if weights is None else np.asarray(weights, np.float64)
    n_sel = (w @ sel)[:, None]
    n_q = (w @ q)[:, None]
    tp_a, tp_m = w @ tpa.reshape(len(sel), -1), w @ tpm.reshape(len(sel), -1)
    with np.errstate(invalid="ignore", divide="ignore"):
        prec_a = np.where(n_sel > 0, tp_a / n_sel, 0.0)
        prec_m = np.where(n_sel > 0, tp_m / n_sel, 0.0)
        rec = np.where(n_q > 0, (tp_a + tp_m) / (2 * n_q), 0.0)
    ap_a, ap_m = prec_a.mean(axis=-1), prec_m.mean(axis=-1)
    total = w.sum(axis=-1)
    out = {
        "ap_adds": ap_a,
        "ap_mssd": ap_m,
        "map": (ap_a + ap_m) / 2,
        "coverage": (w @ (sel > 0)) / total,
        "recall": rec.mean(axis=-1),
        "top1_success": (w @ top1) / total,
        "_prec_a": prec_a,
        "_prec_m": prec_m,
    }
    return out if weights is not None else {k: v[0] for k, v in out.items()}


def _resamples(groups: np.ndarray, bootstrap: int, seed: int) -> Iterator[np.ndarray]:
    """``bootstrap`` resamples of the clusters (``groups``: one id per image) with
    replacement, 250 at a time (bounds memory): image weights (B, N), each image counted
    as often as its cluster was drawn."""
    _, cluster = np.unique(np.asarray(groups), return_inverse=True)
    k = int(cluster.max()) + 1 if len(cluster) else 0
    rng = np.random.default_rng(seed)
    for start in range(0, bootstrap, 250):
        draws = rng.multinomial(k, np.full(k, 1.0 / k), size=min(250, bootstrap - start))
        yield draws[:, cluster].astype(np.float64)


class MethodAccumulator:
    """``update`` with each image's match, then ``compute``."""

    def __init__(self) -> None:
        self._matches: list[ImageMatch] = []
        self._groups: list[int] = []

    def update(self, match: ImageMatch, group: int | None = None) -> None:
        """``group``: the image's scene (the bootstrap's cluster); None: its own."""
        self._matches.append(match)
        self._groups.append(-len(self._matches) if group is None else int(group))

    @property
    def groups(self) -> np.ndarray:
        return np.array(self._groups, np.int64)

    def __len__(self) -> int:
        return len(self._matches)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per image: selected, graspable, TP ADD-S (N, T), TP MSSD (N, T), top-1 ok."""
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
                _scores(sel, q, tpa, tpm, top1, weights=w)
                for w in _resamples(self.groups, bootstrap, seed)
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


def pooled(parts: Sequence[MethodAccumulator]) -> MethodAccumulator:
    """One accumulator over several splits, their images in order. Each split's clusters
    stay its own: scene 3 of one split and scene 3 of another are different stacks."""
    out = MethodAccumulator()
    offset = 0
    for part in parts:
        if not len(part):
            continue
        _, cluster = np.unique(part.groups, return_inverse=True)
        for match, c in zip(part._matches, cluster, strict=True):
            out.update(match, offset + int(c))
        offset += int(cluster.max()) + 1
    return out


def paired_map_difference(
    a: MethodAccumulator, b: MethodAccumulator, *, bootstrap: int = 2000, seed: int = 0
) -> tuple[float, float, float]:
    """mAP(a) - mAP(b) and its percentile 95% interval, the scenes resampled together:
    both accumulators must hold the same images in the same order."""
    xa, xb = a.arrays(), b.arrays()
    n = len(xa[0])
    if n == 0 or n != len(xb[0]) or not np.array_equal(a.groups, b.groups):
        raise ValueError(f"paired scores need the same images on both sides ({n}, {len(xb[0])})")
    point = float(_scores(*xa)["map"] - _scores(*xb)["map"])
    diffs = [
        _scores(*xa, weights=w)["map"] - _scores(*xb, weights=w)["map"]
        for w in _resamples(a.groups, bootstrap, seed)
    ]
    lo, hi = np.percentile(np.concatenate(diffs), [2.5, 97.5])
    return point, float(lo), float(hi)
