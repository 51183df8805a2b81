"""Topic layouts of the MCAP logs we read and write, and their detection.

Two layouts, both read and written by this project:

- ROS 2 (rosbag2, cdr), realsense-ros 4.x default names under ``/camera/camera``: colour
  image raw or ``.../compressed``, ``.../color/camera_info``, IMU on ``/camera/camera/imu``
  (only with ``unite_imu_method``) or ``accel/sample`` + ``gyro/sample``, ``/tf_static``.
- Foxglove (protobuf): ``/camera/image`` (foxglove.CompressedImage or foxglove.RawImage),
  ``/camera/calibration`` (foxglove.CameraCalibration), ``/imu`` a JSON channel
  (:data:`IMU_JSON_SCHEMA`).

Our own channels ride along in both: ``/jenga/calibration`` once and
``/jenga/ground_truth`` per image (JSON; in ROS 2 files the JSON text is carried in a
``std_msgs/msg/String``, because ``ros2 bag play`` refuses files that mix serialisation
formats). Matrices in them are 4x4 row-major, metres; times int nanoseconds.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, fields, replace
from typing import Any, Literal

# realsense-ros defaults (camera_namespace "camera", camera_name "camera")
RS_COLOR_IMAGE = "/camera/camera/color/image_raw"
RS_COLOR_COMPRESSED = "/camera/camera/color/image_raw/compressed"
RS_COLOR_INFO = "/camera/camera/color/camera_info"
RS_IMU = "/camera/camera/imu"
RS_ACCEL = "/camera/camera/accel/sample"
RS_GYRO = "/camera/camera/gyro/sample"
TF_STATIC = "/tf_static"
#: realsense-ros frame ids (the IMU ones are rotated into the depth optical frame)
RS_COLOR_FRAME = "camera_color_optical_frame"
RS_IMU_FRAME = "camera_imu_optical_frame"
RS_ACCEL_FRAME = "camera_accel_optical_frame"
RS_GYRO_FRAME = "camera_gyro_optical_frame"

# Foxglove layout written by this project
FG_IMAGE = "/camera/image"
FG_CALIBRATION = "/camera/calibration"
FG_IMU = "/imu"

JENGA_CALIBRATION = "/jenga/calibration"
JENGA_GROUND_TRUTH = "/jenga/ground_truth"

IMU_JSON_SCHEMA: dict[str, Any] = {
    "title": "jenga.ImuSample",
    "description": "One IMU sample: specific force m/s^2 and angular rate rad/s, IMU frame.",
    "type": "object",
    "properties": {
        "timestamp_ns": {"type": "integer", "description": "capture time, ns"},
        "linear_acceleration": {"type": "array", "items": {"type": "number"}},
        "angular_velocity": {"type": "array", "items": {"type": "number"}},
    },
    "required": ["timestamp_ns", "linear_acceleration", "angular_velocity"],
}
_MATRIX = {"type": "array", "items": {"type": "number"}, "minItems": 16, "maxItems": 16}
CALIBRATION_JSON_SCHEMA: dict[str, Any] = {
    "title": "jenga.Calibration",
    "type": "object",
    "properties": {
        "cam_from_imu": {**_MATRIX, "description": "4x4 row-major, metres"},
        "object": {"type": "object", "description": "ObjectModel.source"},
    },
    "required": ["cam_from_imu"],
}
GROUND_TRUTH_JSON_SCHEMA: dict[str, Any] = {
    "title": "jenga.GroundTruth",
    "type": "object",
    "properties": {
        "t_ns": {"type": "integer", "description": "stamp of the image it belongs to"},
        "cam_from_obj": {"type": "array", "items": _MATRIX, "description": "metres"},
        "graspable": {"type": "array", "items": {"type": "boolean"}},
        "visib_fract": {"type": "array", "items": {"type": "number"}},
        "up_cam": {"type": "array", "items": {"type": "number"}},
    },
    "required": ["t_ns", "cam_from_obj", "graspable", "visib_fract", "up_cam"],
}

Kind = Literal["image_raw", "image_compressed", "camera_info", "imu", "tf", "string", "json"]
#: schema name (``/msg/`` removed) -> what a channel carries
_KINDS: dict[str, Kind] = {
    "sensor_msgs/Image": "image_raw",
    "foxglove.RawImage": "image_raw",
    "foxglove_msgs/RawImage": "image_raw",
    "sensor_msgs/CompressedImage": "image_compressed",
    "foxglove.CompressedImage": "image_compressed",
    "foxglove_msgs/CompressedImage": "image_compressed",
    "sensor_msgs/CameraInfo": "camera_info",
    "foxglove.CameraCalibration": "camera_info",
    "foxglove_msgs/CameraCalibration": "camera_info",
    "sensor_msgs/Imu": "imu",
    str(IMU_JSON_SCHEMA["title"]): "imu",
    "tf2_msgs/TFMessage": "tf",
    "std_msgs/String": "string",
}


@dataclass(frozen=True)
class ChannelInfo:
    """What detection needs to know about one MCAP channel."""

    topic: str
    schema_name: str  # "" for a schemaless channel
    message_encoding: str  # "cdr", "protobuf", "json", ...

    @property
    def kind(self) -> Kind | None:
        if self.message_encoding == "json" and self.schema_name not in _KINDS:
            return "json"
        return _KINDS.get(self.schema_name.replace("/msg/", "/"))


@dataclass(frozen=True)
class TopicMap:
    """Which topic plays which role; ``None`` = absent. IMU is either ``imu`` (united) or
    ``accel`` and/or ``gyro`` (realsense-ros without ``unite_imu_method``)."""

    image: str | None = None
    camera_info: str | None = None
    imu: str | None = None
    accel: str | None = None
    gyro: str | None = None

    def topics(self) -> list[str]:
        return [t for t in (self.image, self.camera_info, self.imu, self.accel, self.gyro) if t]

    def __str__(self) -> str:
        return " ".join(f"{f.name}={getattr(self, f.name)}" for f in fields(self))


_ROLES = tuple(f.name for f in fields(TopicMap))
_NONE = ("", "none", "-")


def parse_topic_overrides(spec: str | Sequence[str]) -> dict[str, str | None]:
    """``"image=/x camera_info=/y imu=none"`` (spaces or commas; a list of such strings, as
    argparse gives for ``--topics a=b c=d``) -> ``{role: topic or None}``; ``none`` disables
    a role. Unknown roles and malformed items raise ``ValueError``."""
    items = [spec] if isinstance(spec, str) else list(spec)
    out: dict[str, str | None] = {}
    for item in (i for s in items for i in re.split(r"[\s,]+", s.strip()) if i):
        role, sep, topic = item.partition("=")
        if not sep or role not in _ROLES:
            raise ValueError(
                f"bad --topics item {item!r}: expected ROLE=TOPIC with ROLE one of "
                f"{', '.join(_ROLES)} (e.g. --topics image=/cam/image camera_info=/cam/info)"
            )
        out[role] = None if topic.lower() in _NONE else topic
    return out


def describe_channels(channels: Iterable[ChannelInfo]) -> str:
    rows = [
        f"  {c.topic}  [{c.schema_name or '(no schema)'}, {c.message_encoding}]"
        for c in sorted(channels, key=lambda c: c.topic)
    ]
    return "\n".join(rows) if rows else "  (no channels)"


def no_camera_error(channels: Sequence[ChannelInfo], why: str) -> ValueError:
    """The error for a file without a usable camera: why, its topics, how to map them."""
    return _no_camera(channels, why)


def _no_camera(channels: Sequence[ChannelInfo], why: str) -> ValueError:
    return ValueError(
        f"{why}. Topics in this file:\n{describe_channels(channels)}\n"
        "Map them explicitly, e.g. --topics image=/my/image camera_info=/my/camera_info "
        "imu=/my/imu (or accel=... gyro=...)."
    )


def _image_score(c: ChannelInfo) -> tuple[int, int, str]:
    # the colour stream first, depth/infrared last; raw before compressed (lossless,
    # and image_transport bags often hold both); then by name for determinism
    name = c.topic.lower()
    colour = 1 if "color" in name or "colour" in name or "rgb" in name else 0
    if "depth" in name or "infra" in name:
        colour = -1
    return (-colour, 0 if c.kind == "image_raw" else 1, c.topic)


def _shared_prefix(a: str, b: str) -> int:
    n = 0
    for x, y in zip(a.split("/"), b.split("/"), strict=False):
        if x != y:
            break
        n += 1
    return n


def _imu_part(topic: str) -> str:
    name = topic.lower()
    return "accel" if "accel" in name else "gyro" if "gyro" in name else "imu"


def detect_topics(channels: Sequence[ChannelInfo]) -> TopicMap:
    """Pick the roles by schema; among candidates the names decide: the colour stream (not
    depth/infra), raw before compressed, the camera_info sharing the image's namespace,
    a united IMU before accel + gyro."""
    images = sorted(
        (c for c in channels if c.kind in ("image_raw", "image_compressed")), key=_image_score
    )
    if not images:
        raise _no_camera(
            channels,
            "no camera image topic (sensor_msgs Image/CompressedImage "
            "or foxglove RawImage/CompressedImage)",
        )
    image = images[0].topic
    infos = [c.topic for c in channels if c.kind == "camera_info"]
    # the camera_info of the same camera: the longest shared namespace
    info = max(infos, key=lambda t: (_shared_prefix(t, image), t), default=None)
    imus = sorted(c.topic for c in channels if c.kind == "imu")
    parts = {p: [t for t in imus if _imu_part(t) == p] for p in ("imu", "accel", "gyro")}
    if parts["imu"]:
        return TopicMap(image, info, imu=parts["imu"][0])
    return TopicMap(
        image,
        info,
        accel=parts["accel"][0] if parts["accel"] else None,
        gyro=parts["gyro"][0] if parts["gyro"] else None,
    )


def resolve_topics(
    channels: Sequence[ChannelInfo],
    topics: TopicMap | None = None,
    overrides: dict[str, str | None] | None = None,
) -> TopicMap:
    """The roles to read: ``topics`` as given, else detected; then ``overrides`` (from
    :func:`parse_topic_overrides`) on top. Setting ``imu`` clears ``accel``/``gyro`` and
    the other way round. Every named topic must exist, and the image must be an image."""
    by_topic = {c.topic: c for c in channels}
    if topics is None:
        try:
            topics = detect_topics(channels)
        except ValueError:
            if not (overrides and overrides.get("image")):
                raise
            topics = TopicMap()
    if overrides:
        unknown = set(overrides) - set(_ROLES)
        if unknown:
            raise ValueError(f"unknown topic roles {sorted(unknown)}; roles: {', '.join(_ROLES)}")
        if overrides.get("imu"):
            topics = replace(topics, accel=None, gyro=None)
        if overrides.get("accel") or overrides.get("gyro"):
            topics = replace(topics, imu=None)
        topics = replace(topics, **overrides)
    for role in _ROLES:
        topic = getattr(topics, role)
        if topic is not None and topic not in by_topic:
            raise _no_camera(channels, f"{role} topic {topic!r} is not in this file")
    if topics.image is None:
        raise _no_camera(channels, "no image topic selected")
    allowed: dict[str, tuple[Kind, ...]] = {
        "image": ("image_raw", "image_compressed"),
        "camera_info": ("camera_info",),
        "imu": ("imu", "json"),
        "accel": ("imu", "json"),
        "gyro": ("imu", "json"),
    }
    for role, kinds in allowed.items():
        topic = getattr(topics, role)
        if topic is not None and by_topic[topic].kind not in kinds:
            schema = by_topic[topic].schema_name or "no schema"
            raise _no_camera(channels, f"topic {topic!r} ({schema}) cannot be the {role}")
    return topics
