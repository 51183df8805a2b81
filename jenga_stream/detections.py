"""Detections: the output of stage 1, a struct of arrays (boxes in full-image pixels)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class Detections:
    """Boxes and confidences of one frame (in no particular order).

    Convention: ``xyxy`` (N, 4) in continuous image coordinates, where pixel k
    spans [k, k + 1) (COCO boxes: a box over pixel columns a..b has x0 = a,
    x1 = b + 1). Subtract 0.5 for OpenCV pixel-centre coordinates.
    ``scores`` (N,) in [0, 1].
    """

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
