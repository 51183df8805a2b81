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
by record (:mod:`.mcap_records`): a truncated file up to its last complete record, corrupt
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

import heapq
import itertools
import json
from collections import Counter, deque
from collections.abc import Callable, Generator, Iterable, Iterator, Mapping, Sequence
from contextlib import closing
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Generic, TypeVar

import numpy as np
from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoders
from mcap_ros2.decoder import DecoderFactory as Ros2Decoders
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from jenga_stream.geometry import invert
from jenga_stream.streaming import images
from jenga_stream.streaming import topics as tp
from jenga_stream.streaming.frames import F64, CameraFrame, FrameTruth, ImuSamples
from jenga_stream.streaming.mcap_records import MAGIC, Limits, Scanner, ScanReport

REORDER_WINDOW_NS = 500_000_000
GYRO_MAX_AGE_NS = 50_000_000
JUMP_NS = 1_000_000_000  # a stamp this far ahead of its log time (vs its topic) is suspect
RESET_NS = 5_000_000_000  # ... or this far behind it
CONFIRM = 3  # messages of a topic that must agree before a clock jump is believed
FRAME_GAP_NS = 1_000_000_000  # frames further apart than this get a note
DIAGNOSTICS_PER_REASON = 10  # then one every 100 (the counts are complete in ``stats``)
T = TypeVar("T")
RawMessage = tuple[Schema | None, Channel, Message]


class ReorderBuffer(Generic[T]):
    """Items in, stamp order out: an item is held until a stamp ``window_ns`` after it has
    been pushed (or :meth:`drain`). Equal stamps go out by ``priority``, then arrival."""

    def __init__(self, window_ns: int) -> None:
        self.window_ns = int(window_ns)
        self._heap: list[tuple[int, int, int, T]] = []
        self._seq = itertools.count()
        self._newest: int | None = None
        self.released: int | None = None  # stamp of the last item out

    def push(self, stamp: int, priority: int, item: T) -> bool:
        """False (item dropped) when it is older than what already went out."""
        if self.released is not None and stamp < self.released:
            return False
        heapq.heappush(self._heap, (stamp, priority, next(self._seq), item))
        self._newest = stamp if self._newest is None else max(self._newest, stamp)
        return True

    def ready(self) -> Iterator[tuple[int, T]]:
        while self._heap and self._newest is not None:
            if self._heap[0][0] > self._newest - self.window_ns:
                return
            yield self._pop()

    def drain(self) -> Iterator[tuple[int, T]]:
        while self._heap:
            yield self._pop()

    def restart(self) -> Iterator[tuple[int, T]]:
        """Everything held, then a fresh start: the clock went back, older stamps are
        welcome again."""
        yield from self.drain()
        self._newest = self.released = None

    def _pop(self) -> tuple[int, T]:
        stamp, _, _, item = heapq.heappop(self._heap)
        self.released = stamp
        return stamp, item


@dataclass
class _Clock:
    ref: int | None = None  # stamp - log_time of the accepted messages (their max)
    held: list[tuple[int, Any]] = field(default_factory=list)  # (stamp, item) in doubt
    held_offset: int = 0
    held_kind: str = ""


class StampGuard(Generic[T]):
    """Per topic: a stamp whose offset to its log time leaps more than ``jump_ns`` ahead
    (or ``reset_ns`` behind) the topic's usual offset is held; ``confirm`` messages in a
    row with the new offset make it a clock jump ("jump") or reset ("reset"), accepted;
    a message back at the usual offset makes the held ones outliers, dropped. Delivery
    delays (a later log time) lower the offset and are left to the reorder buffer."""

    def __init__(
        self, jump_ns: int = JUMP_NS, reset_ns: int = RESET_NS, confirm: int = CONFIRM
    ) -> None:
        self.jump_ns, self.reset_ns, self.confirm = int(jump_ns), int(reset_ns), int(confirm)
        self._clocks: dict[str, _Clock] = {}

    def push(
        self, topic: str, stamp: int, log_time: int, item: T
    ) -> tuple[list[tuple[int, T]], list[tuple[int, T]], str]:
        """(accepted, dropped as outliers, "" / "jump" / "reset")."""
        c = self._clocks.setdefault(topic, _Clock())
        offset = stamp - log_time
        if c.ref is None:
            c.ref = offset
            return [(stamp, item)], [], ""
        dev = offset - c.ref
        kind = "jump" if dev > self.jump_ns else "reset" if dev < -self.reset_ns else ""
        if not kind:
            dropped, c.held = c.held, []
            c.ref = max(c.ref, offset)
            return [(stamp, item)], dropped, ""
        dropped = []
        if not c.held or c.held_kind != kind or abs(offset - c.held_offset) > self.jump_ns:
            dropped, c.held = c.held, []
            c.held_offset, c.held_kind = offset, kind
        c.held.append((stamp, item))
        if len(c.held) < self.confirm:
            return [], dropped, ""
        accepted, c.held = c.held, []
        c.ref = offset
        return accepted, dropped, kind

    def flush(self) -> Iterator[tuple[str, int, T]]:
        """What is still held at the end of the stream (nothing came to contradict it)."""
        for topic, c in self._clocks.items():
            for stamp, item in c.held:
                yield topic, stamp, item
            c.held = []


@dataclass(frozen=True)
class _Event:
    role: str  # "image", "info", "imu", "accel", "gyro", "truth"
    topic: str
    value: Any


# at equal stamps: what a frame needs (K, IMU, truth) before the image; gyro before accel
_PRIORITY = {"info": 0, "truth": 0, "gyro": 0, "imu": 0, "accel": 1, "image": 2}


class UnknownSchema(ValueError):
    """A channel whose schema is missing or has no decoder."""


def _get(msg: Any, *names: str) -> Any:
    for n in names:
        v = msg.get(n) if isinstance(msg, dict) else getattr(msg, n, None)
        if v is not None:
            return v
    return None


def _stamp_ns(msg: Any) -> int:
    """Header stamp (ROS), ``timestamp`` (Foxglove, sec/nsec or seconds/nanos), or our JSON's
    ``timestamp_ns``/``t_ns``; 0 when the message has none."""
    if isinstance(msg, dict):
        v = _get(msg, "timestamp_ns", "t_ns") or 0
        return int(v) if isinstance(v, int) and v > 0 else 0
    h = getattr(msg, "header", None)
    ts = getattr(h, "stamp", None) if h is not None else getattr(msg, "timestamp", None)
    if ts is None:
        return 0
    sec = _get(ts, "sec", "seconds") or 0
    nsec = _get(ts, "nanosec", "nsec", "nanos") or 0
    return max(int(sec) * 1_000_000_000 + int(nsec), 0)


def _vec(v: Any, covariance: Any = None) -> F64:
    """geometry_msgs/Vector3 or a JSON list -> (3,); NaN when unknown (REP 145: cov[0] = -1)."""
    if covariance is not None and len(covariance) and covariance[0] == -1:
        return np.full(3, np.nan)
    if v is None:
        return np.full(3, np.nan)
    xs = v if isinstance(v, list) else [v.x, v.y, v.z]
    if len(xs) != 3:
        raise ValueError(f"a 3-vector has {len(xs)} values")
    return np.array([np.nan if x is None else float(x) for x in xs], dtype=np.float64)


def _imu_value(msg: Any) -> tuple[F64, F64]:
    if isinstance(msg, dict):
        return _vec(msg.get("linear_acceleration")), _vec(msg.get("angular_velocity"))
    acc = _vec(msg.linear_acceleration, msg.linear_acceleration_covariance)
    gyro = _vec(msg.angular_velocity, msg.angular_velocity_covariance)
    return acc, gyro


def _truth(d: Mapping[str, Any]) -> FrameTruth:
    n = len(d["cam_from_obj"])
    return FrameTruth(
        cam_from_obj=np.asarray(d["cam_from_obj"], dtype=np.float64).reshape(n, 4, 4),
        graspable=np.asarray(d["graspable"], dtype=bool).reshape(n),
        visib_fract=np.asarray(d["visib_fract"], dtype=np.float64).reshape(n),
        up_cam=np.asarray(d["up_cam"], dtype=np.float64).reshape(3),
    )


def _rgb(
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


def _frame_id(msg: Any) -> str:
    h = getattr(msg, "header", None)
    return str(_get(h if h is not None else msg, "frame_id") or "")


def _tf_edges(msgs: Sequence[Any]) -> dict[tuple[str, str], F64]:
    """TFMessages -> {(parent, child): parent_from_child}; rotations are xyzw."""
    edges: dict[tuple[str, str], F64] = {}
    for msg in msgs:
        for t in msg.transforms:
            q = t.transform.rotation
            quat = np.array([q.x, q.y, q.z, q.w], dtype=np.float64)
            if not np.isfinite(quat).all() or np.linalg.norm(quat) < 1e-9:
                continue
            m = np.eye(4)
            m[:3, :3] = Rotation.from_quat(quat).as_matrix()  # scipy: scalar last
            tr = t.transform.translation
            m[:3, 3] = [tr.x, tr.y, tr.z]
            edges[(str(t.header.frame_id), str(t.child_frame_id))] = m
    return edges


def tf_lookup(edges: Mapping[tuple[str, str], F64], target: str, source: str) -> F64 | None:
    """``target_from_source`` through a TF tree (breadth first over both directions)."""
    neighbours: dict[str, list[tuple[str, F64]]] = {}
    for (parent, child), m in edges.items():
        neighbours.setdefault(parent, []).append((child, m))
        neighbours.setdefault(child, []).append((parent, invert(m)))
    found: dict[str, F64] = {target: np.eye(4)}  # frame -> target_from_frame
    queue = deque([target])
    while queue:
        frame = queue.popleft()
        if frame == source:
            return found[frame]
        for nxt, frame_from_nxt in neighbours.get(frame, []):
            if nxt not in found:
                found[nxt] = found[frame] @ frame_from_nxt
                queue.append(nxt)
    return None


def _camera_matrix(msg: Any) -> tuple[F64, tuple[int, int]] | None:
    """(K, (width, height)) of a CameraInfo / CameraCalibration, None when unusable."""
    k = np.asarray(_get(msg, "k", "K"), dtype=np.float64).reshape(-1)
    size = (int(_get(msg, "width") or 0), int(_get(msg, "height") or 0))
    if k.size != 9 or not np.isfinite(k).all() or k[0] <= 0 or k[4] <= 0:
        return None
    w, h = size
    if (w and not 0 < k[2] < w) or (h and not 0 < k[5] < h):
        return None  # the principal point outside the image it describes
    return k.reshape(3, 3), size


class _ImuCollector:
    """IMU samples waiting for their frame. United samples go in as they are; split topics
    are merged at the accel's times with the latest gyro no older than ``gyro_max_age_ns``
    (NaN otherwise); gyro alone (no accel topic) goes in at the gyro's times, acc NaN."""

    def __init__(self, *, split: bool, gyro_max_age_ns: int) -> None:
        self.split, self.gyro_max_age_ns = split, gyro_max_age_ns
        self._gyro: tuple[int, F64] | None = None
        self.clear()

    def clear(self) -> None:
        self._t: list[int] = []
        self._acc: list[F64] = []
        self._gyr: list[F64] = []

    def add(self, role: str, stamp: int, acc: F64, gyro: F64) -> None:
        if role == "gyro":
            if self.split:
                self._gyro = (stamp, gyro)
                return
            acc = np.full(3, np.nan)  # a gyro topic's acc fields are not a measurement
        if role == "accel":
            last = self._gyro
            fresh = last is not None and 0 <= stamp - last[0] <= self.gyro_max_age_ns
            gyro = last[1] if fresh and last is not None else np.full(3, np.nan)
        self._t.append(stamp)
        self._acc.append(acc)
        self._gyr.append(gyro)

    def take(self) -> ImuSamples:
        if not self._t:
            return ImuSamples.empty()
        out = ImuSamples(np.array(self._t, np.int64), np.array(self._acc), np.array(self._gyr))
        self.clear()
        return out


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
            self._tf = _tf_edges(tfs)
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
                stamp = _stamp_ns(msg)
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
            km = _camera_matrix(msg)
            if km is None:
                self._count(
                    "invalid_camera_info",
                    _stamp_ns(msg) or self._last_t,
                    f"{topic}: unusable camera matrix ignored (the last good one stays)",
                )
                return None
            return _Event(role, topic, km)
        if role in ("imu", "accel", "gyro"):
            frame_id = "" if isinstance(msg, dict) else str(msg.header.frame_id)
            if frame_id and role != "gyro":
                self._imu_frame = frame_id
            return _Event(role, topic, _imu_value(msg))
        if role == "truth":
            return _Event(role, topic, _truth(msg))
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
        imu = _ImuCollector(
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
                rgb, reason = _rgb(self._kinds.get(ev.topic), ev.value, self.max_pixels)
                if rgb is None:
                    why = reason.removeprefix("skipped_").replace("_", " ")
                    self._count(reason, stamp, f"{frame} skipped: {why}")
                    continue
                cam_k: F64 = k
                notes: tuple[str, ...] = ()
                if info_size[0] and info_size[1] and info_size != (rgb.shape[1], rgb.shape[0]):
                    scaled = _scaled_k(k, info_size, (rgb.shape[1], rgb.shape[0]))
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
                    calib = self._cam_from_imu(_frame_id(ev.value))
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


def _scaled_k(k: F64, info: tuple[int, int], image: tuple[int, int]) -> F64 | None:
    """K of a camera_info of size ``info`` for an image of size ``image`` (binned or
    resized, same aspect ratio); None when the aspect ratios differ by more than 1 %."""
    sx, sy = image[0] / info[0], image[1] / info[1]
    if abs(sx / sy - 1.0) > 0.01:
        return None
    out = k.copy()
    out[0, :] *= sx
    out[1, :] *= sy
    return out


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
