"""The gravity estimate handed to the pipeline (the filter that makes it: issue 7).

``up_cam`` is the unit up-vector in the camera frame (specific force
direction, SPEC section 2). ``valid=False`` means the estimate must not be
trusted (no IMU, motion, saturation, ...); the height-based filters then
report themselves unavailable instead of guessing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class GravityEstimate:
    up_cam: NDArray[np.float64]  # (3,) unit, camera frame
    valid: bool = True
    sigma_rad: float = 0.0  # 1-sigma angular uncertainty of up_cam
    reason: str = ""  # why it is invalid, when it is

    @staticmethod
    def from_up(up_cam: np.ndarray, *, sigma_rad: float = 0.0) -> GravityEstimate:
        up = np.asarray(up_cam, dtype=np.float64).reshape(3)
        norm = float(np.linalg.norm(up))
        if not np.isfinite(norm) or norm < 1e-9:
            return GravityEstimate(np.full(3, np.nan), False, np.inf, "up-vector has no direction")
        return GravityEstimate(up / norm, True, sigma_rad)

    @property
    def usable_up(self) -> NDArray[np.float64] | None:
        """The up-vector when it can be trusted, else None."""
        return self.up_cam if self.valid and bool(np.all(np.isfinite(self.up_cam))) else None
