"""Stage 2's output for a frame's boxes (:class:`Poses`), apart from the estimator so
that readers of results need not import torch."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from jenga_stream.pose.decoding import RoI
from jenga_stream.pose.masks import RoiMasks


@dataclass(frozen=True)
class Poses:
    """Stage-2 output for N boxes (struct of arrays)."""

    cam_from_obj: NDArray[np.float64]  # (N, 4, 4) metres
    ok: NDArray[np.bool_]  # (N,) PnP succeeded
    n_inliers: NDArray[np.int64]  # (N,)
    confidence: NDArray[np.float64]  # (N,) inlier ratio
    masks: RoiMasks  # (N) visible masks, each in its RoI's window
    codes: NDArray[np.int32]  # (N, n, n) code image, -1 outside the predicted mask
    rois: tuple[RoI, ...]
    timings_ms: dict[str, float]

    def __len__(self) -> int:
        return len(self.ok)
