"""Every pipeline stage of every frame to Rerun: an .rrd file and/or a viewer on localhost.

Usage::

    with RerunSink(Path("out.rrd"), object_extents=tuple(pipeline.box.extents)) as sink:
        for record in records:  # FrameRecord: frame, gravity, result, timings
            sink.write(record)

Entity tree (what the blueprint sent at start shows)::

    camera/image            the RGB frame (JPEG, see ``jpeg_quality``)
    camera/image/boxes      detections, coloured by fate, "#3 occluded r=0.62 h=0.41m"
    camera/image/masks      visible masks coloured by fate (PNG, transparent background)
    stages/codes            every candidate's code image, tiled 8 per row (PNG)
    stages/codes/tiles      tile outlines coloured by fate, labelled "#i"
    world                   gravity-aligned, z up (see below)
    world/camera            camera pose (Transform3D); world/camera/image the frustum (Pinhole)
    world/bricks            estimated poses as boxes coloured by fate
    world/picks             arrows down onto the picks, labelled by rank
    world/truth             ground-truth bricks when the source has them
    gravity/{tilt_deg, sigma_deg, valid, error_deg}
    imu/acc/{x,y,z}         m/s^2, IMU frame, at each sample's own timestamp
    imu/gyro/{x,y,z}        rad/s, IMU frame
    timing/<stage>          ms: the pipeline's stages, the caller's, and ``rerun_sink`` itself
    counts/{detections,picks}
    log                     one line per frame (its picks, why the others lost) + diagnostics

Timelines: ``sensor_time`` (the source's capture stamp, ns) and ``frame`` (the source's
frame index, which counts dropped frames). IMU samples are on ``sensor_time`` only.

The 3D frame is the one the MCAP's ``world`` uses (recorders/world.py): z up along the
frame's gravity estimate, x along the bricks' rows, the origin horizontally at the median
brick and vertically at the camera (a brick's z is its height as the selection uses it).
Without a usable gravity estimate image up stands in, and the log says so.

``gravity/tilt_deg``: angle between the estimated up and the image's up (-y): 0 = camera
level and upright, 90 = looking straight down. ``gravity/error_deg``: angle to the truth.

Conventions: Rerun quaternions are xyzw (as ROS and Foxglove; ``geometry.quats_xyzw``);
image boxes use the pipeline's continuous pixel coordinates (pixel k spans [k, k+1)),
which is also Rerun's.
Viewing live: ``RerunSink(serve=True)`` then ``rerun rerun+http://127.0.0.1:9876/proxy``
(from another machine: an SSH tunnel to that port).
"""

from __future__ import annotations

import contextlib
import math
import time
from collections import Counter
from collections.abc import Mapping
from pathlib import Path
from types import TracebackType
from typing import Any

import cv2
import numpy as np
import rerun as rr
from numpy.typing import NDArray

from jenga_stream.geometry import quats_xyzw
from jenga_stream.gravity import GravityEstimate
from jenga_stream.objects import NF_SIZE_M
from jenga_stream.results import FrameResult
from jenga_stream.streaming.frames import CameraFrame, FrameTruth, ImuSamples
from jenga_stream.streaming.record import FrameRecord
from recorders.renderings import FATE_CLASS, MASK_PALETTE, OTHER_CLASS, fate_classes, pngs
from recorders.rerun_viewer import CODES, IMAGE, LOG, WORLD, blueprint, make_sinks
from recorders.style import (
    FATE_COLOURS,
    FATE_LABELS,
    candidate_label,
    fate_colour,
    fmt_m,
    log_level,
    mosaic_origins,
    pick_label,
)
from recorders.world import CAMERA_UP, WorldFrame, centred_box, world_frame

F64 = NDArray[np.float64]

BOXES = "camera/image/boxes"
MASKS = "camera/image/masks"
CODE_TILES = "stages/codes/tiles"
CAMERA = "world/camera"
FRUSTUM = "world/camera/image"
BRICKS = "world/bricks"
PICKS = "world/picks"
TRUTH = "world/truth"
#: the recording property holding the run's metadata (as the MCAP's "jenga-stream" record)
PROPERTY = "jenga_stream"
#: Per-frame outputs of the pipeline: cleared on a skipped frame so that nothing stale
#: is drawn over the new image.
STAGE_ENTITIES = (BOXES, MASKS, CODES, BRICKS, PICKS, TRUTH)

PICK_ARROW_M = 0.10
MASK_OPACITY = 0.6  # the fate-coloured masks over the camera image
_TRUTH_GRASPABLE = np.array([255, 255, 255, 160])  # GT boxes: white, fainter grey if not
_TRUTH_OTHER = np.array([140, 140, 140, 110])


class RerunSink:
    """Logs frames and pipeline results to an explicit :class:`rerun.RecordingStream`.

    ``rrd``: write a file (with footer, on :meth:`close`). ``serve``: host a gRPC server
    on ``bind:port`` (default port 9876) for ``rerun rerun+http://127.0.0.1:9876/proxy``;
    only ``bind`` is ever bound. The Rerun web viewer is not started: its HTTP server
    has no bind option in the SDK and listens on 0.0.0.0.
    ``object_extents``: the object's model-frame bounding box (metres), centred on the
    object origin. ``code_bits``: bits per code pixel (for the colouring).
    ``jpeg_quality``: the image goes out as JPEG (None: raw RGB). Measured at 640 x 480:
    JPEG costs ~1.5 ms more per frame than raw but writes ~30x fewer bytes (~34 KiB
    per frame in all vs ~940 KiB), which is what a long .rrd and a live viewer need.
    ``flush_frames``/``flush_s``: after this many frames or seconds, whichever comes
    first, the IMU samples and scalar series gathered since go out (one chunk per series:
    a ``log`` per value was most of the sink's Python time) and, with an .rrd,
    :meth:`write` waits until the file has what was logged: backpressure, so memory stays
    flat however fast frames come. Logged data is batched over the same interval, because
    the file sink keeps a ~5 kB index entry per chunk in memory until it writes the footer:
    per-frame chunks (the SDK's 200 ms batches, an IMU chunk per axis per frame) grew RSS
    by ~45 MB per 1000 frames; one chunk per entity per 100 frames costs ~1.5 MB. A killed
    run's file holds all but the last flush interval (``rerun rrd optimize`` adds the
    missing footer); the annotated MCAP is the output to trust after a crash (0.5 s).
    With ``serve`` the viewer comes first: the SDK's batching and a flush every frame.
    """

    def __init__(
        self,
        rrd: Path | None = None,
        *,
        serve: bool = False,
        bind: str = "127.0.0.1",
        port: int | None = None,
        app_id: str = "jenga-stream",
        object_extents: tuple[float, float, float] = NF_SIZE_M,
        code_bits: int = 17,
        jpeg_quality: int | None = 85,
        flush_frames: int = 100,
        flush_s: float = 30.0,
        metadata: Mapping[str, str] | None = None,
    ) -> None:
        self._box = centred_box(object_extents)
        sinks = make_sinks(rrd, serve=serve, bind=bind, port=port)
        self.rrd = rrd
        self.url = next((s.uri for s in sinks if isinstance(s, rr.GrpcServerSink)), None)
        self._half = self._box.extents / 2.0
        self._code_bits = code_bits
        self._jpeg_quality = jpeg_quality
        self._last_frame: int | None = None
        self._pinhole: tuple[tuple[float, ...], tuple[int, ...]] | None = None
        self._closed = False
        if serve:  # a viewer wants its data now: the SDK's batching, IMU with every frame
            flush_frames = 1
        self._flush_s, self._flush_frames = float(flush_s), max(int(flush_frames), 1)
        self._last_flush, self._unflushed = time.monotonic(), 0
        self._imu_pending: list[ImuSamples] = []
        self._scalars_pending: dict[str, list[tuple[int, int | None, float]]] = {}
        self._now: tuple[int, int | None] = (0, None)
        # about one chunk per entity per flush (or per 16 MiB): each costs memory until the
        # footer is written
        batching = (
            None
            if serve
            else rr.ChunkBatcherConfig(flush_tick=max(flush_s, 0.2), flush_num_bytes=16 << 20)
        )
        self.rec = rr.RecordingStream(app_id, send_properties=True, batcher_config=batching)
        self.rec.set_sinks(*sinks, default_blueprint=blueprint())
        if metadata:  # the run's configuration, weights and runtime: the recording's properties
            values: dict[str, Any] = {k: str(v) for k, v in metadata.items()}
            self.rec.send_property(PROPERTY, rr.AnyValues(**values))
        self._log_static()
        if self.url is not None:  # static, under its own entity: static data on "log"
            # itself would hide every timed line there
            self.rec.log(
                f"{LOG}/session", rr.TextLog(f"viewer: rerun {self.url}", level="INFO"), static=True
            )

    # -- public API ------------------------------------------------------------------

    def write(self, record: FrameRecord) -> None:
        """Log one frame. A skipped frame (no result) logs its image and IMU only, and
        clears the previous frame's overlays. ``frame.notes`` are not logged here: the
        runner passes them to :meth:`diagnostic`."""
        if self._closed:
            raise RuntimeError("RerunSink.write after close()")
        t0 = time.perf_counter()
        frame, result = record.frame, record.result
        # IMU first: send_columns carries its own timestamps and ignores the frame's time
        self._log_imu(frame.imu)
        self._set_time(frame.t_ns, frame.index)
        self._log_image(frame.rgb, frame.jpeg)
        self._log_gravity(record.gravity, frame.truth)
        if result is None:
            for path in STAGE_ENTITIES:
                self.rec.log(path, rr.Clear(recursive=True))
            self._text(f"frame {frame.index}: skipped (no pipeline result)", "DEBUG")
        else:
            self._log_result(frame, result, record.gravity)
        for stage, ms in record.timings_ms.items():
            self._scalar(f"timing/{stage}", ms)
        self._scalar("timing/rerun_sink", 1000.0 * (time.perf_counter() - t0))
        self._maybe_flush()

    def _maybe_flush(self) -> None:
        """Every ``flush_frames`` frames or ``flush_s`` seconds, whichever comes first: the
        IMU samples and the scalars gathered since, one chunk per series; then, with an
        .rrd, wait until what was logged is in the file (backpressure: the SDK queues
        without bound)."""
        self._unflushed += 1
        now = time.monotonic()
        if self._unflushed < self._flush_frames and now - self._last_flush < self._flush_s:
            return
        self._send_imu()
        self._send_scalars()
        if self.rrd is not None:
            with contextlib.suppress(Exception):  # a stuck writer: go on; close() flushes again
                self.rec.flush(timeout_sec=60.0)
        self._last_flush, self._unflushed = time.monotonic(), 0

    def diagnostic(self, t_ns: int, level: str, text: str) -> None:
        """A fault or note for the text log, at ``t_ns`` on ``sensor_time`` (and on the
        last written frame on ``frame``, so it shows on either timeline). ``level``:
        DEBUG, INFO, WARN, ERROR, CRITICAL (any case; "warning" works)."""
        if self._closed:
            raise RuntimeError("RerunSink.diagnostic after close()")
        self._set_time(t_ns, self._last_frame)
        self._text(text, level)

    def close(self) -> None:
        """Flush everything and close the sinks (the .rrd gets its footer). Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._send_imu()
        self._send_scalars()
        self.rec.flush()
        self.rec.disconnect()

    def __enter__(self) -> RerunSink:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # -- per-frame pieces ------------------------------------------------------------

    def _set_time(self, t_ns: int, frame_index: int | None) -> None:
        self.rec.reset_time()  # nothing carries over from a previous call's time
        self.rec.set_time("sensor_time", timestamp=np.datetime64(int(t_ns), "ns"))
        self._now = (int(t_ns), None if frame_index is None else int(frame_index))
        if frame_index is not None:
            self.rec.set_time("frame", sequence=int(frame_index))
            self._last_frame = int(frame_index)

    def _scalar(self, path: str, value: float) -> None:
        """Gathered at the current frame's times and sent as columns with the IMU: one
        call per series per flush instead of one ``log`` per value (most of the sink's
        Python time went to building single-scalar archetypes)."""
        if math.isfinite(value):
            self._scalars_pending.setdefault(path, []).append((*self._now, float(value)))

    def _send_scalars(self) -> None:
        pending, self._scalars_pending = self._scalars_pending, {}
        for path, rows in pending.items():
            t_ns, frame, values = zip(*rows, strict=True)
            indexes = [
                rr.TimeColumn(
                    "sensor_time", timestamp=np.asarray(t_ns, np.int64).astype("datetime64[ns]")
                )
            ]
            if all(f is not None for f in frame):
                indexes.append(rr.TimeColumn("frame", sequence=np.asarray(frame, np.int64)))
            self.rec.send_columns(
                path, indexes=indexes, columns=rr.Scalars.columns(scalars=np.asarray(values))
            )

    def _text(self, text: str, level: str) -> None:
        self.rec.log(LOG, rr.TextLog(text, level=log_level(level)))

    def _log_image(self, rgb: NDArray[np.uint8], jpeg: bytes | None = None) -> None:
        if jpeg is not None and self._jpeg_quality is not None:  # as recorded: no re-encode
            self.rec.log(IMAGE, rr.EncodedImage(contents=jpeg, media_type="image/jpeg"))
            return
        if self._jpeg_quality is None:
            self.rec.log(IMAGE, rr.Image(rgb, color_model="RGB"))
            return
        ok, buf = cv2.imencode(
            ".jpg",
            cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
            [cv2.IMWRITE_JPEG_QUALITY, self._jpeg_quality],
        )
        if not ok:  # never seen, but a lost frame image would hide the overlays' context
            self.rec.log(IMAGE, rr.Image(rgb, color_model="RGB"))
            return
        self.rec.log(IMAGE, rr.EncodedImage(contents=buf.tobytes(), media_type="image/jpeg"))

    def _log_imu(self, imu: ImuSamples) -> None:
        """Gathered, and sent every ``flush_s`` (at once when it is 0)."""
        if len(imu):
            self._imu_pending.append(imu)

    def _send_imu(self) -> None:
        imu = ImuSamples.concat(self._imu_pending)
        self._imu_pending = []
        if len(imu) == 0:
            return
        t = np.asarray(imu.t_ns, dtype=np.int64).astype("datetime64[ns]")
        for name, values in (("acc", imu.acc), ("gyro", imu.gyro)):
            for axis, column in zip("xyz", np.asarray(values, dtype=np.float64).T, strict=True):
                keep = np.isfinite(column)  # a missing axis is NaN: leave a gap
                if keep.any():
                    self.rec.send_columns(
                        f"imu/{name}/{axis}",
                        indexes=[rr.TimeColumn("sensor_time", timestamp=t[keep])],
                        columns=rr.Scalars.columns(scalars=column[keep]),
                    )

    def _log_gravity(self, gravity: GravityEstimate | None, truth: FrameTruth | None) -> None:
        self._scalar("gravity/valid", float(gravity is not None and gravity.usable_up is not None))
        if gravity is None or not np.all(np.isfinite(gravity.up_cam)):
            return
        up = np.asarray(gravity.up_cam, dtype=np.float64)
        self._scalar("gravity/tilt_deg", angle_deg(up, CAMERA_UP))
        self._scalar("gravity/sigma_deg", math.degrees(gravity.sigma_rad))
        if truth is not None:
            self._scalar("gravity/error_deg", angle_deg(up, truth.up_cam))

    def _log_result(
        self, frame: CameraFrame, result: FrameResult, gravity: GravityEstimate | None
    ) -> None:
        reasons = result.selection.reasons
        classes = fate_classes(reasons)
        rank = {int(i): r for r, i in enumerate(result.selection.picks)}
        self._log_boxes(result, reasons, classes, rank)
        images = pngs(result, self._code_bits)  # both PNGs, encoded once
        self._log_masks(images.masks)
        self._log_codes(result, classes, images.codes)
        self._log_world(frame, result, gravity, classes, rank)
        self._scalar("counts/detections", float(len(result)))
        self._scalar("counts/picks", float(len(rank)))
        self._log_summary(frame.index, result, reasons)

    def _log_boxes(
        self,
        result: FrameResult,
        reasons: tuple[str, ...],
        classes: NDArray[np.uint8],
        rank: Mapping[int, int],
    ) -> None:
        n = len(result)
        labels = [
            candidate_label(i, reasons[i], rank.get(i), result.visib_ratio[i], result.heights[i])
            for i in range(n)
        ]
        self.rec.log(
            BOXES,
            rr.Boxes2D(
                array=np.asarray(result.detections.xyxy, dtype=np.float32).reshape(n, 4),
                array_format=rr.Box2DFormat.XYXY,
                colors=MASK_PALETTE[classes],
                labels=labels,
                class_ids=classes,
            ),
        )

    def _log_masks(self, png: bytes) -> None:
        # a palette PNG with a transparent background (as the MCAP sink logs it): a raw
        # label image would be ~300 kB a frame held in the SDK's batch
        self.rec.log(
            MASKS,
            rr.EncodedImage(
                contents=png,
                media_type="image/png",
                opacity=MASK_OPACITY,
                draw_order=0.0,  # over the camera image (images draw at -10 by default)
            ),
        )

    def _log_codes(self, result: FrameResult, classes: NDArray[np.uint8], png: bytes) -> None:
        codes = result.poses.codes
        if len(codes) == 0:
            self.rec.log(CODES, rr.Clear(recursive=True))
            return
        origins = mosaic_origins(len(codes), codes.shape[1])  # the tiles' places in the PNG
        n = codes.shape[1]
        self.rec.log(CODES, rr.EncodedImage(contents=png, media_type="image/png"))
        self.rec.log(
            CODE_TILES,
            rr.Boxes2D(
                mins=origins,
                sizes=np.full((len(origins), 2), n, dtype=np.float32),
                colors=MASK_PALETTE[classes],
                labels=[f"#{i}" for i in range(len(origins))],
            ),
        )

    def _log_world(
        self,
        frame: CameraFrame,
        result: FrameResult,
        gravity: GravityEstimate | None,
        classes: NDArray[np.uint8],
        rank: Mapping[int, int],
    ) -> None:
        poses = result.poses
        world = world_frame(result, gravity, self._box)
        ok = world.drawn
        self.rec.log(
            CAMERA, rr.Transform3D(translation=world.camera_position, mat3x3=world.world_from_cam)
        )
        self._log_pinhole(result.camera_matrix, result.image_size)
        centres, rot = world.to_world(poses.cam_from_obj[ok])
        self.rec.log(
            BRICKS,
            rr.Boxes3D(
                centers=centres,
                half_sizes=np.tile(self._half, (len(ok), 1)),
                quaternions=quats_xyzw(rot),
                colors=MASK_PALETTE[classes[ok]],
                labels=[f"#{i}" for i in ok],
                class_ids=classes[ok],
            ),
        )
        self._log_picks(result, world)
        if frame.truth is not None:
            self._log_truth(frame.truth, world)
        else:
            self.rec.log(TRUTH, rr.Clear(recursive=True))
        if not world.up_from_gravity:
            self._text(
                f"frame {frame.index}: no usable gravity: 3D shown with image-up as up", "WARN"
            )

    def _log_pinhole(self, camera_matrix: F64, size: tuple[int, int]) -> None:
        """The frustum, logged again only when the intrinsics change (they rarely do)."""
        key = (tuple(np.asarray(camera_matrix, dtype=np.float64).ravel()), tuple(size))
        if key == self._pinhole:
            return
        self._pinhole = key
        self.rec.log(
            FRUSTUM,
            rr.Pinhole(
                image_from_camera=camera_matrix,
                resolution=list(size),
                camera_xyz=rr.ViewCoordinates.RDF,
                image_plane_distance=0.1,
            ),
        )

    def _log_picks(self, result: FrameResult, world: WorldFrame) -> None:
        """An arrow straight down onto each pick's top face, at the pose the pick is handed
        out with (on its layer), labelled by rank, height (and the brick's track identity
        when the runner tracks)."""
        picks = result.picks
        poses = np.array([pk.cam_from_obj for pk in picks]).reshape(-1, 4, 4)
        centres, rot = world.to_world(poses)
        top = np.abs(rot[:, 2, :]) @ self._half  # half-height of each pick along z
        tips = centres + np.outer(top, [0.0, 0.0, 1.0])
        self.rec.log(
            PICKS,
            rr.Arrows3D(
                origins=tips + [0.0, 0.0, PICK_ARROW_M],
                vectors=np.tile([0.0, 0.0, -PICK_ARROW_M], (len(picks), 1)),
                colors=[fate_colour("")] * len(picks),
                labels=[
                    pick_label(
                        pk.rank, pk.index, pk.height_m, pk.track_id, result.selection.relaxed_to
                    )
                    for pk in picks
                ],
                radii=0.004,
            ),
        )

    def _log_truth(self, truth: FrameTruth, world: WorldFrame) -> None:
        centres, rot = world.to_world(truth.cam_from_obj)
        grasp = np.asarray(truth.graspable, dtype=bool)
        self.rec.log(
            TRUTH,
            rr.Boxes3D(
                centers=centres,
                half_sizes=np.tile(self._half, (len(centres), 1)),
                quaternions=quats_xyzw(rot),
                colors=np.where(grasp[:, None], _TRUTH_GRASPABLE, _TRUTH_OTHER).astype(np.uint8),
                radii=0.001,
            ),
        )

    def _log_summary(self, index: int, result: FrameResult, reasons: tuple[str, ...]) -> None:
        sel = result.selection
        picks = ", ".join(
            f"rank {p.rank} #{p.index} h={fmt_m(p.height_m)} r={p.visib_ratio:.2f} "
            f"conf={p.pose_confidence:.2f}"
            for p in result.picks
        )
        lost = Counter(r for r in reasons if r)
        why = ", ".join(f"{k} {FATE_LABELS.get(r, r)}" for r, k in sorted(lost.items()))
        line = f"frame {index} [{sel.mode}]: {picks or 'no pick'}; {len(reasons)} candidates"
        line += f" ({why})" if why else ""
        if sel.relaxed_to is not None:
            line += (
                f"; visibility relaxed to {sel.relaxed_to:g} (none passed {sel.config.eps_vis:g})"
            )
        if sel.unavailable:
            line += "; unavailable: " + "; ".join(sel.unavailable)
        self._text(line, "INFO" if len(sel.picks) and not sel.unavailable else "WARN")

    # -- static data -----------------------------------------------------------------

    def _log_static(self) -> None:
        classes = [
            rr.ClassDescription(
                info=rr.AnnotationInfo(id=FATE_CLASS[r], label=FATE_LABELS[r], color=c)
            )
            for r, c in FATE_COLOURS.items()
        ]
        classes.append(rr.ClassDescription(info=rr.AnnotationInfo(id=OTHER_CLASS, label="other")))
        self.rec.log("/", rr.AnnotationContext(classes), static=True)
        self.rec.log(WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for name in ("acc", "gyro"):
            for axis, colour in zip(
                "xyz", ((230, 60, 60), (60, 200, 60), (70, 110, 255)), strict=True
            ):
                self.rec.log(
                    f"imu/{name}/{axis}", rr.SeriesLines(colors=colour, names=axis), static=True
                )
        self.rec.log("gravity/valid", rr.SeriesPoints(marker_sizes=2.0), static=True)


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    cos = float(a @ b) / (float(np.linalg.norm(a) * np.linalg.norm(b)) or 1.0)
    return math.degrees(math.acos(min(1.0, max(-1.0, cos))))
