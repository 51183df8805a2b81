"""Hierarchical binary surface encoding (ZebraPose): recursive balanced 2-means.

Dense surface samples are split in two equal halves by a balanced 2-means; each
half is split again, ``bits`` times. Bit 0 (the most significant) is the first
split. Code c (an integer in [0, 2**bits)) names the group at the leaves; its 3D
point is the mean of the group's samples. Groups differ in size by at most one
sample (balanced at every level).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

F64 = NDArray[np.float64]


def balanced_split(points: F64, rng: np.random.Generator, iters: int = 8) -> NDArray[np.bool_]:
    """Boolean mask of the "1" half of a balanced 2-means split (sizes differ by <= 1).

    Groups of fewer than 64 points are cut at the median of their principal axis
    (what the 2-means converges to at that size, at a fraction of the cost).
    """
    n = len(points)
    if n < 2:
        return np.zeros(n, bool)
    if n < 64:
        iters = 0
    # initialise along the principal axis, then Lloyd steps with a median (balanced) cut
    centred = points - points.mean(axis=0)
    axis = np.linalg.svd(centred, full_matrices=False)[2][0]
    score = centred @ axis
    for _ in range(iters):
        half = np.zeros(n, bool)
        half[np.argsort(score, kind="stable")[n // 2 :]] = True
        c0, c1 = points[~half].mean(axis=0), points[half].mean(axis=0)
        new = np.linalg.norm(points - c0, axis=1) - np.linalg.norm(points - c1, axis=1)
        if np.allclose(new, score):
            break
        score = new
    half = np.zeros(n, bool)
    half[np.argsort(score + 1e-12 * rng.standard_normal(n), kind="stable")[n // 2 :]] = True
    return half


@dataclass(frozen=True)
class SurfaceCode:
    bits: int
    samples: F64  # (N, 3) model-frame surface samples, metres
    sample_codes: NDArray[np.int64]  # (N,) leaf code of each sample
    centres: F64  # (2**bits, 3) mean point of each code's group

    @staticmethod
    def build(samples: F64, bits: int, seed: int = 0) -> SurfaceCode:
        if len(samples) < 2**bits:
            raise ValueError(f"{len(samples)} samples cannot fill 2**{bits} groups")
        rng = np.random.default_rng(seed)
        codes = np.zeros(len(samples), np.int64)
        groups = [np.arange(len(samples))]
        for _level in range(bits):
            nxt = []
            for idx in groups:
                one = balanced_split(samples[idx], rng)
                codes[idx] = codes[idx] * 2 + one
                nxt += [idx[~one], idx[one]]
            groups = nxt
        centres = np.zeros((2**bits, 3))
        np.add.at(centres, codes, samples)
        centres /= np.bincount(codes, minlength=2**bits)[:, None]
        return SurfaceCode(bits, samples, codes, centres)

    @cached_property
    def _tree(self) -> cKDTree:
        return cKDTree(self.samples)

    def code_of(self, points: F64) -> NDArray[np.int64]:
        """Code of model-frame points: that of the nearest sample."""
        _, idx = self._tree.query(np.asarray(points, np.float64).reshape(-1, 3))
        return self.sample_codes[idx]

    def to_bits(self, codes: NDArray[np.int64]) -> NDArray[np.uint8]:
        """(..., bits) with the most significant bit first."""
        shifts = np.arange(self.bits - 1, -1, -1)
        return ((np.asarray(codes)[..., None] >> shifts) & 1).astype(np.uint8)

    def from_bits(self, bits: np.ndarray) -> NDArray[np.int64]:
        weights = 2 ** np.arange(self.bits - 1, -1, -1)
        return (np.asarray(bits).astype(np.int64) * weights).sum(axis=-1)

    def arrays(self) -> dict[str, np.ndarray]:
        """For saving with the weights (state-dict friendly)."""
        return {
            "bits": np.array(self.bits),
            "samples": self.samples,
            "sample_codes": self.sample_codes,
            "centres": self.centres,
        }

    @staticmethod
    def from_arrays(a: dict[str, np.ndarray]) -> SurfaceCode:
        return SurfaceCode(
            int(a["bits"]),
            np.asarray(a["samples"], np.float64),
            np.asarray(a["sample_codes"], np.int64),
            np.asarray(a["centres"], np.float64),
        )
