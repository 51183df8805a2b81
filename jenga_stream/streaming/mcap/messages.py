"""Schema adapters: the fields the source reads from ROS 2 (cdr), Foxglove (protobuf) and
our JSON messages, whatever the schema names them."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from jenga_stream.streaming import images
from jenga_stream.streaming.frames import F64, FrameTruth


class UnknownSchema(ValueError):
    """A channel whose schema is missing or has no decoder."""


def field(msg: Any, *names: str) -> Any:
    for n in names:
        v = msg.get(n) if isinstance(msg, dict) else getattr(msg, n, None)
        if v is not None:
            return v
    return None


def header_stamp_ns(msg: Any) -> int:
    """Header stamp (ROS), ``timestamp`` (Foxglove, sec/nsec or seconds/nanos), or our JSON's
    ``timestamp_ns``/``t_ns``; 0 when the message has none."""
    if isinstance(msg, dict):
        v = field(msg, "timestamp_ns", "t_ns") or 0
        return int(v) if isinstance(v, int) and v > 0 else 0
    h = getattr(msg, "header", None)
    ts = getattr(h, "stamp", None) if h is not None else getattr(msg, "timestamp", None)
    if ts is None:
        return 0
    sec = field(ts, "sec", "seconds") or 0
    nsec = field(ts, "nanosec", "nsec", "nanos") or 0
    return max(int(sec) * 1_000_000_000 + int(nsec), 0)


def vector3(v: Any, covariance: Any = None) -> F64:
    """geometry_msgs/Vector3 or a JSON list -> (3,); NaN when unknown (REP 145: cov[0] = -1)."""
    if covariance is not None and len(covariance) and covariance[0] == -1:
        return np.full(3, np.nan)
    if v is None:
        return np.full(3, np.nan)
    xs = v if isinstance(v, list) else [v.x, v.y, v.z]
    if len(xs) != 3:
        raise ValueError(f"a 3-vector has {len(xs)} values")
    return np.array([np.nan if x is None else float(x) for x in xs], dtype=np.float64)


def imu_value(msg: Any) -> tuple[F64, F64]:
    if isinstance(msg, dict):
        return vector3(msg.get("linear_acceleration")), vector3(msg.get("angular_velocity"))
    acc = vector3(msg.linear_acceleration, msg.linear_acceleration_covariance)
    gyro = vector3(msg.angular_velocity, msg.angular_velocity_covariance)
    return acc, gyro


def frame_truth(d: Mapping[str, Any]) -> FrameTruth:
    n = len(d["cam_from_obj"])
    return FrameTruth(
        cam_from_obj=np.asarray(d["cam_from_obj"], dtype=np.float64).reshape(n, 4, 4),
        graspable=np.asarray(d["graspable"], dtype=bool).reshape(n),
        visib_fract=np.asarray(d["visib_fract"], dtype=np.float64).reshape(n),
        up_cam=np.asarray(d["up_cam"], dtype=np.float64).reshape(3),
    )


def decode_image(
    role_kind: str | None, msg: Any, max_pixels: int = images.MAX_PIXELS
) -> tuple[NDArray[np.uint8] | None, str]:
    """Decoded image -> (H, W, 3) RGB, or (None, skip reason); sizes capped first."""
    if role_kind == "image_compressed":
        return images.decode_compressed(msg.data, str(msg.format), max_pixels=max_pixels)
    return images.decode_raw(
        msg.data,
        str(msg.encoding),
        int(msg.width),
        int(msg.height),
        int(msg.step),
        big_endian=bool(getattr(msg, "is_bigendian", 0)),
        max_pixels=max_pixels,
    )


def header_frame_id(msg: Any) -> str:
    h = getattr(msg, "header", None)
    return str(field(h if h is not None else msg, "frame_id") or "")


def camera_matrix_of(msg: Any) -> tuple[F64, tuple[int, int]] | None:
    """(K, (width, height)) of a CameraInfo / CameraCalibration, None when unusable."""
    k = np.asarray(field(msg, "k", "K"), dtype=np.float64).reshape(-1)
    size = (int(field(msg, "width") or 0), int(field(msg, "height") or 0))
    if k.size != 9 or not np.isfinite(k).all() or k[0] <= 0 or k[4] <= 0:
        return None
    w, h = size
    if (w and not 0 < k[2] < w) or (h and not 0 < k[5] < h):
        return None  # the principal point outside the image it describes
    return k.reshape(3, 3), size


def scaled_k(k: F64, info: tuple[int, int], image: tuple[int, int]) -> F64 | None:
    """K of a camera_info of size ``info`` for an image of size ``image`` (binned or
    resized, same aspect ratio); None when the aspect ratios differ by more than 1 %."""
    sx, sy = image[0] / info[0], image[1] / info[1]
    if abs(sx / sy - 1.0) > 0.01:
        return None
    out = k.copy()
    out[0, :] *= sx
    out[1, :] *= sy
    return out
