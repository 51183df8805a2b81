"""What a source yields: one camera frame with the IMU samples since the previous one.

Conventions: time in int nanoseconds (capture time, i.e. header stamp);
``acc`` is specific force in m/s^2 (+g UP at rest), ``gyro`` rad/s, both in
the IMU frame; ``cam_from_imu`` maps IMU-frame vectors into the colour
camera's optical frame (OpenCV: x right, y down, z forward).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]


@dataclass(frozen=True)
class ImuSamples:
    """IMU samples in time order (struct of arrays). A missing axis is NaN."""

    t_ns: I64  # (n,)
    acc: F64  # (n, 3) m/s^2, specific force, IMU frame
    gyro: F64  # (n, 3) rad/s, IMU frame

    def __post_init__(self) -> None:
        n = len(self.t_ns)
        if self.acc.shape != (n, 3) or self.gyro.shape != (n, 3):
            raise ValueError(
                f"ImuSamples: t {self.t_ns.shape}, acc {self.acc.shape}, gyro {self.gyro.shape}"
            )

    def __len__(self) -> int:
        return len(self.t_ns)

    @staticmethod
    def empty() -> ImuSamples:
        return ImuSamples(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3)))

    @staticmethod
    def concat(parts: list[ImuSamples]) -> ImuSamples:
        parts = [p for p in parts if len(p)]
        if not parts:
            return ImuSamples.empty()
        return ImuSamples(
            np.concatenate([p.t_ns for p in parts]),
            np.concatenate([p.acc for p in parts]),
            np.concatenate([p.gyro for p in parts]),
        )


@dataclass(frozen=True)
class FrameTruth:
    """Ground truth when the source has it (synthetic source, our recordings)."""

    cam_from_obj: F64  # (N, 4, 4) metres, every brick of the scene
    graspable: NDArray[np.bool_]  # (N,) the paper's rule (SPEC section 5)
    visib_fract: F64  # (N,) visible fraction in this image (BOP definition)
    up_cam: F64  # (3,) true up-vector in the camera frame


@dataclass(frozen=True)
class CameraFrame:
    index: int  # position in the source's stream (0, 1, ...), counting dropped frames
    t_ns: int  # capture time (header stamp)
    rgb: NDArray[np.uint8]  # (H, W, 3)
    camera_matrix: F64  # (3, 3)
    cam_from_imu: F64  # (4, 4)
    imu: ImuSamples  # samples with previous frame's t_ns < t <= t_ns
    truth: FrameTruth | None = None
    #: Anything the source wants to say about this frame (e.g. "camera_info missing: last K used").
    notes: tuple[str, ...] = field(default_factory=tuple)
    #: The frame's JPEG as recorded, when the source had one and it decoded to ``rgb``:
    #: sinks log these bytes instead of encoding the image again.
    jpeg: bytes | None = field(default=None, repr=False)

    @property
    def size(self) -> tuple[int, int]:
        return (self.rgb.shape[1], self.rgb.shape[0])
