"""``jenga-stream recover BROKEN FIXED``: every complete message of a killed, cut or
damaged MCAP rewritten into a valid, indexed file with a summary, read back by the
standard reader; what was lost is said."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from fault_kit import (
    FaultRecorder,
    K,
    chunks,
    fault_log_fixture,  # noqa: F401 (the fault_log fixture)
    make_stream,
    write_ros2,
)
from mcap.reader import make_reader
from mcap.writer import Writer

from jenga_stream.cli import main
from jenga_stream.gravity import GravityEstimate
from jenga_stream.streaming.fake_pipeline import FakePipeline
from jenga_stream.streaming.frames import CameraFrame, ImuSamples
from jenga_stream.streaming.mcap import McapSource
from jenga_stream.streaming.record import FrameRecord
from recorders.mcap_sink import McapSink

pytestmark = pytest.mark.faults

Cap = pytest.CaptureFixture[str]


def _messages(path: Path) -> list[tuple[str, int, bytes]]:
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary() is not None
        return [
            (ch.topic, m.log_time, m.data)
            for _, ch, m in reader.iter_messages(log_time_order=False)
        ]


def _recover(capfd: Cap, broken: Path, fixed: Path) -> tuple[int, str, str]:
    capfd.readouterr()
    rc = main(["recover", str(broken), str(fixed)])
    cap = capfd.readouterr()
    return rc, cap.out, cap.err


def test_a_cut_recording_is_rewritten_whole(
    tmp_path: Path, capfd: Cap, fault_log: FaultRecorder
) -> None:
    s = make_stream(16)
    src = write_ros2(tmp_path / "in.mcap", s)
    idx = chunks(src)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(src.read_bytes()[: idx[-2].chunk_start_offset + 100])
    frames_cut = [f.t_ns for f in McapSource(cut)]
    rc, out, err = _recover(capfd, cut, tmp_path / "fixed.mcap")
    assert rc == 0 and "Traceback" not in err
    assert "indexed, with summary; verified" in out and "truncated" in out
    fixed = McapSource(tmp_path / "fixed.mcap")
    assert [f.t_ns for f in fixed] == frames_cut  # every frame the cut file still had
    assert fixed.read_error is None and not fixed.stats["file_truncated_or_corrupt"]
    original = {(t, lt) for t, lt, _ in _messages(src)}
    recovered = _messages(tmp_path / "fixed.mcap")
    assert {(t, lt) for t, lt, _ in recovered} <= original
    assert len(recovered) > 0.7 * len(original)
    fault_log.tried_only()


def test_a_killed_annotated_output_keeps_its_metadata(
    tmp_path: Path, capfd: Cap, fault_log: FaultRecorder
) -> None:
    """The sink's own output, as SIGKILL leaves it (copied while the writer is open)."""
    s = make_stream(30)
    pipe = FakePipeline()
    out = tmp_path / "out.mcap"
    snap = tmp_path / "killed.mcap"
    sink = McapSink(out, metadata={"source": "unit test"}, flush_s=0.0)  # a chunk per frame
    up = GravityEstimate.from_up(np.array([0.0, -1.0, 0.0]))
    written = []
    for i, (t, rgb) in enumerate(zip(s.stamps, s.rgbs, strict=True)):
        frame = CameraFrame(i, t, rgb, K, np.eye(4), ImuSamples.empty())
        sink.write(FrameRecord(frame, up, pipe(rgb, K, up), {}))
        written.append(t)
        if i == 19:
            shutil.copyfile(out, snap)
    sink.close()
    rc, text, _ = _recover(capfd, snap, tmp_path / "fixed.mcap")
    assert rc == 0 and "input unfinished: truncated" in text
    with open(tmp_path / "fixed.mcap", "rb") as f:
        reader = make_reader(f)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        results = [
            json.loads(m.data)["t_ns"]
            for _, _, m in reader.iter_messages(topics=["/pipeline/result"])
        ]
    assert meta["jenga-stream"]["source"] == "unit test"
    assert results == written[: len(results)] and len(results) >= 19  # flushed every frame
    fault_log.tried_only()


def test_a_complete_file_comes_back_identical(tmp_path: Path, capfd: Cap) -> None:
    path = tmp_path / "whole.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start("x", "unit test")
        sid = w.register_schema("s", "jsonschema", b"{}")
        cid = w.register_channel("/a", "json", sid)
        raw = w.register_channel("/raw", "bytes", 0)  # schemaless
        for i in range(50):
            w.add_message(cid, log_time=i, data=json.dumps({"i": i}).encode(), publish_time=i)
            w.add_message(raw, log_time=i, data=bytes([i]) * 10, publish_time=i)
        w.add_metadata("m", {"k": "v"})
        w.add_attachment(1, 2, "calib.yaml", "text/yaml", b"a: 1\n")
        w.finish()
    rc, out, _ = _recover(capfd, path, tmp_path / "again.mcap")
    assert rc == 0 and "complete (it was closed properly)" in out
    assert sorted(_messages(path)) == sorted(_messages(tmp_path / "again.mcap"))
    with open(tmp_path / "again.mcap", "rb") as f:
        reader = make_reader(f)
        assert [a.name for a in reader.iter_attachments()] == ["calib.yaml"]
        assert [m.metadata for m in reader.iter_metadata()] == [{"k": "v"}]
        assert reader.get_header().library.endswith("jenga-stream recover")


def test_damage_is_skipped_and_reported(
    tmp_path: Path, capfd: Cap, fault_log: FaultRecorder
) -> None:
    s = make_stream(16)
    src = write_ros2(tmp_path / "in.mcap", s, compression="none")
    idx = chunks(src)
    data = bytearray(src.read_bytes())
    data[idx[4].chunk_start_offset + idx[4].chunk_length - 30] ^= 0xFF  # CRC mismatch
    at = idx[8].chunk_start_offset
    data = data[:at] + bytearray(b"\x00garbage" * 100) + data[at:]
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data[: len(data) - 200]))  # and no footer
    rc, out, err = _recover(capfd, bad, tmp_path / "fixed.mcap")
    assert rc == 0 and "Traceback" not in err
    assert "crc_mismatch 1" in out and "bad_record:opcode" in out
    fixed = McapSource(tmp_path / "fixed.mcap")
    got = {f.t_ns for f in fixed}
    assert len(got) >= len(s.stamps) - 4 and fixed.read_error is None
    fault_log.tried_only()
