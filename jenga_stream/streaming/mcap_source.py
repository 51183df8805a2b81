"""Frames from MCAP logs: ROS 2 bags (cdr), Foxglove files (protobuf + JSON), our recordings.

Time is the header stamp (capture time), never the log time: messages are read in log-time
order (file order when the file has no index) and pass a reorder buffer that releases them
in stamp order once a stamp ``reorder_window_ns`` later has been seen — an IMU sample
logged after a later image still lands in the right frame. A frame then carries exactly
the IMU samples with previous yielded frame's stamp < t <= its stamp (samples of frames
skipped for a missing camera_info or an undecodable image move on to the next frame;
those before ``start_ns`` are dropped with their frame).

Separate accel/gyro topics (realsense-ros without ``unite_imu_method``) are merged at the
accel's times, each paired with the latest gyro sample no older than ``gyro_max_age_ns``
(NaN otherwise). The IMU's ``orientation`` is ignored (realsense writes zeros).

``cam_from_imu``: ``/jenga/calibration``, else ``/tf_static`` (image frame <- IMU frame,
quaternions xyzw), else identity with a note on every frame. K comes only from the
camera_info / CameraCalibration topic: a frame before the first one is skipped, not guessed.
Skips are counted by reason in :attr:`McapSource.stats`.
"""

from __future__ import annotations

import heapq
import itertools
import json
from collections import Counter, deque
from collections.abc import Callable, Generator, Iterable, Iterator, Mapping, Sequence
from contextlib import closing
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Generic, TypeVar

import cv2
import numpy as np
from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoders
from mcap_ros2.decoder import DecoderFactory as Ros2Decoders
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from jenga_stream.geometry import invert
from jenga_stream.streaming import topics as tp
from jenga_stream.streaming.frames import F64, CameraFrame, FrameTruth, ImuSamples

MAGIC = b"\x89MCAP0\r\n"
REORDER_WINDOW_NS = 500_000_000
GYRO_MAX_AGE_NS = 50_000_000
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

    def _pop(self) -> tuple[int, T]:
        stamp, _, _, item = heapq.heappop(self._heap)
        self.released = stamp
        return stamp, item


@dataclass(frozen=True)
class _Event:
    role: str  # "image", "info", "imu", "accel", "gyro", "truth"
    topic: str
    value: Any


# at equal stamps: what a frame needs (K, IMU, truth) before the image; gyro before accel
_PRIORITY = {"info": 0, "truth": 0, "gyro": 0, "imu": 0, "accel": 1, "image": 2}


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
        return int(_get(msg, "timestamp_ns", "t_ns") or 0)
    h = getattr(msg, "header", None)
    ts = getattr(h, "stamp", None) if h is not None else getattr(msg, "timestamp", None)
    if ts is None:
        return 0
    sec = _get(ts, "sec", "seconds") or 0
    nsec = _get(ts, "nanosec", "nsec", "nanos") or 0
    return int(sec) * 1_000_000_000 + int(nsec)


def _vec(v: Any, covariance: Any = None) -> F64:
    """geometry_msgs/Vector3 or a JSON list -> (3,); NaN when unknown (REP 145: cov[0] = -1)."""
    if covariance is not None and len(covariance) and covariance[0] == -1:
        return np.full(3, np.nan)
    if v is None:
        return np.full(3, np.nan)
    xs = v if isinstance(v, list) else [v.x, v.y, v.z]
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


def _rgb(role_kind: str | None, msg: Any) -> tuple[NDArray[np.uint8] | None, str]:
    """Decoded image -> (H, W, 3) RGB, or (None, skip reason)."""
    raw = msg.data
    data = (
        np.frombuffer(raw, dtype=np.uint8)
        if isinstance(raw, bytes | bytearray | memoryview)
        else np.asarray(raw, dtype=np.uint8)
    )
    if role_kind == "image_compressed":
        if "compresseddepth" in str(msg.format).lower():
            return None, f"skipped_unsupported_format:{msg.format}"
        try:
            bgr = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
        except cv2.error:
            bgr = None
        if bgr is None:
            return None, "skipped_undecodable_image"
        return np.array(bgr[..., ::-1], dtype=np.uint8, order="C"), ""
    enc = str(msg.encoding).lower()
    ch = {"rgb8": 3, "bgr8": 3, "mono8": 1}.get(enc)
    if ch is None:
        return None, f"skipped_unsupported_encoding:{msg.encoding}"
    h, w, step = int(msg.height), int(msg.width), int(msg.step) or int(msg.width) * ch
    if step < w * ch or data.size < step * h or h * w == 0:
        return None, "skipped_undecodable_image"
    img = data[: step * h].reshape(h, step)[:, : w * ch].reshape(h, w, ch)  # rows may be padded
    if enc == "mono8":
        img = np.repeat(img, 3, axis=2)
    elif enc == "bgr8":
        img = img[..., ::-1]
    return np.array(img, dtype=np.uint8, order="C"), ""  # a copy: never a view of the message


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
            fresh = last is not None and stamp - last[0] <= self.gyro_max_age_ns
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


class McapSource:
    """Iterate :class:`CameraFrame`s from an MCAP file (see the module docstring).

    ``topics``: the roles as given (no detection); ``topic_overrides``: ``--topics``
    strings or a parsed dict applied on top of detection. ``start_ns``/``end_ns``: absolute
    header stamps, both inclusive (:func:`time_range` converts seconds from the start).
    Unusable input (missing file, not an MCAP, no camera topic) raises ``ValueError``.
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
        self.stats: Counter[str] = Counter()
        #: why reading stopped early (truncated or corrupt file), else None
        self.read_error: str | None = None
        self._indexed, channels = self._read_channels()
        self.channels: list[tp.ChannelInfo] = channels
        overrides = (
            dict(topic_overrides)
            if isinstance(topic_overrides, Mapping)
            else tp.parse_topic_overrides(topic_overrides or [])
        )
        self.topics = tp.resolve_topics(channels, topics, overrides)
        self._kinds = {c.topic: c.kind for c in channels}
        #: /jenga/calibration as written (``cam_from_imu``, ``object``), or None
        self.calibration: dict[str, Any] | None = None
        self._tf: dict[tuple[str, str], F64] = {}
        self._imu_frame: str | None = None  # from the IMU messages' headers
        self._read_static()
        self._static_stats = self.stats.copy()

    # -- file access --------------------------------------------------------------------

    def _read_channels(self) -> tuple[bool, list[tp.ChannelInfo]]:
        """(has a chunk index, channels); a file without summary is scanned once."""
        with open(self.path, "rb") as f:
            try:
                summary = make_reader(f).get_summary()
            except Exception:  # truncated (a killed recorder) or a bad footer
                summary = None
            if summary is not None:
                infos = [
                    self._info(summary.schemas.get(c.schema_id), c)
                    for c in summary.channels.values()
                ]
                return bool(summary.chunk_indexes), infos
            seen = {ch.id: self._info(s, ch) for s, ch, _ in self._stream(f, count=False)}
            return False, list(seen.values())

    @staticmethod
    def _info(schema: Schema | None, channel: Channel) -> tp.ChannelInfo:
        return tp.ChannelInfo(
            channel.topic, schema.name if schema else "", channel.message_encoding
        )

    def _stream(self, f: IO[bytes], *, count: bool = True) -> Iterator[RawMessage]:
        """Every complete record in file order (memory: one chunk)."""
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        f.seek(0)
        try:
            for rec in StreamReader(f, skip_magic=False).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, Message) and rec.channel_id in channels:
                    ch = channels[rec.channel_id]
                    yield schemas.get(ch.schema_id), ch, rec
        except Exception as e:  # a truncated tail: keep what was complete
            if count:
                self.stats["file_truncated_or_corrupt"] = 1  # a flag: every pass sees it
                self.read_error = f"{type(e).__name__}: {e}"

    def _messages(self, f: IO[bytes], wanted: Sequence[str]) -> Iterator[RawMessage]:
        if not self._indexed:
            yield from (m for m in self._stream(f) if m[1].topic in wanted)
            return
        try:
            yield from make_reader(f).iter_messages(topics=list(wanted), log_time_order=True)
        except Exception as e:  # a corrupt chunk: stop there, say so, no traceback
            self.stats["file_truncated_or_corrupt"] = 1
            self.read_error = f"{type(e).__name__}: {e}"

    def _decoder(self) -> Callable[[Schema | None, Channel, bytes], Any]:
        ros, pb = Ros2Decoders(), ProtobufDecoders()
        cache: dict[int, Callable[[bytes], Any] | None] = {}

        def decode(schema: Schema | None, channel: Channel, data: bytes) -> Any:
            if channel.message_encoding == "json":
                return json.loads(data)
            if channel.id not in cache:
                enc = channel.message_encoding
                cache[channel.id] = ros.decoder_for(enc, schema) or pb.decoder_for(enc, schema)
            fn = cache[channel.id]
            if fn is None:
                raise ValueError(f"no decoder for {channel.message_encoding}")
            return fn(data)

        return decode

    def _read_static(self) -> None:
        wanted = [t for t in (tp.JENGA_CALIBRATION, tp.TF_STATIC) if t in self._kinds]
        if not wanted:
            return
        decode, tfs = self._decoder(), []
        with open(self.path, "rb") as f:
            for schema, channel, message in self._messages(f, wanted):
                try:
                    msg = decode(schema, channel, message.data)
                    if channel.topic == tp.TF_STATIC:
                        tfs.append(msg)
                    elif self.calibration is None:
                        self.calibration = msg if isinstance(msg, dict) else json.loads(msg.data)
                except Exception:
                    self.stats[f"undecodable:{channel.topic}"] += 1
        self._tf = _tf_edges(tfs)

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
        with open(self.path, "rb") as f:
            for schema, channel, message in self._messages(f, list(roles)):
                topic = channel.topic
                role = roles[topic]
                try:
                    msg = decode(schema, channel, message.data)
                    if role == "truth" and not isinstance(msg, dict):
                        msg = json.loads(msg.data)  # std_msgs/String in ROS 2 files
                    event = self._event(role, topic, msg)
                except Exception:
                    self.stats[f"undecodable:{topic}"] += 1
                    continue
                if event is None:
                    continue
                stamp = _stamp_ns(msg)
                if stamp == 0:  # no stamp at all: arrival time is the best there is
                    stamp = message.log_time
                    self.stats[f"stamp_from_log_time:{topic}"] += 1
                if not buffer.push(stamp, _PRIORITY[role], event):
                    self.stats[f"dropped_late:{topic}"] += 1
                yield from buffer.ready()
            yield from buffer.drain()

    def _event(self, role: str, topic: str, msg: Any) -> _Event | None:
        if role == "info":
            k = np.asarray(_get(msg, "k", "K"), dtype=np.float64)
            if k.size != 9 or not np.isfinite(k).all() or k[0] <= 0 or k[4] <= 0:
                self.stats["invalid_camera_info"] += 1
                return None
            size = (int(_get(msg, "width") or 0), int(_get(msg, "height") or 0))
            return _Event(role, topic, (k.reshape(3, 3), size))
        if role in ("imu", "accel", "gyro"):
            frame_id = "" if isinstance(msg, dict) else str(msg.header.frame_id)
            if frame_id and role != "gyro":
                self._imu_frame = frame_id
            return _Event(role, topic, _imu_value(msg))
        if role == "truth":
            return _Event(role, topic, _truth(msg))
        return _Event(role, topic, msg)

    # -- events to frames ---------------------------------------------------------------

    def first_stamp_ns(self) -> int | None:
        """The earliest stamp among the streams read (image, camera_info, IMU), or None."""
        stats, self.stats = self.stats, Counter()  # a peek: leave the counts alone
        try:
            with closing(self._events()) as events:
                for stamp, _ in events:
                    return stamp
            return None
        finally:
            self.stats = stats

    def _cam_from_imu(self, image_frame: str) -> tuple[F64, tuple[str, ...]]:
        if self.calibration is not None and "cam_from_imu" in self.calibration:
            return np.asarray(self.calibration["cam_from_imu"], dtype=np.float64).reshape(4, 4), ()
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
        for stamp, ev in events:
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
                if k is None:
                    self.stats["skipped_no_camera_info"] += 1
                    continue
                rgb, reason = _rgb(self._kinds.get(ev.topic), ev.value)
                if rgb is None:
                    self.stats[reason] += 1
                    continue
                if calib is None:  # static: resolved once the first frame's frame_id is known
                    calib = self._cam_from_imu(_frame_id(ev.value))
                cam_from_imu, notes = calib
                if info_size[0] and info_size != (rgb.shape[1], rgb.shape[0]):
                    notes = (
                        *notes,
                        f"camera_info is {info_size[0]}x{info_size[1]}, image "
                        f"{rgb.shape[1]}x{rgb.shape[0]}",
                    )
                samples = imu.take()
                self.stats["frames"] += 1
                self.stats["imu_samples"] += len(samples)
                yield CameraFrame(
                    index=i,
                    t_ns=stamp,
                    rgb=rgb,
                    camera_matrix=k.copy(),
                    cam_from_imu=cam_from_imu.copy(),
                    imu=samples,
                    truth=truth,
                    notes=notes,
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
