"""A frame's predicted visible masks, each kept as the crop of its RoI's window.

The pose network predicts a mask on its RoI's n x n grid; pasted into the image it is
all False outside the RoI's window (``RoI.window``). So a mask is stored as that
window and the crop inside it, made once by the pose stage: a frame's 20-40 masks are
a few hundred kB of crops instead of an (N, H, W) stack of ~10 MB that every reader
would have to walk (areas, disagreement, the sinks' images) and a sink process would
have to be sent. :meth:`RoiMasks.full` gives a full-image mask where one is needed.

Windows are (x0, y0, x1, y1) image pixels with exclusive ends, clipped to the image;
an RoI wholly outside the image has an empty window (x1 <= x0 or y1 <= y0) and a crop
of shape (0, 0).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import SupportsIndex

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]
Window = tuple[int, int, int, int]


@dataclass(frozen=True)
class RoiMasks:
    size: tuple[int, int]  # (width, height) of the image
    windows: tuple[Window, ...]  # one per mask
    crops: tuple[NDArray[np.bool_], ...]  # (y1 - y0, x1 - x0) each, (0, 0) when empty

    def __post_init__(self) -> None:
        if len(self.windows) != len(self.crops):
            raise ValueError(f"RoiMasks: {len(self.windows)} windows, {len(self.crops)} crops")
        for i, ((xa, ya, xb, yb), c) in enumerate(zip(self.windows, self.crops, strict=True)):
            want = (max(yb - ya, 0), max(xb - xa, 0)) if xa < xb and ya < yb else (0, 0)
            if c.shape != want or c.dtype != np.bool_:
                raise ValueError(
                    f"RoiMasks: mask {i} has a {c.dtype} crop of {c.shape} for window "
                    f"{(xa, ya, xb, yb)} (wants bool {want})"
                )

    @staticmethod
    def empty(size: tuple[int, int]) -> RoiMasks:
        return RoiMasks(size, (), ())

    @staticmethod
    def from_full(masks: NDArray[np.bool_], windows: Sequence[Window] | None = None) -> RoiMasks:
        """From an (N, H, W) stack; ``windows``: where each mask may be True (default:
        the whole image). What lies outside a given window is dropped."""
        n, h, w = masks.shape
        wins = [(0, 0, w, h)] * n if windows is None else [clip(win, w, h) for win in windows]
        crops = tuple(
            np.ascontiguousarray(m[ya:yb, xa:xb], dtype=bool)
            if xa < xb and ya < yb
            else np.zeros((0, 0), bool)
            for m, (xa, ya, xb, yb) in zip(masks, wins, strict=True)
        )
        return RoiMasks((w, h), tuple(wins), crops)

    def __len__(self) -> int:
        return len(self.windows)

    @property
    def shape(self) -> tuple[int, int, int]:
        """(N, H, W): the shape of :meth:`stack`."""
        return (len(self), self.size[1], self.size[0])

    def areas(self) -> F64:
        """(N,) pixels of each mask."""
        return np.array([np.count_nonzero(c) for c in self.crops], dtype=np.float64)

    def full(self, i: SupportsIndex) -> NDArray[np.bool_]:
        """Mask ``i`` as an (H, W) image."""
        w, h = self.size
        out = np.zeros((h, w), bool)
        xa, ya, xb, yb = self.windows[i]
        if self.crops[i].size:
            out[ya:yb, xa:xb] = self.crops[i]
        return out

    def stack(self) -> NDArray[np.bool_]:
        """Every mask as an (N, H, W) stack (a reader that wants the whole image)."""
        w, h = self.size
        out = np.zeros((len(self), h, w), bool)
        for i, ((xa, ya, xb, yb), c) in enumerate(zip(self.windows, self.crops, strict=True)):
            if c.size:
                out[i, ya:yb, xa:xb] = c
        return out

    def in_window(self, i: SupportsIndex, window: Window) -> NDArray[np.bool_]:
        """Mask ``i`` over another window of the image (y1 - y0, x1 - x0); the same as
        ``self.full(i)[y0:y1, x0:x1]`` without building the full image."""
        xa, ya, xb, yb = window
        out = np.zeros((max(yb - ya, 0), max(xb - xa, 0)), bool)
        ma, na, mb, nb = self.windows[i]
        x0, y0, x1, y1 = max(xa, ma), max(ya, na), min(xb, mb), min(yb, nb)
        if x0 < x1 and y0 < y1 and self.crops[i].size:
            out[y0 - ya : y1 - ya, x0 - xa : x1 - xa] = self.crops[i][
                y0 - na : y1 - na, x0 - ma : x1 - ma
            ]
        return out


def clip(window: Window, width: int, height: int) -> Window:
    """A window clipped to a width x height image."""
    xa, ya, xb, yb = (int(v) for v in window)
    return max(xa, 0), max(ya, 0), min(xb, width), min(yb, height)
