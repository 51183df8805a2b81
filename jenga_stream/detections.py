"""Detections: the output of stage 1, a struct of arrays (boxes in full-image pixels)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class Detections:
    """``xyxy`` (N, 4) float pixel coordinates, OpenCV convention: a box covering pixels
    x0..x1-1 has x0 = left edge of pixel x0 (= x0 - 0.5 in pixel-centre coordinates is
    NOT used here: boxes are in the COCO convention, [x0, x1) in pixel units); ``scores`` (N,)."""

    xyxy: NDArray[np.float32]
    scores: NDArray[np.float32]

    def __post_init__(self) -> None:
        if self.xyxy.ndim != 2 or self.xyxy.shape[1] != 4 or self.scores.shape != (len(self.xyxy),):
            raise ValueError(f"Detections: xyxy {self.xyxy.shape} and scores {self.scores.shape}")

    def __len__(self) -> int:
        return len(self.scores)

    def __getitem__(self, index: NDArray[np.bool_] | NDArray[np.int64] | slice) -> Detections:
        return Detections(self.xyxy[index], self.scores[index])

    @staticmethod
    def empty() -> Detections:
        return Detections(np.zeros((0, 4), np.float32), np.zeros(0, np.float32))

    @property
    def xywh(self) -> NDArray[np.float32]:
        out = self.xyxy.copy()
        out[:, 2:] -= out[:, :2]
        return out
