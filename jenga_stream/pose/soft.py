"""Soft decoding of the surface codes and a PnP refinement on it.

Prefix decoding (``decoding.read_codes``) reads a cell's code only down to its first
unsure bit and drops the cell below ``min_bits`` sure bits. On a partly hidden brick
most cells stop early: where along a plain face a patch lies is unsure, so an early bit
that splits the face lengthwise is unsure, and every finer bit after it, even one that
only says where across the face the cell is, is thrown away. On val (GT boxes) a brick
less than half visible keeps a median of 129 of its 595 cells, and PnP on so few,
coarse points gets its distance wrong; PnP on the true surface points of the same
cells gets it right to 0.1%.

Here a cell's point is instead the expectation over the groups of the next
``extra_bits`` bits below its sure prefix, each group weighed by the product of the
cell's bit probabilities, with the covariance of that mixture (plus the spread of the
groups themselves). An unsure lengthwise bit then leaves a point stretched along the
face, which still fixes the brick across it. The pose found by RANSAC on the prefix
points is then refined on these points (:mod:`jenga_stream.pose.refine`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from jenga_stream.pose.decoding import level_centres

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class SoftRefineConfig:
    enabled: bool = True
    extra_bits: int = 5  # bits past the first unsure one that are expanded (2**5 groups)
    min_bits: int = 3  # cells with fewer sure bits are left out
    max_points: int = 400  # per RoI, a spread subsample (as for RANSAC)
    gate: float = 3.0  # whitened residual that keeps a point in a round
    rounds: int = 2  # whitening and gate recomputed at each round's start
    iterations: int = 3  # Gauss-Newton steps a round (5 are no better on val)
    huber: float = 1.5  # whitened residual where the Huber weight starts to fall
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0 <= self.extra_bits <= 10:
            raise ValueError(f"extra_bits must be in 0..10, got {self.extra_bits}")
        if self.min_bits < 0 or self.max_points < 6 or self.rounds < 1 or self.iterations < 1:
            raise ValueError(f"invalid soft refinement settings: {self}")
        if not (self.gate > 0 and self.huber > 0):
            raise ValueError(f"gate and huber must be > 0: {self}")


@dataclass(frozen=True)
class CodeLevels:
    """Every prefix group's point and spread, all levels in one array (for one gather).

    Level k's groups sit at rows ``offsets[k] .. offsets[k] + 2**k``: ``points`` is the
    mean of the group's leaves' points, ``spread`` their mean squared distance to it."""

    bits: int
    points: F64  # (2**(bits + 1) - 1, 3)
    spread: F64  # (2**(bits + 1) - 1,)
    offsets: NDArray[np.int64]  # (bits + 1,)

    def blocks(self, m: int) -> tuple[NDArray[np.float32], NDArray[np.int64]]:
        """The moments of each group of the levels m..bits in blocks of the 2**m groups
        under one common prefix: (blocks (B, 2**m, 9) float32, first block of each level
        (bits + 1,), -1 below m). A level-L group g is at block ``first[L] + (g >> m)``,
        row ``g & (2**m - 1)``. Per group: its point, then E[x x^T] over its leaves taken
        as spread evenly over the three axes (xx, xy, xz, yy, yz, zz)."""
        if m not in self._blocks:
            p = self.points
            iso = self.spread / 3
            second = [p[:, 0] ** 2 + iso, p[:, 0] * p[:, 1], p[:, 0] * p[:, 2]]
            second += [p[:, 1] ** 2 + iso, p[:, 1] * p[:, 2], p[:, 2] ** 2 + iso]
            moments = np.concatenate([p, np.stack(second, 1)], 1).astype(np.float32)
            parts, first, at = [], np.full(self.bits + 1, -1, np.int64), 0
            for level in range(m, self.bits + 1):
                rows = moments[self.offsets[level] : self.offsets[level] + 2**level]
                parts.append(rows.reshape(-1, 2**m, 9))
                first[level] = at
                at += 2 ** (level - m)
            self._blocks[m] = (np.concatenate(parts), first)
        return self._blocks[m]

    @cached_property
    def _blocks(self) -> dict[int, tuple[NDArray[np.float32], NDArray[np.int64]]]:
        return {}

    @staticmethod
    def of(centres: F64) -> CodeLevels:
        levels = level_centres(centres)  # raises for a count that is not a power of two
        bits = len(levels) - 1
        spread = []
        for k, mean in enumerate(levels):
            g = centres.reshape(2**k, 2 ** (bits - k), 3)
            spread.append(((g - mean[:, None]) ** 2).sum(-1).mean(axis=1))
        offsets = np.cumsum([0] + [2**k for k in range(bits)]).astype(np.int64)
        return CodeLevels(bits, np.concatenate(levels), np.concatenate(spread), offsets)


def soft_points(
    bit_logits: np.ndarray,
    codes: np.ndarray,
    depth: np.ndarray,
    levels: CodeLevels,
    extra_bits: int,
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """(mean (M, 3), covariance (M, 3, 3), float32) of each cell's point: the mixture of the groups
    ``extra_bits`` levels below its sure prefix, each weighed by the product of the cell's
    bit probabilities (a window that would run past the last bit ends there instead,
    starting among the sure bits, whose probabilities then count too).

    bit_logits: (M, bits); codes, depth: as ``read_codes`` gives them."""
    bits = levels.bits
    m = min(extra_bits, bits)
    start = np.minimum(np.asarray(depth, np.int64), bits - m)  # first expanded bit
    prefix = np.asarray(codes, np.int64) >> (bits - start)
    blocks, first = levels.blocks(m)
    moments = blocks[first[start + m] + prefix]  # (M, 2**m, 9): the groups under the prefix
    # the groups' weights: the product of q (bit 1) or 1 - q (bit 0) over the window, built
    # bit by bit, most significant first (so group g is the g-th of its prefix's subtree)
    win = np.take_along_axis(np.asarray(bit_logits, np.float32), start[:, None] + np.arange(m), 1)
    q = 1.0 / (1.0 + np.exp(-win))
    w: np.ndarray = np.ones((len(q), 1), np.float32)
    for j in range(m):  # group 2g + b of the next level is group g with bit j = b
        nxt = np.empty((len(q), w.shape[1], 2), np.float32)
        np.multiply(w, 1 - q[:, j : j + 1], out=nxt[..., 0])
        np.multiply(w, q[:, j : j + 1], out=nxt[..., 1])
        w = nxt.reshape(len(q), -1)
    mix = (w[:, None, :] @ moments)[:, 0]  # the mixture's moments, (M, 9)
    mean = mix[:, :3]
    # covariance = E[x x^T] - mean mean^T. float32 is ample: metres with millimetre
    # structure, and the whitening adds at least a quarter pixel^2 to what it projects to
    second = mix[:, 3:][:, [0, 1, 2, 1, 3, 4, 2, 4, 5]].reshape(-1, 3, 3)
    cov = second - mean[:, :, None] * mean[:, None, :]
    return mean, cov


def subsample(which: np.ndarray, n_rois: int, max_points: int, seed: int) -> NDArray[np.int64]:
    """Indices of at most ``max_points`` entries of each RoI (``which``: RoI of each entry,
    sorted), in order; a fixed-seed draw, so a frame always gives the same points."""
    rng = np.random.default_rng(seed)
    bounds = np.searchsorted(which, np.arange(n_rois + 1))
    keep = []
    for i in range(n_rois):
        a, b = int(bounds[i]), int(bounds[i + 1])
        if b - a > max_points:
            keep.append(a + np.sort(rng.choice(b - a, max_points, replace=False)))
        else:
            keep.append(np.arange(a, b))
    return np.concatenate(keep).astype(np.int64) if keep else np.zeros(0, np.int64)
