"""A source's input side (image + IMU + calibration) to MCAP, in ROS 2 or Foxglove form.

``fmt="ros2"`` writes what rosbag2 would record from realsense-ros (cdr, topic names in
:mod:`jenga_stream.streaming.topics`): header stamps are capture times, and each message
is logged a transport delay later (image 30 ms, IMU 2 ms), so an IMU sample stamped after
an image is often logged before it — as on the real camera; readers must order by stamp.
``fmt="foxglove"`` writes foxglove-sdk protobuf images and calibration and a JSON ``/imu``
channel (always united). Both add ``/jenga/calibration`` once and ``/jenga/ground_truth``
per frame that has truth. Messages go to the file in log-time order, as a recorder would.
"""

from __future__ import annotations

import heapq
import itertools
import json
import math
from collections.abc import Callable, Mapping
from functools import partial
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO, Literal, Protocol

import cv2
import foxglove
import numpy as np
from foxglove.channels import CameraCalibrationChannel, CompressedImageChannel, RawImageChannel
from foxglove.mcap import MCAPCompression, MCAPWriteOptions
from foxglove.messages import CameraCalibration, CompressedImage, RawImage, Timestamp
from mcap.records import Schema
from mcap.writer import CompressionType
from mcap_ros2.writer import Writer as Ros2Writer
from numpy.typing import NDArray

from jenga_stream.streaming import topics as tp
from jenga_stream.streaming.frames import CameraFrame, FrameTruth
from recorders import ros2_msgs as rm

Format = Literal["ros2", "foxglove"]
Compression = Literal["zstd", "lz4", "none"]  # of MCAP chunks (lz4: cheaper for raw images)
F64 = NDArray[np.float64]


def calibration_payload(cam_from_imu: F64, object_source: Mapping[str, object]) -> dict[str, Any]:
    """The ``/jenga/calibration`` message (see :data:`topics.CALIBRATION_JSON_SCHEMA`)."""
    m = np.asarray(cam_from_imu, dtype=np.float64).reshape(4, 4)
    return {"cam_from_imu": m.ravel().tolist(), "object": dict(object_source)}


def truth_payload(t_ns: int, truth: FrameTruth) -> dict[str, Any]:
    """The ``/jenga/ground_truth`` message of the image stamped ``t_ns``."""
    return {
        "t_ns": int(t_ns),
        "cam_from_obj": [
            m.ravel().tolist() for m in np.asarray(truth.cam_from_obj).reshape(-1, 4, 4)
        ],
        "graspable": [bool(g) for g in truth.graspable],
        "visib_fract": [float(v) for v in truth.visib_fract],
        "up_cam": [float(u) for u in truth.up_cam],
    }


def _json_list(v: NDArray[np.float64]) -> list[float | None]:
    return [float(x) if math.isfinite(x) else None for x in v]  # strict JSON has no NaN


class _Backend(Protocol):
    def image(self, t_ns: int, log_ns: int, rgb: NDArray[np.uint8], jpeg: bytes | None) -> None: ...
    def camera_info(self, t_ns: int, log_ns: int, k: F64, width: int, height: int) -> None: ...
    def imu(self, t_ns: int, log_ns: int, acc: F64, gyro: F64) -> None: ...
    def static_tf(self, t_ns: int, log_ns: int, cam_from_imu: F64) -> None: ...
    def json(self, topic: str, log_ns: int, payload: dict[str, Any]) -> None: ...
    def close(self) -> None: ...


class _Ros2(_Backend):
    """cdr through mcap_ros2's writer; the /jenga JSON travels in std_msgs/String."""

    def __init__(
        self,
        path: Path,
        *,
        overwrite: bool,
        chunk_size: int,
        compression: Compression,
        united_imu: bool,
    ):
        self._file: BinaryIO = open(path, "wb" if overwrite else "xb")  # noqa: SIM115
        kind = {
            "zstd": CompressionType.ZSTD,
            "lz4": CompressionType.LZ4,
            "none": CompressionType.NONE,
        }
        self._writer = Ros2Writer(self._file, chunk_size=chunk_size, compression=kind[compression])
        self._schemas: dict[str, Schema] = {}
        self._united = united_imu

    def _write(self, topic: str, datatype: str, msg: rm.Msg, log_ns: int) -> None:
        if datatype not in self._schemas:
            self._schemas[datatype] = self._writer.register_msgdef(datatype, rm.msgdef(datatype))
        self._writer.write_message(topic, self._schemas[datatype], msg, log_time=log_ns)

    def image(self, t_ns: int, log_ns: int, rgb: NDArray[np.uint8], jpeg: bytes | None) -> None:
        if jpeg is None:
            self._write(tp.RS_COLOR_IMAGE, rm.IMAGE, rm.image(t_ns, tp.RS_COLOR_FRAME, rgb), log_ns)
        else:
            msg = rm.compressed_image(t_ns, tp.RS_COLOR_FRAME, jpeg, "jpeg")
            self._write(tp.RS_COLOR_COMPRESSED, rm.COMPRESSED_IMAGE, msg, log_ns)

    def camera_info(self, t_ns: int, log_ns: int, k: F64, width: int, height: int) -> None:
        msg = rm.camera_info(t_ns, tp.RS_COLOR_FRAME, k, width=width, height=height)
        self._write(tp.RS_COLOR_INFO, rm.CAMERA_INFO, msg, log_ns)

    def imu(self, t_ns: int, log_ns: int, acc: F64, gyro: F64) -> None:
        if self._united:
            self._write(
                tp.RS_IMU, rm.IMU, rm.imu(t_ns, tp.RS_IMU_FRAME, acc=acc, gyro=gyro), log_ns
            )
            return
        # realsense-ros publishes each sensor on its own; a missing axis is no message
        if np.isfinite(gyro).all():
            msg = rm.imu(t_ns, tp.RS_GYRO_FRAME, acc=None, gyro=gyro)
            self._write(tp.RS_GYRO, rm.IMU, msg, log_ns)
        if np.isfinite(acc).all():
            msg = rm.imu(t_ns, tp.RS_ACCEL_FRAME, acc=acc, gyro=None)
            self._write(tp.RS_ACCEL, rm.IMU, msg, log_ns)

    def static_tf(self, t_ns: int, log_ns: int, cam_from_imu: F64) -> None:
        children = [tp.RS_IMU_FRAME] if self._united else [tp.RS_ACCEL_FRAME, tp.RS_GYRO_FRAME]
        tfs = [rm.transform_stamped(t_ns, tp.RS_COLOR_FRAME, c, cam_from_imu) for c in children]
        self._write(tp.TF_STATIC, rm.TF_MESSAGE, rm.tf_message(tfs), log_ns)

    def json(self, topic: str, log_ns: int, payload: dict[str, Any]) -> None:
        self._write(topic, rm.STRING, rm.string(json.dumps(payload)), log_ns)

    def close(self) -> None:
        try:
            self._writer.finish()
        finally:
            self._file.close()


def _timestamp(t_ns: int) -> Timestamp:
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return Timestamp(sec, nsec)


class _Foxglove(_Backend):
    """foxglove-sdk protobuf channels in a private Context (one per file)."""

    def __init__(
        self,
        path: Path,
        *,
        overwrite: bool,
        chunk_size: int,
        compression: Compression,
        compressed: bool,
    ):
        self._ctx = foxglove.Context()
        kind = {"zstd": MCAPCompression.Zstd, "lz4": MCAPCompression.Lz4, "none": None}
        self._mcap = foxglove.open_mcap(
            path,
            allow_overwrite=overwrite,
            context=self._ctx,
            writer_options=MCAPWriteOptions(chunk_size=chunk_size, compression=kind[compression]),
        )
        self._jpeg = CompressedImageChannel(tp.FG_IMAGE, context=self._ctx) if compressed else None
        self._raw = None if compressed else RawImageChannel(tp.FG_IMAGE, context=self._ctx)
        self._calib = CameraCalibrationChannel(tp.FG_CALIBRATION, context=self._ctx)
        self._imu = foxglove.Channel(tp.FG_IMU, schema=tp.IMU_JSON_SCHEMA, context=self._ctx)
        self._json: dict[str, foxglove.Channel] = {}

    def image(self, t_ns: int, log_ns: int, rgb: NDArray[np.uint8], jpeg: bytes | None) -> None:
        stamp, frame = _timestamp(t_ns), tp.RS_COLOR_FRAME
        if self._jpeg is not None and jpeg is not None:
            msg = CompressedImage(timestamp=stamp, frame_id=frame, data=jpeg, format="jpeg")
            self._jpeg.log(msg, log_time=log_ns)
        elif self._raw is not None:
            h, w = rgb.shape[:2]
            raw = RawImage(
                timestamp=stamp,
                frame_id=frame,
                width=w,
                height=h,
                encoding="rgb8",
                step=3 * w,
                data=np.ascontiguousarray(rgb).tobytes(),
            )
            self._raw.log(raw, log_time=log_ns)

    def camera_info(self, t_ns: int, log_ns: int, k: F64, width: int, height: int) -> None:
        p = np.hstack([k, np.zeros((3, 1))])
        msg = CameraCalibration(
            timestamp=_timestamp(t_ns),
            frame_id=tp.RS_COLOR_FRAME,
            width=width,
            height=height,
            distortion_model="plumb_bob",
            D=[0.0] * 5,
            K=k.ravel().tolist(),
            R=np.eye(3).ravel().tolist(),
            P=p.ravel().tolist(),
        )
        self._calib.log(msg, log_time=log_ns)

    def imu(self, t_ns: int, log_ns: int, acc: F64, gyro: F64) -> None:
        msg = {
            "timestamp_ns": int(t_ns),
            "linear_acceleration": _json_list(acc),
            "angular_velocity": _json_list(gyro),
        }
        self._imu.log(msg, log_time=log_ns)

    def static_tf(self, t_ns: int, log_ns: int, cam_from_imu: F64) -> None:
        pass  # the extrinsic travels in /jenga/calibration only

    def json(self, topic: str, log_ns: int, payload: dict[str, Any]) -> None:
        if topic not in self._json:
            schema = {
                tp.JENGA_CALIBRATION: tp.CALIBRATION_JSON_SCHEMA,
                tp.JENGA_GROUND_TRUTH: tp.GROUND_TRUTH_JSON_SCHEMA,
            }[topic]
            self._json[topic] = foxglove.Channel(topic, schema=schema, context=self._ctx)
        self._json[topic].log(payload, log_time=log_ns)

    def close(self) -> None:
        self._mcap.close()


class InputRecorder:
    """Write :class:`CameraFrame`s (in capture order) to an MCAP file.

    Per frame: the image (JPEG, or raw rgb8 with ``compressed=False``), the camera
    calibration (same stamp), the frame's IMU samples, and its ground truth if any. Before
    the first frame: ``/jenga/calibration`` (``frame.cam_from_imu`` and ``object_source``,
    e.g. ``ObjectModel.source``) and, in ROS 2 form, ``/tf_static`` with the colour optical
    frame as parent of the IMU optical frame(s). The extrinsic is taken from the first frame.
    ``united_imu=False`` (ROS 2 only) splits the IMU into realsense-ros' accel and gyro topics.
    An existing file is refused unless ``overwrite=True``.
    """

    def __init__(
        self,
        path: str | Path,
        fmt: Format = "ros2",
        *,
        compressed: bool = True,
        united_imu: bool = True,
        chunk_size: int = 1 << 20,
        compression: Compression = "zstd",
        jpeg_quality: int = 90,
        overwrite: bool = False,
        object_source: Mapping[str, object] | None = None,
        image_delay_ns: int = 30_000_000,
        imu_delay_ns: int = 2_000_000,
    ) -> None:
        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise FileExistsError(f"{self.path} exists (pass overwrite=True to replace it)")
        if fmt not in ("ros2", "foxglove"):
            raise ValueError(f"fmt must be 'ros2' or 'foxglove', not {fmt!r}")
        if compression not in ("zstd", "lz4", "none"):
            raise ValueError(f"compression must be 'zstd', 'lz4' or 'none', not {compression!r}")
        if min(image_delay_ns, imu_delay_ns) < 0:
            raise ValueError("transport delays must be >= 0")
        self.fmt = fmt
        self._compressed = compressed
        self._quality = int(jpeg_quality)
        self._object = dict(object_source or {})
        self._delays = (int(image_delay_ns), int(imu_delay_ns))
        self._out: _Backend
        if fmt == "ros2":
            self._out = _Ros2(
                self.path,
                overwrite=overwrite,
                chunk_size=chunk_size,
                compression=compression,
                united_imu=united_imu,
            )
        else:
            self._out = _Foxglove(
                self.path,
                overwrite=overwrite,
                chunk_size=chunk_size,
                compression=compression,
                compressed=compressed,
            )
        # (log_ns, seq, write): held back until no later frame can log anything earlier
        self._pending: list[tuple[int, int, Callable[[], None]]] = []
        self._seq = itertools.count()
        self._last_t_ns: int | None = None
        self._closed = False
        self.frames_written = 0

    def _push(self, log_ns: int, write: Callable[[], None]) -> None:
        heapq.heappush(self._pending, (log_ns, next(self._seq), write))

    def _flush(self, up_to_ns: float) -> None:
        while self._pending and self._pending[0][0] <= up_to_ns:
            heapq.heappop(self._pending)[2]()

    def write(self, frame: CameraFrame) -> None:
        if self._closed:
            raise ValueError("InputRecorder is closed")
        if self._last_t_ns is not None and frame.t_ns <= self._last_t_ns:
            raise ValueError(
                f"frames must come in capture order: {frame.t_ns} after {self._last_t_ns}"
            )
        image_delay, imu_delay = self._delays
        t = int(frame.t_ns)
        if self._last_t_ns is None:
            t0 = min(t, int(frame.imu.t_ns[0])) if len(frame.imu) else t
            cam_from_imu = np.asarray(frame.cam_from_imu, dtype=np.float64)
            self._push(t0, partial(self._out.static_tf, t0, t0, cam_from_imu))
            payload = calibration_payload(cam_from_imu, self._object)
            self._push(t0, partial(self._out.json, tp.JENGA_CALIBRATION, t0, payload))
        for ts, acc, gyro in zip(frame.imu.t_ns, frame.imu.acc, frame.imu.gyro, strict=True):
            self._push(
                int(ts) + imu_delay, partial(self._out.imu, int(ts), int(ts) + imu_delay, acc, gyro)
            )
        rgb = np.ascontiguousarray(frame.rgb, dtype=np.uint8)
        log = t + image_delay
        h, w = rgb.shape[:2]
        k = np.asarray(frame.camera_matrix, dtype=np.float64)
        self._push(log, partial(self._out.camera_info, t, log, k, w, h))
        self._push(log, partial(self._out.image, t, log, rgb, self._encode(rgb)))
        if frame.truth is not None:
            self._push(
                log,
                partial(self._out.json, tp.JENGA_GROUND_TRUTH, log, truth_payload(t, frame.truth)),
            )
        self._last_t_ns = t
        self.frames_written += 1
        # later frames stamp after t, so they log after t + the smaller delay
        self._flush(t + min(self._delays))

    def _encode(self, rgb: NDArray[np.uint8]) -> bytes | None:
        if not self._compressed:
            return None
        ok, buf = cv2.imencode(".jpg", rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, self._quality])
        if not ok:
            raise ValueError("JPEG encoding failed")
        return bytes(buf)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self._flush(math.inf)
        finally:
            self._out.close()

    def __enter__(self) -> InputRecorder:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
