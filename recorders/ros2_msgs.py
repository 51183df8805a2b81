"""ROS 2 message definitions (realsense-ros layout) and builders for cdr writing.

An MCAP ``ros2msg`` schema is what rosbag2 stores: the type's ``.msg`` body, then for
every nested type a line of 80 ``=``, ``MSG: pkg/Type`` and that type's body. The
bodies below carry the fields only (rosbag2 also copies the comments; decoders ignore
them). Messages are built as plain dicts, which ``mcap_ros2.writer.Writer`` encodes.

Conventions: stamps are int nanoseconds in, ``builtin_interfaces/Time`` (sec, nanosec)
out; quaternions at this interface are ROS order (x, y, z, w); a ``TransformStamped``
with parent ``header.frame_id`` and ``child_frame_id`` holds ``parent_from_child``.
"""

from __future__ import annotations

import re
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation

Msg = dict[str, Any]

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
IMU = "sensor_msgs/msg/Imu"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
STRING = "std_msgs/msg/String"

#: Field-only bodies, keyed "pkg/Type" (the form used after ``MSG:``).
_BODIES: dict[str, str] = {
    "builtin_interfaces/Time": "int32 sec\nuint32 nanosec\n",
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id\n",
    "std_msgs/String": "string data\n",
    "geometry_msgs/Vector3": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/Quaternion": "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
    "geometry_msgs/Transform": "Vector3 translation\nQuaternion rotation\n",
    "geometry_msgs/TransformStamped": (
        "std_msgs/Header header\nstring child_frame_id\nTransform transform\n"
    ),
    "tf2_msgs/TFMessage": "geometry_msgs/TransformStamped[] transforms\n",
    "sensor_msgs/Image": (
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n"
        "uint8 is_bigendian\nuint32 step\nuint8[] data\n"
    ),
    "sensor_msgs/CompressedImage": "std_msgs/Header header\nstring format\nuint8[] data\n",
    "sensor_msgs/RegionOfInterest": (
        "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify\n"
    ),
    "sensor_msgs/CameraInfo": (
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\n"
        "float64[] d\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\n"
        "uint32 binning_x\nuint32 binning_y\nRegionOfInterest roi\n"
    ),
    "sensor_msgs/Imu": (
        "std_msgs/Header header\n"
        "geometry_msgs/Quaternion orientation\nfloat64[9] orientation_covariance\n"
        "geometry_msgs/Vector3 angular_velocity\nfloat64[9] angular_velocity_covariance\n"
        "geometry_msgs/Vector3 linear_acceleration\nfloat64[9] linear_acceleration_covariance\n"
    ),
}

_INTS = [f"{u}int{n}" for u in ("", "u") for n in (8, 16, 32, 64)]
_PRIMITIVES = frozenset(["bool", "byte", "char", "float32", "float64", "string", "wstring", *_INTS])
_SEPARATOR = "=" * 80


def _short(datatype: str) -> str:
    """``sensor_msgs/msg/Image`` -> ``sensor_msgs/Image``."""
    return datatype.replace("/msg/", "/")


def _nested(short: str) -> list[str]:
    """Complex field types of one body, as "pkg/Type" (a bare name is the same package)."""
    pkg = short.split("/")[0]
    out = []
    for line in _BODIES[short].splitlines():
        ftype = re.sub(r"\[.*\]$", "", line.split()[0])
        if ftype in _PRIMITIVES:
            continue
        out.append(ftype if "/" in ftype else f"{pkg}/{ftype}")
    return out


def msgdef(datatype: str) -> str:
    """The concatenated definition rosbag2 stores for ``datatype`` ("pkg/msg/Type")."""
    root = _short(datatype)
    if root not in _BODIES:
        raise KeyError(f"no message definition for {datatype!r}")
    order: list[str] = []
    stack = list(reversed(_nested(root)))
    while stack:  # depth first, each nested type once
        t = stack.pop()
        if t in order or t == root:
            continue
        order.append(t)
        stack.extend(reversed(_nested(t)))
    parts = [_BODIES[root]] + [f"{_SEPARATOR}\nMSG: {t}\n{_BODIES[t]}" for t in order]
    return "".join(parts)


DATATYPES = (IMAGE, COMPRESSED_IMAGE, CAMERA_INFO, IMU, TF_MESSAGE, STRING)


def stamp(t_ns: int) -> Msg:
    """Int nanoseconds -> builtin_interfaces/Time (nanosec always in [0, 1e9))."""
    sec, nanosec = divmod(int(t_ns), 1_000_000_000)
    return {"sec": sec, "nanosec": nanosec}


def stamp_ns(time: Any) -> int:
    """builtin_interfaces/Time (decoded object or dict) -> int nanoseconds."""
    if isinstance(time, dict):
        return int(time["sec"]) * 1_000_000_000 + int(time["nanosec"])
    return int(time.sec) * 1_000_000_000 + int(time.nanosec)


def header(t_ns: int, frame_id: str) -> Msg:
    return {"stamp": stamp(t_ns), "frame_id": frame_id}


def image(t_ns: int, frame_id: str, rgb: ArrayLike) -> Msg:
    """sensor_msgs/Image, encoding rgb8, rows unpadded."""
    a = np.ascontiguousarray(rgb, dtype=np.uint8)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"expected (H, W, 3) uint8, got {a.shape}")
    h, w = a.shape[:2]
    return {
        "header": header(t_ns, frame_id),
        "height": h,
        "width": w,
        "encoding": "rgb8",
        "is_bigendian": 0,
        "step": 3 * w,
        "data": a.tobytes(),
    }


def compressed_image(t_ns: int, frame_id: str, data: bytes, fmt: str = "jpeg") -> Msg:
    return {"header": header(t_ns, frame_id), "format": fmt, "data": bytes(data)}


def camera_info(
    t_ns: int, frame_id: str, camera_matrix: ArrayLike, *, width: int, height: int
) -> Msg:
    """sensor_msgs/CameraInfo of an undistorted pinhole camera: plumb_bob with D all
    zeros, R identity, P = [K | 0]; ``k`` is K row-major."""
    k = np.asarray(camera_matrix, dtype=np.float64).reshape(3, 3)
    p = np.hstack([k, np.zeros((3, 1))])
    return {
        "header": header(t_ns, frame_id),
        "height": int(height),
        "width": int(width),
        "distortion_model": "plumb_bob",
        "d": [0.0] * 5,
        "k": k.ravel().tolist(),
        "r": np.eye(3).ravel().tolist(),
        "p": p.ravel().tolist(),
        "binning_x": 0,
        "binning_y": 0,
        "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False},
    }


def _vector3(v: ArrayLike | None) -> Msg:
    x, y, z = (0.0, 0.0, 0.0) if v is None else (float(c) for c in np.asarray(v).ravel())
    return {"x": x, "y": y, "z": z}


def imu(t_ns: int, frame_id: str, *, acc: ArrayLike | None, gyro: ArrayLike | None) -> Msg:
    """sensor_msgs/Imu as realsense-ros publishes it: orientation all zeros (not a
    quaternion) with covariance[0] = -1 ("no estimate", REP 145); a field the message
    does not carry (accel-only or gyro-only topics) is zeros with covariance[0] = -1."""
    unknown = [-1.0] + [0.0] * 8
    known = [0.0] * 9
    return {
        "header": header(t_ns, frame_id),
        "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 0.0},
        "orientation_covariance": unknown,
        "angular_velocity": _vector3(gyro),
        "angular_velocity_covariance": unknown if gyro is None else known,
        "linear_acceleration": _vector3(acc),
        "linear_acceleration_covariance": unknown if acc is None else known,
    }


def transform_stamped(t_ns: int, parent: str, child: str, parent_from_child: ArrayLike) -> Msg:
    """geometry_msgs/TransformStamped holding ``parent_from_child`` (4x4); rotation xyzw."""
    m = np.asarray(parent_from_child, dtype=np.float64).reshape(4, 4)
    x, y, z, w = Rotation.from_matrix(m[:3, :3]).as_quat()  # scipy: scalar last = xyzw
    return {
        "header": header(t_ns, parent),
        "child_frame_id": child,
        "transform": {
            "translation": _vector3(m[:3, 3]),
            "rotation": {"x": float(x), "y": float(y), "z": float(z), "w": float(w)},
        },
    }


def tf_message(transforms: list[Msg]) -> Msg:
    return {"transforms": transforms}


def string(data: str) -> Msg:
    return {"data": data}
