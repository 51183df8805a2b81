"""The annotated output MCAP, in Foxglove schemas (protobuf), for review in Foxglove or Rerun.

Topics (frame ids: ``camera`` = colour optical frame, ``world`` = the 3D frame the Rerun
sink draws in too, recorders/world.py: z up along gravity, x along the bricks' rows,
origin at the median brick and the camera's height; quaternions x, y, z, w):

    /camera/image            foxglove.CompressedImage   the input frame (JPEG)
    /camera/calibration      foxglove.CameraCalibration K of the frame
    /pipeline/annotations    foxglove.ImageAnnotations  boxes coloured by fate + labels
    /pipeline/masks          foxglove.CompressedImage   visible masks coloured by fate (PNG)
    /pipeline/codes          foxglove.CompressedImage   mosaic of the surface-code images (PNG)
    /tf                      foxglove.FrameTransforms   world <- camera
    /pipeline/scene          foxglove.SceneUpdate       a cube per pose hypothesis, arrows at picks
    /pipeline/picks          foxglove.PosesInFrame      the picks, ranked, in the camera frame
    /pipeline/result         JSON                       the whole per-frame result
    /diagnostics             foxglove.Log               faults and notes
    metadata "jenga-stream"  configuration and weights versions

Chunks are LZ4-compressed (cheaper than zstd for a few % more bytes: the images are
already compressed) and closed at least every ``flush_s`` seconds of
wall time (and at ``chunk_size`` bytes) — by ``write`` when one is due, and by a
background thread when nothing has been written for that long (a stalled pipeline)
— so a writer killed mid-run leaves every chunk older than about ``flush_s``
recoverable (see docs/streaming.md).
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Mapping
from functools import cache
from pathlib import Path
from typing import Any

import cv2
import foxglove
import numpy as np
from foxglove.channels import (
    CameraCalibrationChannel,
    CompressedImageChannel,
    FrameTransformsChannel,
    ImageAnnotationsChannel,
    LogChannel,
    PosesInFrameChannel,
    SceneUpdateChannel,
)
from foxglove.mcap import MCAPCompression, MCAPWriteOptions
from foxglove.messages import (
    ArrowPrimitive,
    CameraCalibration,
    Color,
    CompressedImage,
    CubePrimitive,
    FrameTransform,
    FrameTransforms,
    ImageAnnotations,
    Log,
    LogLevel,
    Point2,
    PointsAnnotation,
    PointsAnnotationType,
    Pose,
    PosesInFrame,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    TextAnnotation,
    TextPrimitive,
    Timestamp,
    Vector3,
)

from jenga_stream.geometry import quat_xyzw, quats_xyzw
from jenga_stream.objects import NF_SIZE_M
from jenga_stream.results import FrameResult
from jenga_stream.streaming.record import FrameRecord
from recorders.renderings import pngs
from recorders.style import candidate_label, fate_colour, log_level, pick_label
from recorders.world import centred_box, world_frame

RESULT_SCHEMA = {
    "title": "jenga.FrameResult",
    "type": "object",
    "properties": {
        "t_ns": {"type": "integer"},
        "frame": {"type": "integer"},
        "detections": {"type": "array"},
        "picks": {"type": "array"},
        "gravity": {"type": "object"},
        "timings_ms": {"type": "object"},
    },
}


#: turns +x onto +z (about y by -90 degrees): an arrow posed with it points along object +z
_X_TO_Z = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])


#: recorders.style.LEVELS -> Foxglove's
_LOG_LEVELS = {
    "DEBUG": LogLevel.Debug,
    "INFO": LogLevel.Info,
    "WARN": LogLevel.Warning,
    "ERROR": LogLevel.Error,
    "CRITICAL": LogLevel.Fatal,
}


def _ts(t_ns: int) -> Any:
    return Timestamp(int(t_ns // 1_000_000_000), int(t_ns % 1_000_000_000))


@cache
def _colour(rgb: tuple[int, int, int], a: float = 1.0) -> Any:
    """One Color object per colour, shared by every message (the SDK copies it)."""
    return Color(r=rgb[0] / 255, g=rgb[1] / 255, b=rgb[2] / 255, a=a)


def _pose(t: np.ndarray, q: np.ndarray | None = None) -> Any:
    """A 4x4 transform as a Foxglove Pose; ``q``: its quaternion (xyzw) if already known."""
    q = quat_xyzw(t[:3, :3]) if q is None else q
    return Pose(
        position=Vector3(x=float(t[0, 3]), y=float(t[1, 3]), z=float(t[2, 3])),
        orientation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
    )


def _strict_json(value: Any) -> Any:
    """Non-finite floats -> None: strict JSON (Foxglove, browsers) has no NaN or Infinity."""
    if isinstance(value, float):
        return value if np.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _strict_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_strict_json(v) for v in value]
    return value


def result_record(record: FrameRecord) -> dict[str, Any]:
    """The per-frame result as plain JSON (metres, radians, ns; matrices row-major).
    A NaN may remain: :func:`result_json` makes it strict."""
    frame, result, gravity = record.frame, record.result, record.gravity
    rec: dict[str, Any] = {
        "t_ns": int(frame.t_ns),
        "frame": int(frame.index),
        "skipped": result is None,
    }
    rec["gravity"] = {
        "up_cam": [float(v) for v in gravity.up_cam],
        "valid": bool(gravity.valid),
        "sigma_deg": float(np.rad2deg(gravity.sigma_rad)),
        "reason": gravity.reason,
    }
    rec["timings_ms"] = {k: round(float(v), 3) for k, v in record.timings_ms.items()}
    if result is None:
        return rec
    sel, p = result.selection, result.poses
    # numpy rounds and converts whole arrays at once (per-value Python calls cost ms)
    boxes = np.round(result.detections.xyxy.astype(np.float64), 2).tolist()
    scores = np.round(result.detections.scores.astype(np.float64), 4).tolist()
    poses = np.round(p.cam_from_obj.reshape(len(result), 16), 6).tolist()
    confs = np.round(p.confidence.astype(np.float64), 4).tolist()
    tracks = [-1] * len(result) if result.track_ids is None else result.track_ids.tolist()
    twins = [-1] * len(result) if sel.duplicate_of is None else sel.duplicate_of.tolist()
    dets = []
    for i in range(len(result)):
        dets.append(
            {
                "box_xyxy": boxes[i],
                "score": scores[i],
                "pose_ok": bool(p.ok[i]),
                "cam_from_obj": poses[i],
                "pose_confidence": confs[i],
                "visib_ratio": None
                if not np.isfinite(result.visib_ratio[i])
                else round(float(result.visib_ratio[i]), 4),
                "height_m": None
                if not np.isfinite(sel.heights[i])
                else round(float(sel.heights[i]), 4),
                "reason": sel.reasons[i],
                "filters": {k: bool(v[i]) for k, v in sel.masks.items()},
                "track_id": tracks[i],
                # a duplicate_pose: the detection whose brick it shows again, else -1
                "duplicate_of": twins[i],
            }
        )
    rec["detections"] = dets
    rec["picks"] = [
        {
            "rank": pk.rank,
            "index": pk.index,
            "cam_from_obj": [round(float(v), 6) for v in pk.cam_from_obj.ravel()],
            "height_m": pk.height_m,
            "visib_ratio": pk.visib_ratio,
            "score": pk.score,
            "mode": pk.mode,
            "track_id": pk.track_id,
        }
        for pk in result.picks
    ]
    rec["mode"] = sel.mode
    # the visibility threshold the picks passed (below the config's: a fallback)
    rec["eps_vis_used"] = sel.eps_vis_used
    rec["unavailable"] = list(sel.unavailable)
    return rec


def result_json(record: FrameRecord) -> bytes:
    """:func:`result_record` as strict JSON (a NaN is ``null``): one ``dumps`` when
    there is no NaN (the usual frame), the NaN pass and a second one otherwise."""
    rec = result_record(record)
    try:
        return _dumps(rec)
    except ValueError:
        return _dumps(_strict_json(rec))


def _dumps(rec: dict[str, Any]) -> bytes:
    # compact, and no cycle check: the record is a tree built here
    return json.dumps(rec, allow_nan=False, check_circular=False, separators=(",", ":")).encode()


class McapSink:
    def __init__(
        self,
        path: Path,
        *,
        metadata: Mapping[str, str] | None = None,
        object_extents: tuple[float, float, float] = NF_SIZE_M,
        code_bits: int = 17,
        chunk_size: int = 1 << 20,
        flush_s: float = 0.5,
        jpeg_quality: int = 90,
        background_flush: bool = True,
    ) -> None:
        self.box = centred_box(object_extents)
        self.path = Path(path)
        if self.path.exists():
            raise FileExistsError(f"{self.path} exists; choose another output file")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.ctx = foxglove.Context()
        self.writer = foxglove.open_mcap(
            self.path,
            context=self.ctx,
            writer_options=MCAPWriteOptions(
                compression=MCAPCompression.Lz4, chunk_size=chunk_size, compression_threads=0
            ),
        )
        c = self.ctx
        self.image = CompressedImageChannel("/camera/image", context=c)
        self.calibration = CameraCalibrationChannel("/camera/calibration", context=c)
        self.annotations = ImageAnnotationsChannel("/pipeline/annotations", context=c)
        self.masks = CompressedImageChannel("/pipeline/masks", context=c)
        self.codes = CompressedImageChannel("/pipeline/codes", context=c)
        self.tf = FrameTransformsChannel("/tf", context=c)
        self.scene = SceneUpdateChannel("/pipeline/scene", context=c)
        self.picks = PosesInFrameChannel("/pipeline/picks", context=c)
        self.result = foxglove.Channel(
            "/pipeline/result", schema=RESULT_SCHEMA, message_encoding="json", context=c
        )
        self.log = LogChannel("/diagnostics", context=c)
        if metadata:
            self.writer.write_metadata("jenga-stream", {k: str(v) for k, v in metadata.items()})
        self.bits = code_bits
        self.flush_s = flush_s
        self.quality = jpeg_quality
        self._last_flush = time.monotonic()
        self.frames = 0
        self.closed = False
        # write() and diagnostic() flush when a chunk is due; a background thread also
        # flushes when nothing is written for a while (a pipeline stalled on one frame,
        # then killed, must not take the frames before the stall with it)
        self._lock = threading.Lock()
        self._dirty = False
        self._stop = threading.Event()
        self._flusher: threading.Thread | None = None
        if background_flush and flush_s > 0:
            self._flusher = threading.Thread(
                target=self._flush_loop, name="mcap-sink-flush", daemon=True
            )
            self._flusher.start()

    def _flush_if_due(self) -> None:
        """Caller holds the lock."""
        if self._dirty and time.monotonic() - self._last_flush >= self.flush_s:
            self.writer.flush()
            self._last_flush = time.monotonic()
            self._dirty = False

    def _flush_loop(self) -> None:
        while not self._stop.wait(self.flush_s / 2):
            with self._lock:
                if self.closed:
                    return
                self._flush_if_due()

    def _jpeg(self, rgb: np.ndarray) -> bytes:
        """The frame as JPEG, when the source had no JPEG of it to pass through."""
        bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, self.quality])
        if not ok:
            raise ValueError("image encoding failed")
        return buf.tobytes()

    def write(self, record: FrameRecord) -> None:
        with self._lock:
            if self.closed:
                raise ValueError(f"{self.path}: the sink is closed")
            self._write(record)
            self.frames += 1
            self._dirty = True
            self._flush_if_due()

    def _write(self, record: FrameRecord) -> None:
        frame, result = record.frame, record.result
        t = int(frame.t_ns)
        ts = _ts(t)
        w, h = frame.size
        k = frame.camera_matrix
        self.image.log(
            CompressedImage(
                timestamp=ts,
                frame_id="camera",
                data=frame.jpeg or self._jpeg(frame.rgb),
                format="jpeg",
            ),
            log_time=t,
        )
        p_mat = [k[0, 0], 0.0, k[0, 2], 0.0, 0.0, k[1, 1], k[1, 2], 0.0, 0.0, 0.0, 1.0, 0.0]
        self.calibration.log(
            CameraCalibration(
                timestamp=ts,
                frame_id="camera",
                width=w,
                height=h,
                distortion_model="plumb_bob",
                D=[0.0] * 5,
                K=[float(v) for v in k.ravel()],
                R=[1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
                P=[float(v) for v in p_mat],
            ),
            log_time=t,
        )
        world = world_frame(result, record.gravity, self.box)
        q = quat_xyzw(world.world_from_cam)  # the camera's pose in the world: p_w = R p_c + c
        c = world.camera_position
        self.tf.log(
            FrameTransforms(
                transforms=[
                    FrameTransform(
                        timestamp=ts,
                        parent_frame_id="world",
                        child_frame_id="camera",
                        translation=Vector3(x=float(c[0]), y=float(c[1]), z=float(c[2])),
                        rotation=Quaternion(
                            x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])
                        ),
                    )
                ]
            ),
            log_time=t,
        )
        self.result.log(result_json(record), log_time=t)
        if result is not None:
            rank = {int(i): r for r, i in enumerate(result.selection.picks)}
            boxes, texts = [], []
            for i in range(len(result)):
                x0, y0, x1, y1 = (float(v) for v in result.detections.xyxy[i])
                reason = result.selection.reasons[i]
                col = _colour(fate_colour(reason))
                boxes.append(
                    PointsAnnotation(
                        timestamp=ts,
                        type=PointsAnnotationType.LineLoop,
                        points=[
                            Point2(x=x0, y=y0),
                            Point2(x=x1, y=y0),
                            Point2(x=x1, y=y1),
                            Point2(x=x0, y=y1),
                        ],
                        outline_color=col,
                        thickness=3.0 if reason == "" else 1.5,
                    )
                )
                label = candidate_label(
                    i, reason, rank.get(i), result.visib_ratio[i], result.heights[i]
                )
                texts.append(
                    TextAnnotation(
                        timestamp=ts,
                        position=Point2(x=x0, y=max(y0 - 2.0, 0.0)),
                        text=label,
                        font_size=12.0,
                        text_color=col,
                        background_color=_colour((0, 0, 0), 0.6),
                    )
                )
            self.annotations.log(ImageAnnotations(points=boxes, texts=texts), log_time=t)
            images = pngs(result, self.bits)
            self.masks.log(
                CompressedImage(
                    timestamp=ts,
                    frame_id="camera",
                    data=images.masks,
                    format="png",
                ),
                log_time=t,
            )
            self.codes.log(
                CompressedImage(
                    timestamp=ts,
                    frame_id="codes",
                    data=images.codes,
                    format="png",
                ),
                log_time=t,
            )
            self._scene(result, world.drawn, ts, t)
            self.picks.log(
                PosesInFrame(
                    timestamp=ts,
                    frame_id="camera",
                    poses=[_pose(pk.cam_from_obj) for pk in result.picks],
                ),
                log_time=t,
            )

    def _scene(self, result: FrameResult, shown: np.ndarray, ts: Any, t: int) -> None:
        sx, sy, sz = (float(v) for v in self.box.extents)
        cubes = []
        quats = quats_xyzw(result.poses.cam_from_obj[:, :3, :3])  # one vectorised pass
        for i in shown:
            reason = result.selection.reasons[i]
            cubes.append(
                CubePrimitive(
                    pose=_pose(result.poses.cam_from_obj[i], quats[i]),
                    size=Vector3(x=sx, y=sy, z=sz),
                    color=_colour(fate_colour(reason), 0.9 if reason == "" else 0.45),
                )
            )
        arrows, texts = [], []
        for pk in result.picks:
            # an arrow along the object's +z (its top face normal at a flat brick) at each pick
            tip = pk.cam_from_obj.copy()
            tip[:3, :3] = tip[:3, :3] @ _X_TO_Z  # Foxglove arrows point along their pose's +x
            arrows.append(
                ArrowPrimitive(
                    pose=_pose(tip),
                    shaft_length=0.12,
                    shaft_diameter=0.012,
                    head_length=0.04,
                    head_diameter=0.03,
                    color=_colour(fate_colour("")),
                )
            )
            texts.append(
                TextPrimitive(
                    pose=_pose(tip),
                    billboard=True,
                    font_size=14.0,
                    scale_invariant=True,
                    color=_colour((255, 255, 255)),
                    text=pick_label(
                        pk.rank, pk.index, pk.height_m, pk.track_id, result.selection.relaxed_to
                    ),
                )
            )
        self.scene.log(
            SceneUpdate(
                entities=[
                    SceneEntity(
                        timestamp=ts,
                        frame_id="camera",
                        id="bricks",
                        cubes=cubes,
                        arrows=arrows,
                        texts=texts,
                    )
                ]
            ),
            log_time=t,
        )

    def diagnostic(self, t_ns: int, level: str, text: str) -> None:
        lv = _LOG_LEVELS[log_level(level)]
        with self._lock:
            if self.closed:  # a note from a shutdown path after the file was finalised
                return
            self.log.log(
                Log(timestamp=_ts(t_ns), level=lv, message=text, name="jenga-stream"),
                log_time=int(t_ns),
            )
            self._dirty = True

    def close(self) -> None:
        self._stop.set()
        if self._flusher is not None:
            self._flusher.join()
        with self._lock:
            if self.closed:
                return
            self.closed = True
            self.writer.close()

    def __enter__(self) -> McapSink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
