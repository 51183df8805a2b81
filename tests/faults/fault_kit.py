"""Shared by the fault-injection tests: recordings built in code, faults injected into
messages or bytes, ``jenga-stream replay`` run in-process with the stand-in pipeline,
the outputs (annotated MCAP, .rrd) read back, and the suite's tally (the ``fault_log``
fixture; each test module imports it and is marked ``faults``, so ``pytest -m faults``
runs the suite alone). Any run that used it ends with the line
"fault injection: N bad inputs tried, N faults survived, 0 good frames lost".

A recording is a ROS 2 bag as realsense-ros would give (cdr; colour JPEG or raw rgb8,
camera_info with every image, a united 200 Hz IMU at rest, /tf_static), written in
log-time order with small chunks so that byte-level faults hit one chunk of many.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pyarrow as pa
import pytest
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType
from mcap.writer import Writer as RawWriter
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoders
from mcap_ros2.writer import Writer
from rerun.chunk import RrdReader

from jenga_stream.cli import main
from jenga_stream.cli import stream as cli_stream
from jenga_stream.streaming import topics as tp
from jenga_stream.streaming.fake_pipeline import FakePipeline
from recorders import ros2_msgs as rm

T0 = 1_700_000_000_123_456_789
W, H = 64, 48
K = np.array([[52.0, 0.0, 31.5], [0.0, 51.0, 23.5], [0.0, 0.0, 1.0]])
IMAGE_DELAY_NS = 30_000_000  # log time = stamp + transport delay, as rosbag2 records
IMU_DELAY_NS = 2_000_000
UP_IMU = np.array([0.0, -1.0, 0.0])  # at rest, camera level: specific force up = -y

Msg = dict[str, Any]
#: a hook gets (frame index or sample index, message) and returns what to write instead:
#: [(message, log_time)] (several: duplicates; none: dropped); None keeps it as it is
Hook = Callable[[int, Msg, int], list[tuple[Msg, int]] | None]


@dataclass
class Stream:
    stamps: list[int]
    rgbs: list[np.ndarray]
    imu_t: np.ndarray
    acc: np.ndarray
    gyro: np.ndarray


def smooth_image(rng: np.random.Generator, w: int = W, h: int = H) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    ph = rng.uniform(0, 2 * np.pi, 3)
    img = np.stack([128 + 80 * np.sin(xx / 9 + yy / 13 + p) for p in ph], axis=-1)
    return np.clip(img, 0, 255).astype(np.uint8)


def make_stream(n: int = 16, *, fps: float = 30.0, seed: int = 0, imu_hz: float = 200) -> Stream:
    rng = np.random.default_rng(seed)
    dt = round(1e9 / fps)
    stamps = [T0 + i * dt for i in range(n)]
    imu_t = np.arange(T0 - 100_000_000, stamps[-1] + 1, round(1e9 / imu_hz), dtype=np.int64)
    acc = UP_IMU * 9.81 + rng.normal(0, 0.02, (len(imu_t), 3))
    gyro = rng.normal(0, 0.002, (len(imu_t), 3))
    return Stream(stamps, [smooth_image(rng) for _ in stamps], imu_t, acc, gyro)


def jpeg(rgb: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".jpg", rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 90])
    assert ok
    return buf.tobytes()


def write_ros2(
    path: Path,
    s: Stream,
    *,
    compressed: bool = True,
    chunk_size: int = 4096,
    compression: str = "zstd",
    image: Hook | None = None,
    info: Hook | None = None,
    imu: Hook | None = None,
    with_imu: bool = True,
    with_info: bool = True,
    extra: Iterable[tuple[str, str, Msg, int]] = (),
) -> Path:
    """The stream as a realsense-like bag; ``extra``: (topic, datatype, message, log_time)."""
    rows: list[tuple[int, int, str, str, Msg]] = []
    seq = 0

    def add(topic: str, datatype: str, hook: Hook | None, i: int, msg: Msg, log: int) -> None:
        nonlocal seq
        out = None if hook is None else hook(i, msg, log)
        for m, lt in [(msg, log)] if out is None else out:
            rows.append((lt, seq, topic, datatype, m))
            seq += 1

    t_first = min(s.stamps[0], int(s.imu_t[0]))
    edge = rm.transform_stamped(t_first, tp.RS_COLOR_FRAME, tp.RS_IMU_FRAME, np.eye(4))
    tfm = rm.tf_message([edge])
    rows.append((t_first, -1, tp.TF_STATIC, rm.TF_MESSAGE, tfm))
    if with_imu:
        for j, (t, a, g) in enumerate(zip(s.imu_t, s.acc, s.gyro, strict=True)):
            msg = rm.imu(int(t), tp.RS_IMU_FRAME, acc=a, gyro=g)
            add(tp.RS_IMU, rm.IMU, imu, j, msg, int(t) + IMU_DELAY_NS)
    for i, (t, rgb) in enumerate(zip(s.stamps, s.rgbs, strict=True)):
        log = t + IMAGE_DELAY_NS
        if with_info:
            msg = rm.camera_info(t, tp.RS_COLOR_FRAME, K, width=W, height=H)
            add(tp.RS_COLOR_INFO, rm.CAMERA_INFO, info, i, msg, log)
        if compressed:
            msg = rm.compressed_image(t, tp.RS_COLOR_FRAME, jpeg(rgb), "jpeg")
            add(tp.RS_COLOR_COMPRESSED, rm.COMPRESSED_IMAGE, image, i, msg, log)
        else:
            add(tp.RS_COLOR_IMAGE, rm.IMAGE, image, i, rm.image(t, tp.RS_COLOR_FRAME, rgb), log)
    for topic, datatype, msg, log in extra:
        rows.append((log, seq, topic, datatype, msg))
        seq += 1
    kind = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=chunk_size, compression=kind[compression])
        schemas = {dt: w.register_msgdef(dt, rm.msgdef(dt)) for dt in rm.DATATYPES}
        for log, _, topic, datatype, msg in sorted(rows, key=lambda r: (r[0], r[1])):
            w.write_message(topic, schemas[datatype], msg, log_time=log, publish_time=log)
        w.finish()
    return path


def rewrite(
    src: Path,
    dst: Path,
    mutate: Callable[[str, int, bytes], bytes | None],
    *,
    schema: Callable[[Any], tuple[str, str, bytes] | None] | None = None,
    extra_channel: tuple[str, str, int] | None = None,
) -> Path:
    """A copy of ``src`` with each message's bytes replaced by ``mutate(topic, k, data)``
    (k counts the topic's messages; None drops it). ``schema``: (name, encoding, data) to
    register instead of a schema (None: as it was); ``extra_channel``: (topic, encoding,
    schema id) of a channel with one message, whatever that schema id means."""
    counts: dict[str, int] = {}
    with open(src, "rb") as f, open(dst, "wb") as g:
        reader = make_reader(f)
        w = RawWriter(g, chunk_size=4096, compression=CompressionType.NONE)
        w.start("ros2", "fault_kit")
        sids: dict[int, int] = {}
        cids: dict[int, int] = {}
        if extra_channel is not None:
            topic, enc, sid = extra_channel
            extra = w.register_channel(topic, enc, sid)
            w.add_message(extra, T0, b"\x00\x01\x00\x00", T0)
        for sc, channel, message in reader.iter_messages(log_time_order=True):
            if sc is not None and sc.id not in sids:
                given = schema(sc) if schema else None
                name, enc, data = given or (sc.name, sc.encoding, sc.data)
                sids[sc.id] = w.register_schema(name, enc, data)
            if channel.id not in cids:
                cids[channel.id] = w.register_channel(
                    channel.topic, channel.message_encoding, sids.get(channel.schema_id, 0)
                )
            k = counts.get(channel.topic, 0)
            counts[channel.topic] = k + 1
            out = mutate(channel.topic, k, message.data)
            if out is not None:
                w.add_message(cids[channel.id], message.log_time, out, message.publish_time)
        w.finish()
    return dst


def chunks(path: Path) -> list[Any]:
    """The file's chunk indexes (offset, length, message times), in file order."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)


def stamps_in(path: Path, ci: Any, s: Stream) -> set[int]:
    """Stamps of the images whose message lies in the chunk of index ``ci`` (read with
    mcap's own reader: the oracle)."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        assert summary is not None
        f.seek(ci.chunk_start_offset)
        chunk = next(iter(StreamReader(f, skip_magic=True, emit_chunks=True).records))
    assert isinstance(chunk, Chunk)
    image_topics = (tp.RS_COLOR_COMPRESSED, tp.RS_COLOR_IMAGE)
    by_log = {t + IMAGE_DELAY_NS: t for t in s.stamps}
    return {
        by_log[r.log_time]
        for r in breakup_chunk(chunk)
        if isinstance(r, McapMessage) and summary.channels[r.channel_id].topic in image_topics
    }


# -- running the CLI and reading its outputs ---------------------------------------------


@dataclass
class Outcome:
    rc: int
    out: str
    err: str
    results: dict[int, dict[str, Any]] = field(default_factory=dict)  # t_ns -> result record
    mcap_images: set[int] = field(default_factory=set)
    diagnostics: list[str] = field(default_factory=list)  # /diagnostics of the MCAP
    rrd_images: set[int] = field(default_factory=set)
    rrd_log: list[str] = field(default_factory=list)
    summary: dict[str, Any] = field(default_factory=dict)

    @property
    def processed(self) -> set[int]:
        return {t for t, r in self.results.items() if not r["skipped"]}

    def saw(self, text: str) -> bool:
        """Whether a diagnostic containing ``text`` reached both sinks."""
        return any(text in d for d in self.diagnostics) and any(text in d for d in self.rrd_log)


def replay(
    tmp_path: Path,
    src: Path,
    capfd: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    *extra: str,
    pipeline: Any = None,
) -> Outcome:
    """``jenga-stream replay SRC --rrd --mcap --summary`` in-process, stand-in pipeline."""
    fake = pipeline or FakePipeline()
    monkeypatch.setattr(cli_stream, "_pipeline", lambda args, selection: fake)
    out_dir = tmp_path / f"out_{src.stem}"
    mcap, rrd, summary = out_dir / "out.mcap", out_dir / "out.rrd", out_dir / "summary.json"
    capfd.readouterr()
    args = ["replay", str(src), "--mcap", str(mcap), "--rrd", str(rrd)]
    rc = main([*args, "--summary", str(summary), "--no-progress", *extra])
    cap = capfd.readouterr()
    res = Outcome(rc, cap.out, cap.err)
    if mcap.exists():
        res.results, res.mcap_images, res.diagnostics = read_mcap(mcap)
    if rrd.exists():
        res.rrd_images, res.rrd_log = read_rrd(rrd)
    if summary.exists():
        res.summary = json.loads(summary.read_text())
    return res


def read_mcap(path: Path) -> tuple[dict[int, dict[str, Any]], set[int], list[str]]:
    """(result records by t_ns, image stamps, diagnostics) of an annotated MCAP; it must
    have a summary (finalised)."""
    results: dict[int, dict[str, Any]] = {}
    images: set[int] = set()
    logs: list[str] = []
    pb = ProtobufDecoders()
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary() is not None, f"{path} has no summary"
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            if channel.topic == "/pipeline/result":
                rec = json.loads(message.data)
                results[int(rec["t_ns"])] = rec
            elif channel.topic == "/camera/image":
                images.add(int(message.log_time))
            elif channel.topic == "/diagnostics":
                decode = pb.decoder_for(channel.message_encoding, schema)
                assert decode is not None
                logs.append(str(decode(message.data).message))
    return results, images, logs


def read_rrd(path: Path) -> tuple[set[int], list[str]]:
    """(camera/image sensor_time stamps, log lines) of an .rrd."""
    images: set[int] = set()
    lines: list[str] = []
    for ch in RrdReader(path).stream():
        rb: pa.RecordBatch = ch.to_record_batch()
        if ch.entity_path == "/camera/image" and "sensor_time" in rb.schema.names:
            images.update(rb.column("sensor_time").cast(pa.int64()).to_pylist())
        elif ch.entity_path.startswith("/log") and "TextLog:text" in rb.schema.names:
            lines += [t[0] for t in rb.column("TextLog:text").to_pylist() if t]
    return images, lines


def assert_clean_exit(res: Outcome, rc: int = 0) -> None:
    assert "Traceback" not in res.err, res.err
    assert "Traceback" not in res.out, res.out
    assert res.rc == rc, (res.rc, res.err[-2000:])


def frames_lost(res: Outcome, good: Iterable[int]) -> int:
    """Good frames missing from either output (processed in the MCAP, imaged in the .rrd)."""
    good = set(good)
    return len(good - res.processed) + len(good - res.rrd_images)


# -- the suite's summary line -------------------------------------------------------------


@dataclass
class FaultLog:
    """Totals over the session: bad inputs tried, survived (their test passed), good
    frames lost. Printed at the end of the run by :class:`FaultSummary`."""

    tried: int = 0
    survived: int = 0
    lost: int = 0


LOG = FaultLog()


class FaultSummary:
    """A plugin registered by the first ``fault_log`` fixture (no conftest here: a second
    ``conftest`` module would shadow the root one that other tests import from)."""

    @pytest.hookimpl(wrapper=True)
    def pytest_runtest_makereport(self, item: pytest.Item, call: Any) -> Any:
        report = yield
        if report.when == "call":
            item.stash[_PASSED] = report.passed
        return report

    def pytest_terminal_summary(self, terminalreporter: Any) -> None:
        if LOG.tried:
            terminalreporter.write_line(
                f"fault injection: {LOG.tried} bad inputs tried, {LOG.survived} faults "
                f"survived, {LOG.lost} good frames lost"
            )


_PASSED = pytest.StashKey[bool]()


class FaultRecorder:
    def __init__(self, name: str) -> None:
        self.name = name
        self.inputs = 0

    def check(self, res: Outcome, good: Iterable[int], *, rc: int = 0) -> None:
        """One bad input: a clean exit with ``rc``, and every good frame in both outputs."""
        good = set(good)
        self.inputs += 1
        LOG.tried += 1
        LOG.lost += frames_lost(res, good)
        assert_clean_exit(res, rc)
        assert good <= res.processed, sorted(good - res.processed)
        assert good <= res.rrd_images, sorted(good - res.rrd_images)
        assert good <= res.mcap_images, sorted(good - res.mcap_images)

    def tried_only(self, n: int = 1) -> None:
        """Bad inputs whose outcome the test checks itself (no frames involved)."""
        self.inputs += n
        LOG.tried += n


@pytest.fixture(name="fault_log")
def fault_log_fixture(request: pytest.FixtureRequest) -> Iterator[FaultRecorder]:
    """Counts the test's bad inputs; they are "survived" if the test passes."""
    pm = request.config.pluginmanager
    if not pm.has_plugin("fault-summary"):
        pm.register(FaultSummary(), "fault-summary")
    rec = FaultRecorder(request.node.name)
    yield rec
    if request.node.stash.get(_PASSED, False):
        LOG.survived += rec.inputs
