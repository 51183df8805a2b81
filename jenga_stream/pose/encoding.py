"""Hierarchical binary surface encoding (ZebraPose): recursive balanced 2-means.

Dense surface samples are split in two equal halves by a balanced 2-means; each
half is split again, ``bits`` times. Bit 0 (the most significant) is the first
split. Code c (an integer in [0, 2**bits)) names the group at the leaves; its 3D
point is the mean of the group's samples. Groups differ in size by at most one
sample (balanced at every level).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

F64 = NDArray[np.float64]


def balanced_split(points: F64, iters: int = 8) -> NDArray[np.bool_]:
    """Boolean mask of the "1" half of a balanced 2-means split (sizes differ by <= 1).

    Groups of fewer than 64 points are cut at the median of their principal axis
    (what the 2-means converges to at that size, at a fraction of the cost).

    The same on every machine: LAPACK returns the principal axis with an arbitrary sign
    (it differs between BLAS builds and CPU kernels), so the axis is turned to have its
    largest component positive (of two equally large, within ``LEAD_TOL``, the first);
    equal scores at the median go by sample index (stable sort). The "1" half is the far
    side of that axis.
    """
    if len(points) < 2:
        return np.zeros(len(points), bool)
    return balanced_splits(np.asarray(points)[None], iters)[0]


def balanced_splits(points: F64, iters: int = 8) -> NDArray[np.bool_]:
    """``balanced_split`` of G groups of n points at once, (G, n, 3) -> (G, n) (a level of
    a code is 2**level groups of one size); each group stops its Lloyd steps when it
    converges, as it would alone."""
    g, n, _ = points.shape
    if n < 64:
        iters = 0
    centred = points - points.mean(axis=1, keepdims=True)
    axes = np.linalg.svd(centred, full_matrices=False)[2][:, 0]  # (G, 3)
    axes = axes * np.sign(np.take_along_axis(axes, _leading_component(axes)[:, None], 1))
    score = np.einsum("gnk,gk->gn", centred, axes)
    active = np.ones(g, bool)
    for _ in range(iters):
        if not active.any():
            break
        a = np.flatnonzero(active)
        pts, sc = points[a], score[a]
        order = np.argsort(sc, axis=1, kind="stable")
        # each half's mean over its points in index order, as a boolean selection takes them
        low, high = np.sort(order[:, : n // 2], axis=1), np.sort(order[:, n // 2 :], axis=1)
        c0 = np.take_along_axis(pts, low[..., None], 1).mean(axis=1)
        c1 = np.take_along_axis(pts, high[..., None], 1).mean(axis=1)
        new = np.linalg.norm(pts - c0[:, None], axis=2) - np.linalg.norm(pts - c1[:, None], axis=2)
        done = np.isclose(new, sc).all(axis=1)  # np.allclose, group by group
        score[a[~done]] = new[~done]
        active[a[done]] = False
    half = np.zeros((g, n), bool)
    np.put_along_axis(half, np.argsort(score, axis=1, kind="stable")[:, n // 2 :], True, 1)
    return half


#: components of a unit axis this close in magnitude count as equally large: an axis along
#: a face diagonal has two, equal but for the last bits, which differ with the BLAS kernel
LEAD_TOL = 1e-9


def _leading_component(axes: F64) -> NDArray[np.intp]:
    """Per axis, the index of its largest component by magnitude, the lowest index among
    those within ``LEAD_TOL`` of the largest (so the sign rule does not hang on ulps)."""
    mag = np.abs(axes)
    return np.argmax(mag >= mag.max(axis=1, keepdims=True) - LEAD_TOL, axis=1)


def node_index(level: int, prefix: int | np.ndarray) -> int | np.ndarray:
    """Heap index of the split node at ``level`` (0 = the first split) whose group has the
    ``level``-bit code ``prefix``: nodes are numbered level by level, prefix order."""
    return (1 << level) - 1 + prefix


@dataclass(frozen=True)
class SurfaceCode:
    """The code: every sample's leaf code and every leaf's mean point.

    ``orientation`` (one flag per split node, ``node_index`` order) says which half of
    each split is "1": False for the canonical half (``balanced_split``), True for the
    other. The groups are the same either way; a network is trained for one labelling,
    so its weights carry the orientation it was trained with (``arrays``)."""

    bits: int
    samples: F64  # (N, 3) model-frame surface samples, metres
    sample_codes: NDArray[np.int64]  # (N,) leaf code of each sample
    centres: F64  # (2**bits, 3) mean point of each code's group
    orientation: NDArray[np.bool_]  # (2**bits - 1,) True: the split's halves swapped

    @staticmethod
    def build(samples: F64, bits: int, orientation: NDArray[np.bool_] | None = None) -> SurfaceCode:
        """The canonical code of ``samples`` (deterministic across machines), or the same
        groups labelled by ``orientation``."""
        if len(samples) < 2**bits:
            raise ValueError(f"{len(samples)} samples cannot fill 2**{bits} groups")
        flips = np.zeros(2**bits - 1, bool) if orientation is None else np.asarray(orientation)
        if flips.shape != (2**bits - 1,):
            raise ValueError(f"a {bits}-bit code needs {2**bits - 1} orientation flags")
        codes = np.zeros(len(samples), np.int64)
        groups = [np.arange(len(samples))]  # groups[p]: the samples with code prefix p
        for level in range(bits):
            sizes = {len(idx) for idx in groups}
            if len(sizes) == 1 and (n := sizes.pop()) >= 2 and n % 2 == 0:  # all at once
                members = np.stack(groups)  # (G, n)
                ones = balanced_splits(samples[members])
                ones ^= flips[node_index(level, np.arange(len(groups)))][:, None]
                codes[members] = codes[members] * 2 + ones
                # each group's members in order, the "0" half first (as one by one)
                order = np.argsort(ones, axis=1, kind="stable")
                ordered = np.take_along_axis(members, order, 1)
                groups = list(ordered.reshape(-1, n // 2))
                continue
            nxt = []
            for prefix, idx in enumerate(groups):
                one = balanced_split(samples[idx])
                if flips[node_index(level, prefix)]:
                    one = ~one
                codes[idx] = codes[idx] * 2 + one
                nxt += [idx[~one], idx[one]]
            groups = nxt
        return SurfaceCode(bits, samples, codes, leaf_means(samples, codes, bits), flips.copy())

    def oriented(self, orientation: NDArray[np.bool_]) -> SurfaceCode:
        """This code's groups labelled by ``orientation`` instead (this code must be the
        canonical one): a relabelling, no splits recomputed."""
        if self.orientation.any():
            raise ValueError("oriented() relabels the canonical code")
        flips = np.asarray(orientation, bool)
        if flips.shape != self.orientation.shape:
            raise ValueError(f"a {self.bits}-bit code needs {len(self.orientation)} flags")
        canonical_bits = self.to_bits(self.sample_codes)
        prefix = np.zeros(len(self.sample_codes), np.int64)
        for level in range(self.bits):
            flip = flips[node_index(level, prefix)]
            prefix = prefix * 2 + (canonical_bits[:, level].astype(bool) ^ flip)
        return SurfaceCode(
            self.bits,
            self.samples,
            prefix,
            leaf_means(self.samples, prefix, self.bits),
            flips.copy(),
        )

    def orientation_matching(self, centres: F64, atol: float = 1e-6) -> NDArray[np.bool_]:
        """The orientation under which this (canonical) code has the leaf means
        ``centres``, e.g. a network's code built elsewhere; ValueError if the groups
        themselves differ."""
        if self.orientation.any():
            raise ValueError("orientation_matching() starts from the canonical code")
        centres = np.asarray(centres, np.float64)
        if centres.shape != self.centres.shape:
            raise ValueError(f"expected {self.centres.shape} centres, got {centres.shape}")
        flips = np.zeros(2**self.bits - 1, bool)
        canonical_of = np.zeros(1, np.int64)  # oriented prefix -> canonical prefix, per level
        for level in range(self.bits):
            mine = self.centres.reshape(2 ** (level + 1), -1, 3).mean(axis=1)
            theirs = centres.reshape(2 ** (level + 1), -1, 3).mean(axis=1)
            c0, c1 = 2 * canonical_of, 2 * canonical_of + 1
            r0, r1 = theirs[0::2], theirs[1::2]
            keep = np.linalg.norm(mine[c0] - r0, axis=1) + np.linalg.norm(mine[c1] - r1, axis=1)
            swap = np.linalg.norm(mine[c1] - r0, axis=1) + np.linalg.norm(mine[c0] - r1, axis=1)
            flip = swap < keep
            flips[node_index(level, np.arange(len(flip)))] = flip
            nxt = np.empty(2 * len(canonical_of), np.int64)
            nxt[0::2] = np.where(flip, c1, c0)
            nxt[1::2] = np.where(flip, c0, c1)
            canonical_of = nxt
        got = self.oriented(flips).centres
        worst = float(np.abs(got - centres).max())
        if worst > atol:
            raise ValueError(f"the groups differ, not just their labels (max {worst:.2e} m)")
        return flips

    def checksum(self) -> str:
        """A short hash of the leaf means rounded to 1 nm (identifies the code)."""
        rounded = np.round(self.centres * 1e9).astype(np.int64)
        return hashlib.sha256(rounded.tobytes()).hexdigest()[:16]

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


def leaf_means(samples: F64, codes: NDArray[np.int64], bits: int) -> F64:
    centres = np.zeros((2**bits, 3))
    np.add.at(centres, codes, samples)
    return centres / np.bincount(codes, minlength=2**bits)[:, None]


def pack_orientation(flips: NDArray[np.bool_]) -> NDArray[np.uint8]:
    """The orientation flags as bytes, for a weights file (2**17 - 1 flags: 16 KB)."""
    return np.packbits(np.asarray(flips, bool))


def unpack_orientation(packed: np.ndarray, bits: int) -> NDArray[np.bool_]:
    return np.unpackbits(np.asarray(packed, np.uint8), count=2**bits - 1).astype(bool)
