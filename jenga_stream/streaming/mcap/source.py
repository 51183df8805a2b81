"""Frames from MCAP logs: ROS 2 bags (cdr), Foxglove files (protobuf + JSON), our recordings.

Time is the header stamp (capture time), never the log time: messages are read in file
order (a writer's log-time order) and pass a reorder buffer that releases them in stamp
order once a stamp ``reorder_window_ns`` later has been seen — an IMU sample logged after
a later image still lands in the right frame. A frame then carries exactly the IMU
samples with previous yielded frame's stamp < t <= its stamp (samples of skipped frames
move on to the next frame; those before ``start_ns`` are dropped with their frame).

Separate accel/gyro topics (realsense-ros without ``unite_imu_method``) are merged at the
accel's times, each paired with the latest gyro sample no older than ``gyro_max_age_ns``
(NaN otherwise). The IMU's ``orientation`` is ignored (realsense writes zeros).

``cam_from_imu``: ``/jenga/calibration``, else ``/tf_static`` (image frame <- IMU frame,
quaternions xyzw), else identity with a note on every frame. K comes only from the
camera_info / CameraCalibration topic: a frame before the first one is skipped, not guessed.

Faults never end the stream (docs/streaming.md has the table). The file is read record
by record (:mod:`.records`): a truncated file up to its last complete record, corrupt
chunks and records skipped; messages over ``limits.max_message_bytes`` and images over
``max_pixels`` are refused before they are decoded; messages that do not decode, and
channels whose schema is missing or unknown, are skipped. Stamps: a stamp that leaps
more than ``jump_ns`` ahead of its log time, or ``reset_ns`` behind it, is held until
``confirm`` messages of its topic agree (a clock jump or reset: accepted, noted) or not
(an outlier: dropped); a repeated image stamp is a duplicate. Every skip is counted by
reason in :attr:`McapSource.stats`, and skipped frames and file faults are queued as
diagnostics, ``(t_ns, level, text)``, that :meth:`McapSource.take_diagnostics` hands
over (the runner sends them to the sinks).
"""

from __future__ import annotations

import json
from collections import Counter, deque
from collections.abc import Callable, Generator, Iterable, Iterator, Mapping, Sequence
from contextlib import closing
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoders
from mcap_ros2.decoder import DecoderFactory as Ros2Decoders

from jenga_stream.streaming import images
from jenga_stream.streaming import topics as tp
from jenga_stream.streaming.frames import F64, CameraFrame, FrameTruth
from jenga_stream.streaming.mcap.clock import (
    JUMP_NS,
    REORDER_WINDOW_NS,
    RESET_NS,
    ReorderBuffer,
    StampGuard,
)
from jenga_stream.streaming.mcap.imu_merge import GYRO_MAX_AGE_NS, ImuCollector
from jenga_stream.streaming.mcap.messages import (
    UnknownSchema,
    camera_matrix_of,
    decode_image,
    frame_truth,
    header_frame_id,
    header_stamp_ns,
    imu_value,
    scaled_k,
)
from jenga_stream.streaming.mcap.records import MAGIC, Limits, Scanner, ScanReport
from jenga_stream.streaming.mcap.tf import tf_edges, tf_lookup

FRAME_GAP_NS = 1_000_000_000  # frames further apart than this get a note
DIAGNOSTICS_PER_REASON = 10  # then one every 100 (the counts are complete in ``stats``)
RawMessage = tuple[Schema | None, Channel, Message]


@dataclass(frozen=True)
class _Event:
    role: str  # "image", "info", "imu", "accel", "gyro", "truth"
    topic: str
    value: Any


# at equal stamps: what a frame needs (K, IMU, truth) before the image; gyro before accel
_PRIORITY = {"info": 0, "truth": 0, "gyro": 0, "imu": 0, "accel": 1, "image": 2}


#: counter names that mean the file itself is damaged (not just a message or a frame)
FILE_FAULTS = (
    "crc_mismatch",
    "absurd_record_length",
    "undecompressable_chunk",
    "oversize_chunk",
    "unknown_channel",
    "unknown_record",
    "bad_record:",
)
#: scanner counts that are reported as they happen (the file's damage, oversize messages)
_REPORTED = (*FILE_FAULTS, "oversize_message:")


class McapSource:
    """Iterate :class:`CameraFrame`s from an MCAP file (see the module docstring).

    ``topics``: the roles as given (no detection); ``topic_overrides``: ``--topics``
    strings or a parsed dict applied on top of detection. ``start_ns``/``end_ns``: absolute
    header stamps, both inclusive (:func:`time_range` converts seconds from the start).
    Unusable input (missing file, not an MCAP, no camera or camera_info topic) raises
    ``ValueError``; anything wrong inside a usable file is counted and skipped.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        topics: tp.TopicMap | None = None,
        topic_overrides: str | Sequence[str] | Mapping[str, str | None] | None = None,
        start_ns: int | None = None,
        end_ns: int | None = None,
        reorder_window_ns: int = REORDER_WINDOW_NS,
        gyro_max_age_ns: int = GYRO_MAX_AGE_NS,
        limits: Limits | None = None,
        max_pixels: int = images.MAX_PIXELS,
        jump_ns: int = JUMP_NS,
        reset_ns: int = RESET_NS,
    ) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise ValueError(f"{self.path}: no such file")
        with open(self.path, "rb") as f:
            if f.read(len(MAGIC)) != MAGIC:
                raise ValueError(f"{self.path} is not an MCAP file (bad magic)")
        self.start_ns, self.end_ns = start_ns, end_ns
        self.reorder_window_ns = int(reorder_window_ns)
        self.gyro_max_age_ns = int(gyro_max_age_ns)
        self.limits = limits or Limits()
        self.max_pixels = int(max_pixels)
        self.jump_ns, self.reset_ns = int(jump_ns), int(reset_ns)
        self.stats: Counter[str] = Counter()
        #: what went wrong reading the file (truncation, damaged records), else None
        self.read_error: str | None = None
        #: the last pass's reading report (how much of the file was read)
        self.report: ScanReport | None = None
        self._diagnostics: deque[tuple[int, str, str]] = deque()
        self._quiet = False
        self._last_t = 0
        self._summary_records: tuple[dict[int, Schema], dict[int, Channel]] = ({}, {})
        channels = self._read_channels()
        self.channels: list[tp.ChannelInfo] = channels
        overrides = (
            dict(topic_overrides)
            if isinstance(topic_overrides, Mapping)
            else tp.parse_topic_overrides(topic_overrides or [])
        )
        self.topics = tp.resolve_topics(channels, topics, overrides)
        if self.topics.camera_info is None:
            raise tp.no_camera_error(
                channels,
                "no camera_info topic (sensor_msgs/CameraInfo or foxglove.CameraCalibration): "
                "the camera matrix K is unknown",
            )
        self._kinds = {c.topic: c.kind for c in channels}
        #: /jenga/calibration as written (``cam_from_imu``, ``object``), or None
        self.calibration: dict[str, Any] | None = None
        self._tf: dict[tuple[str, str], F64] = {}
        self._imu_frame: str | None = None  # from the IMU messages' headers
        self._read_static()
        self._static_stats = self.stats.copy()

    @property
    def dropped(self) -> int:
        """A log is read at its own pace: no frame is dropped to keep up."""
        return 0

    def close(self) -> None:
        """Each pass opens and closes the file itself: nothing is held between passes."""

    # -- diagnostics --------------------------------------------------------------------

    def take_diagnostics(self) -> list[tuple[int, str, str]]:
        """Diagnostics queued since the last call: ``(t_ns, level, text)``, oldest first."""
        now = self._last_t  # faults found before the first stamp get the stream's time
        out = [(t or now, level, text) for t, level, text in self._diagnostics]
        self._diagnostics.clear()
        return out

    def _diagnose(self, t_ns: int, level: str, text: str) -> None:
        if not self._quiet:
            self._diagnostics.append((int(t_ns), level, text))

    def _count(self, reason: str, t_ns: int, text: str, level: str = "warning") -> None:
        """Count a fault; the first few of each reason (then one in 100) become diagnostics."""
        self.stats[reason] += 1
        n = self.stats[reason]
        if n <= DIAGNOSTICS_PER_REASON or n % 100 == 0:
            more = f" ({n} so far)" if n > DIAGNOSTICS_PER_REASON else ""
            self._diagnose(t_ns, level, f"{text} [{reason}]{more}")

    # -- file access --------------------------------------------------------------------

    def _read_channels(self) -> list[tp.ChannelInfo]:
        """Channels from the summary, else from one quick pass over the records."""
        with open(self.path, "rb") as f:
            try:
                summary = make_reader(f).get_summary()
            except Exception:  # truncated (a killed recorder) or a bad footer
                summary = None
            if summary is not None and summary.channels:
                self._summary_records = (dict(summary.schemas), dict(summary.channels))
                return [
                    self._info(summary.schemas.get(c.schema_id), c)
                    for c in summary.channels.values()
                ]
            scanner = Scanner(f, Counter(), limits=self.limits, messages=False)
            for _ in scanner:
                pass
            return [
                self._info(scanner.schemas.get(c.schema_id), c) for c in scanner.channels.values()
            ]

    @staticmethod
    def _info(schema: Schema | None, channel: Channel) -> tp.ChannelInfo:
        return tp.ChannelInfo(
            channel.topic, schema.name if schema else "", channel.message_encoding
        )

    def _messages(
        self, f: IO[bytes], wanted: Sequence[str], *, main: bool = False
    ) -> Generator[RawMessage, None, None]:
        """Messages of the ``wanted`` topics in file order. ``main``: the pass whose faults
        are counted (and reported) — the others would only count them again."""
        scanner = Scanner(f, self.stats if main else Counter(), limits=self.limits)
        scanner.schemas.update(self._summary_records[0])  # a damaged first chunk
        scanner.channels.update(self._summary_records[1])  # loses no channel then
        wanted_set = set(wanted)
        reported: Counter[str] = Counter()
        faults = 0
        for rec in scanner:
            if main and scanner.faults != faults:
                faults = scanner.faults
                self._file_faults(reported)
            if isinstance(rec, Message):
                ch = scanner.channels[rec.channel_id]
                if ch.topic in wanted_set:
                    yield scanner.schemas.get(ch.schema_id), ch, rec
        if main:
            self._file_faults(reported)
            self._end_of_file(scanner.report)

    def _file_faults(self, reported: Counter[str]) -> None:
        """Diagnostics for the file-level faults counted since the last call."""
        for key, n in list(self.stats.items()):
            if not key.startswith(_REPORTED) or reported[key] >= n:
                continue
            if reported[key] < DIAGNOSTICS_PER_REASON:
                if key.startswith("oversize_message:"):
                    text = (
                        f"{key.partition(':')[2]}: a message over the size cap "
                        f"({self.limits.max_message_bytes} bytes) skipped undecoded"
                    )
                else:
                    text = f"input file damaged: {key.replace('_', ' ')}, skipped"
                self._diagnose(self._last_t, "error", f"{text} ({n} so far) [{key}]")
            reported[key] = n

    def _end_of_file(self, report: ScanReport) -> None:
        self.report = report
        damaged = {k: v for k, v in self.stats.items() if k.startswith(FILE_FAULTS)}
        if report.truncated:
            self.stats["file_truncated"] = 1
        if report.truncated or damaged:
            self.stats["file_truncated_or_corrupt"] = 1  # a flag: every pass sees it
            text = report.describe()
            if damaged:
                text += "; damaged records skipped: " + ", ".join(
                    f"{k} {v}" for k, v in sorted(damaged.items())
                )
            self.read_error = text
            self._diagnose(self._last_t, "warning", f"input: {text}")

    def _decoder(self) -> Callable[[Schema | None, Channel, bytes], Any]:
        ros, pb = Ros2Decoders(), ProtobufDecoders()
        cache: dict[int, Callable[[bytes], Any] | None] = {}

        def decode(schema: Schema | None, channel: Channel, data: bytes) -> Any:
            if channel.message_encoding == "json":
                return json.loads(data)
            if channel.id not in cache:
                enc = channel.message_encoding
                try:
                    if schema is None:
                        fn = None
                    else:
                        fn = ros.decoder_for(enc, schema) or pb.decoder_for(enc, schema)
                except Exception:  # a schema text the decoders cannot parse
                    fn = None
                cache[channel.id] = fn
            fn = cache[channel.id]
            if fn is None:
                what = "missing" if schema is None else f"{schema.name} ({schema.encoding})"
                raise UnknownSchema(f"no decoder for {channel.message_encoding}, schema {what}")
            return fn(data)

        return decode

    def _read_static(self) -> None:
        wanted = [t for t in (tp.JENGA_CALIBRATION, tp.TF_STATIC) if t in self._kinds]
        if not wanted:
            return
        decode, tfs = self._decoder(), []
        seen: set[str] = set()
        first_log: int | None = None
        with open(self.path, "rb") as f, closing(self._messages(f, wanted)) as messages:
            for schema, channel, message in messages:
                try:
                    msg = decode(schema, channel, message.data)
                    if channel.topic == tp.TF_STATIC:
                        tfs.append(msg)
                    elif self.calibration is None:
                        cal = msg if isinstance(msg, dict) else json.loads(msg.data)
                        self.calibration = cal if isinstance(cal, dict) else None
                except Exception:
                    self.stats[f"undecodable:{channel.topic}"] += 1
                seen.add(channel.topic)
                first_log = message.log_time if first_log is None else first_log
                # static data comes first: once all of it is in, a second more is enough
                if seen == set(wanted) and message.log_time - first_log > 1_000_000_000:
                    break
        try:
            self._tf = tf_edges(tfs)
        except Exception:
            self.stats[f"undecodable:{tp.TF_STATIC}"] += 1

    # -- messages to stamped events -----------------------------------------------------

    def _events(self) -> Generator[tuple[int, _Event], None, None]:
        """Stamped events of every role, in stamp order."""
        t = self.topics
        pairs = [
            (t.image, "image"),
            (t.camera_info, "info"),
            (t.imu, "imu"),
            (t.accel, "accel"),
            (t.gyro, "gyro"),
            (tp.JENGA_GROUND_TRUTH, "truth"),
        ]
        roles = {topic: role for topic, role in pairs if topic and topic in self._kinds}
        decode = self._decoder()
        buffer: ReorderBuffer[_Event] = ReorderBuffer(self.reorder_window_ns)
        guard: StampGuard[_Event] = StampGuard(self.jump_ns, self.reset_ns)
        with open(self.path, "rb") as f:
            for schema, channel, message in self._messages(f, list(roles), main=True):
                topic = channel.topic
                role = roles[topic]
                try:
                    msg = decode(schema, channel, message.data)
                    if role == "truth" and not isinstance(msg, dict):
                        msg = json.loads(msg.data)  # std_msgs/String in ROS 2 files
                    event = self._event(role, topic, msg)
                except UnknownSchema as e:
                    self._count(f"unknown_schema:{topic}", self._last_t, f"{topic}: {e}")
                    continue
                except Exception as e:
                    what = "frame skipped" if role == "image" else "message skipped"
                    self._count(
                        f"undecodable:{topic}",
                        self._last_t,
                        f"{topic}: {what}, it does not decode ({type(e).__name__})",
                    )
                    continue
                if event is None:
                    continue
                stamp = header_stamp_ns(msg)
                if stamp == 0:  # no stamp at all: arrival time is the best there is
                    stamp = message.log_time
                    self.stats[f"stamp_from_log_time:{topic}"] += 1
                accepted, outliers, clock = guard.push(topic, stamp, message.log_time, event)
                for s, ev in outliers:
                    self._count(
                        f"stamp_outlier:{topic}",
                        s,
                        f"{self._what(ev)} stamped {s} dropped: the stamp is inconsistent "
                        f"with its log time and its neighbours",
                    )
                if clock == "reset":
                    self._count(
                        f"clock_reset:{topic}",
                        accepted[0][0],
                        f"{topic}: the stamps went back in time; the stream restarts there",
                    )
                    yield from buffer.restart()
                elif clock == "jump":
                    self._count(
                        f"clock_jump:{topic}",
                        accepted[0][0],
                        f"{topic}: the stamps jumped ahead of the log time (clock change)",
                    )
                for s, ev in accepted:
                    self._push(buffer, s, ev)
                yield from buffer.ready()
            for _, s, ev in guard.flush():
                self._push(buffer, s, ev)
            yield from buffer.drain()

    def _push(self, buffer: ReorderBuffer[_Event], stamp: int, ev: _Event) -> None:
        if not buffer.push(stamp, _PRIORITY[ev.role], ev):
            self._count(
                f"dropped_late:{ev.topic}",
                stamp,
                f"{self._what(ev)} stamped {stamp} dropped: it arrived more than "
                f"{self.reorder_window_ns / 1e9:g} s after later ones",
            )

    @staticmethod
    def _what(ev: _Event) -> str:
        return "a frame" if ev.role == "image" else f"a {ev.topic} message"

    def _event(self, role: str, topic: str, msg: Any) -> _Event | None:
        if role == "info":
            km = camera_matrix_of(msg)
            if km is None:
                self._count(
                    "invalid_camera_info",
                    header_stamp_ns(msg) or self._last_t,
                    f"{topic}: unusable camera matrix ignored (the last good one stays)",
                )
                return None
            return _Event(role, topic, km)
        if role in ("imu", "accel", "gyro"):
            frame_id = "" if isinstance(msg, dict) else str(msg.header.frame_id)
            if frame_id and role != "gyro":
                self._imu_frame = frame_id
            return _Event(role, topic, imu_value(msg))
        if role == "truth":
            return _Event(role, topic, frame_truth(msg))
        if role == "image":
            return _Event(role, topic, msg)
        return None

    # -- events to frames ---------------------------------------------------------------

    def first_stamp_ns(self) -> int | None:
        """The earliest stamp among the streams read (image, camera_info, IMU), or None."""
        stats, self.stats, self._quiet = self.stats, Counter(), True  # a peek: no counts
        read_error = self.read_error
        try:
            with closing(self._events()) as events:
                for stamp, _ in events:
                    return stamp
            return None
        finally:
            self.stats, self._quiet, self.read_error = stats, False, read_error

    def _cam_from_imu(self, image_frame: str) -> tuple[F64, tuple[str, ...]]:
        if self.calibration is not None and "cam_from_imu" in self.calibration:
            try:
                given = np.asarray(self.calibration["cam_from_imu"], dtype=np.float64)
                if given.size == 16 and np.isfinite(given).all():
                    return given.reshape(4, 4), ()
            except (ValueError, TypeError):
                pass
            self.stats["invalid_calibration"] += 1
        default = tp.RS_IMU_FRAME if self.topics.imu else tp.RS_ACCEL_FRAME
        imu_frame = self._imu_frame or default
        m = tf_lookup(self._tf, image_frame, imu_frame) if image_frame else None
        if m is not None:
            return m, ()
        why = (
            f"no {tp.JENGA_CALIBRATION} and no {tp.TF_STATIC} path {image_frame!r} <- {imu_frame!r}"
        )
        return np.eye(4), (f"cam_from_imu unknown ({why}): identity assumed",)

    def __iter__(self) -> Iterator[CameraFrame]:
        self.stats = Counter(self._static_stats)  # counts of this pass
        self.read_error = None
        self._diagnostics.clear()
        if not (self.topics.imu or self.topics.accel or self.topics.gyro):
            self._diagnose(
                0,
                "warning",
                "no IMU topic in this file: gravity is unavailable, picks are vision-only "
                "(map one with --topics imu=... or accel=... gyro=...)",
            )
        with closing(self._events()) as events:  # closes the file when a caller stops early
            yield from self._frames(events)

    def _frames(self, events: Iterable[tuple[int, _Event]]) -> Iterator[CameraFrame]:
        k: F64 | None = None
        info_size = (0, 0)
        imu = ImuCollector(
            split=self.topics.accel is not None, gyro_max_age_ns=self.gyro_max_age_ns
        )
        truths: dict[int, FrameTruth] = {}
        calib: tuple[F64, tuple[str, ...]] | None = None
        index = 0
        previous: int | None = None  # stamp of the last frame yielded
        for stamp, ev in events:
            self._last_t = stamp
            if ev.role == "info":
                k, info_size = ev.value
            elif ev.role == "truth":
                truths[stamp] = ev.value
            elif ev.role in ("imu", "accel", "gyro"):
                imu.add(ev.role, stamp, *ev.value)
            elif ev.role == "image":
                i, index = index, index + 1
                if self.end_ns is not None and stamp > self.end_ns:
                    return
                truth = truths.pop(stamp, None)
                for old in [s for s in truths if s < stamp]:
                    del truths[old]
                    self.stats["truth_without_image"] += 1
                if self.start_ns is not None and stamp < self.start_ns:
                    imu.clear()
                    self.stats["skipped_before_start"] += 1
                    continue
                frame = f"frame {i} (stamp {stamp})"
                if stamp == previous:
                    self._count("skipped_duplicate_stamp", stamp, f"{frame} skipped: same stamp")
                    continue
                if k is None:
                    self._count(
                        "skipped_no_camera_info", stamp, f"{frame} skipped: no camera_info yet"
                    )
                    continue
                rgb, reason = decode_image(self._kinds.get(ev.topic), ev.value, self.max_pixels)
                if rgb is None:
                    why = reason.removeprefix("skipped_").replace("_", " ")
                    self._count(reason, stamp, f"{frame} skipped: {why}")
                    continue
                cam_k: F64 = k
                notes: tuple[str, ...] = ()
                if info_size[0] and info_size[1] and info_size != (rgb.shape[1], rgb.shape[0]):
                    scaled = scaled_k(k, info_size, (rgb.shape[1], rgb.shape[0]))
                    if scaled is None:
                        self._count(
                            "skipped_camera_info_mismatch",
                            stamp,
                            f"{frame} skipped: camera_info is {info_size[0]}x{info_size[1]}, "
                            f"the image {rgb.shape[1]}x{rgb.shape[0]} (another aspect ratio)",
                        )
                        continue
                    cam_k = scaled
                    self.stats["camera_info_scaled"] += 1
                    notes = (
                        f"camera_info is {info_size[0]}x{info_size[1]}, image "
                        f"{rgb.shape[1]}x{rgb.shape[0]}: K scaled to the image",
                    )
                if calib is None:  # static: resolved once the first frame's frame_id is known
                    calib = self._cam_from_imu(header_frame_id(ev.value))
                cam_from_imu, calib_notes = calib
                notes = (*calib_notes, *notes)
                if previous is not None and stamp < previous:
                    self.stats["clock_went_back"] += 1
                    notes = (
                        *notes,
                        f"stamp {(previous - stamp) / 1e9:.3f} s before the last frame",
                    )
                elif previous is not None and stamp - previous > FRAME_GAP_NS:
                    self.stats["frame_gap"] += 1
                    notes = (*notes, f"{(stamp - previous) / 1e9:.2f} s since the last frame")
                samples = imu.take()
                self.stats["frames"] += 1
                self.stats["imu_samples"] += len(samples)
                previous = stamp
                data = getattr(ev.value, "data", b"")
                jpeg = (
                    bytes(data)
                    if self._kinds.get(ev.topic) == "image_compressed"
                    and bytes(data[:2]) == b"\xff\xd8"
                    else None
                )
                yield CameraFrame(
                    index=i,
                    t_ns=stamp,
                    rgb=rgb,
                    camera_matrix=cam_k.copy(),
                    cam_from_imu=cam_from_imu.copy(),
                    imu=samples,
                    truth=truth,
                    notes=notes,
                    jpeg=jpeg,
                )


def time_range(
    source: McapSource, start_s: float | None = None, end_s: float | None = None
) -> tuple[int | None, int | None]:
    """Seconds from the source's first stamp -> absolute ``(start_ns, end_ns)`` for
    :class:`McapSource` (None stays None, i.e. open)."""
    t0 = source.first_stamp_ns()
    if t0 is None:
        return None, None

    def at(s: float | None) -> int | None:
        return None if s is None else t0 + round(s * 1e9)

    return at(start_s), at(end_s)
