"""Damaged MCAP files: truncated, CRC mismatch, absurd lengths, garbage, unknown schemas,
undecodable and oversize messages, no usable camera. Each is replayed through the CLI;
every frame outside the damage must be processed and in both outputs."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from fault_kit import (
    FaultRecorder,
    K,
    assert_clean_exit,
    chunks,
    fault_log_fixture,  # noqa: F401 (the fault_log fixture)
    make_stream,
    replay,
    rewrite,
    stamps_in,
    write_ros2,
)
from mcap.stream_reader import StreamReader
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoders

from jenga_stream.streaming import images
from jenga_stream.streaming import topics as tp
from jenga_stream.streaming.frames import CameraFrame, ImuSamples
from jenga_stream.streaming.mcap import source as ms
from jenga_stream.streaming.mcap.records import Limits
from recorders import ros2_msgs as rm
from recorders.input_recorder import InputRecorder

pytestmark = pytest.mark.faults

Cap = pytest.CaptureFixture[str]
Patch = pytest.MonkeyPatch


def test_truncated_mid_chunk_reads_to_the_last_complete_record(
    tmp_path: Path, capfd: Cap, monkeypatch: Patch, fault_log: FaultRecorder
) -> None:
    s = make_stream(16)
    src = write_ros2(tmp_path / "in.mcap", s)
    idx = chunks(src)
    j = len(idx) // 2
    cut = idx[j].chunk_start_offset + idx[j].chunk_length // 2  # inside chunk j
    broken = tmp_path / "cut.mcap"
    broken.write_bytes(src.read_bytes()[:cut])
    res = replay(tmp_path, broken, capfd, monkeypatch)
    before = set().union(*(stamps_in(src, c, s) for c in idx[:j]))
    assert 0 < len(before) < len(s.stamps)
    fault_log.check(res, before)
    assert res.processed <= set(s.stamps)
    # the warning says how much was recovered, and where reading stopped
    assert "warning: truncated" in res.err and "up to the last complete record" in res.err
    assert f"byte {idx[j].chunk_start_offset} of {cut}" in res.err
    assert "messages in" in res.err
    assert res.saw("truncated")


def test_unfinished_chunk_of_a_killed_writer(
    tmp_path: Path, capfd: Cap, monkeypatch: Patch, fault_log: FaultRecorder
) -> None:
    """foxglove-sdk streams a chunk with placeholder lengths until it ends: the file as a
    SIGKILL leaves it is copied while the writer is still open."""
    s = make_stream(24)
    src = tmp_path / "live.mcap"
    snap = tmp_path / "killed.mcap"
    rec = InputRecorder(src, "foxglove", chunk_size=4096, object_source={})
    for i, (t, rgb) in enumerate(zip(s.stamps, s.rgbs, strict=True)):
        sel = (s.imu_t > (s.stamps[i - 1] if i else 0)) & (s.imu_t <= t)
        rec.write(
            CameraFrame(i, t, rgb, K, np.eye(4), ImuSamples(s.imu_t[sel], s.acc[sel], s.gyro[sel]))
        )
        if i == 17:
            shutil.copyfile(src, snap)
    rec.close()
    # the oracle: mcap's own stream reader, which stops at the first incomplete chunk
    pb, oracle = ProtobufDecoders(), set()
    schemas, channels = {}, {}
    with open(snap, "rb") as f:
        try:
            for r in StreamReader(f).records:
                name = type(r).__name__
                if name == "Schema":
                    schemas[r.id] = r
                elif name == "Channel":
                    channels[r.id] = r
                elif name == "Message" and channels[r.channel_id].topic == tp.FG_IMAGE:
                    ch = channels[r.channel_id]
                    msg = pb.decoder_for(ch.message_encoding, schemas[ch.schema_id])(r.data)
                    oracle.add(msg.timestamp.seconds * 1_000_000_000 + msg.timestamp.nanos)
        except Exception:  # the placeholder length: where mcap's reader gives up
            pass
    assert oracle, "the snapshot holds no complete chunk"
    res = replay(tmp_path, snap, capfd, monkeypatch)
    fault_log.check(res, oracle)
    assert "never finished" in res.err


@pytest.mark.parametrize("where", ["outer", "inner"])
def test_absurd_record_length_is_skipped(
    tmp_path: Path, capfd: Cap, monkeypatch: Patch, fault_log: FaultRecorder, where: str
) -> None:
    s = make_stream(16)
    src = write_ros2(tmp_path / "in.mcap", s, compression="none")
    idx = chunks(src)
    j = len(idx) // 2
    data = bytearray(src.read_bytes())
    at = idx[j].chunk_start_offset
    if where == "outer":  # the chunk's own length: 2^40 bytes
        data[at + 1 : at + 9] = (1 << 40).to_bytes(8, "little")
    else:  # its first record's length, CRC cleared so that only the length is wrong
        comp_len = int.from_bytes(data[at + 9 + 28 : at + 9 + 32], "little")
        records = at + 9 + 32 + comp_len + 8
        data[at + 9 + 24 : at + 9 + 28] = bytes(4)  # uncompressed_crc = 0: not checked
        data[records + 1 : records + 9] = (1 << 50).to_bytes(8, "little")
    bad = tmp_path / f"absurd_{where}.mcap"
    bad.write_bytes(bytes(data))
    res = replay(tmp_path, bad, capfd, monkeypatch)
    lost = stamps_in(src, idx[j], s)
    good = set(s.stamps) - lost
    assert any(t > max(lost) for t in good) and any(t < min(lost) for t in good)
    fault_log.check(res, good)
    assert res.saw("absurd record length")
    assert "absurd_record_length" in res.out  # the input counters


def test_crc_mismatch_skips_one_chunk(
    tmp_path: Path, capfd: Cap, monkeypatch: Patch, fault_log: FaultRecorder
) -> None:
    s = make_stream(16)
    src = write_ros2(tmp_path / "in.mcap", s, compression="none")
    idx = chunks(src)
    j = len(idx) // 2
    data = bytearray(src.read_bytes())
    mid = idx[j].chunk_start_offset + idx[j].chunk_length - 20  # inside the last message
    data[mid] ^= 0xFF
    bad = tmp_path / "crc.mcap"
    bad.write_bytes(bytes(data))
    res = replay(tmp_path, bad, capfd, monkeypatch)
    good = set(s.stamps) - stamps_in(src, idx[j], s)
    fault_log.check(res, good)
    assert "crc_mismatch 1" in res.out
    assert res.saw("crc mismatch")


def test_garbage_between_chunks_loses_nothing(
    tmp_path: Path, capfd: Cap, monkeypatch: Patch, fault_log: FaultRecorder
) -> None:
    s = make_stream(16)
    src = write_ros2(tmp_path / "in.mcap", s)
    idx = chunks(src)
    at = idx[len(idx) // 2].chunk_start_offset
    data = src.read_bytes()
    junk = np.random.default_rng(1).integers(0, 256, 3000, dtype=np.uint8).tobytes()
    bad = tmp_path / "junk.mcap"
    bad.write_bytes(data[:at] + junk + data[at:])  # the footer's offsets now point wrong
    res = replay(tmp_path, bad, capfd, monkeypatch)
    fault_log.check(res, s.stamps)
    assert "resync_bytes" in res.out


def test_unknown_schema_and_missing_schema_are_counted(
    tmp_path: Path, capfd: Cap, monkeypatch: Patch, fault_log: FaultRecorder
) -> None:
    """The IMU's schema is in an encoding nobody decodes; another channel points at a
    schema that does not exist. Frames go on, vision-only."""
    s = make_stream(12)
    clean = write_ros2(tmp_path / "clean.mcap", s)
    bad = tmp_path / "schemas.mcap"
    rewrite(
        clean,
        bad,
        lambda topic, k, data: data,
        schema=lambda sc: (sc.name, "ros1msg", sc.data) if sc.name == rm.IMU else None,
        extra_channel=("/camera/camera/depth/image_rect_raw", "cdr", 99),
    )
    res = replay(tmp_path, bad, capfd, monkeypatch)
    fault_log.check(res, s.stamps)
    assert f"unknown_schema:{tp.RS_IMU} {len(s.imu_t)}" in res.out
    assert res.saw("unknown_schema")
    recs = [res.results[t] for t in s.stamps]
    assert not any(r["gravity"]["valid"] for r in recs)
    assert all(r["mode"] == "vision_only" and r["picks"] for r in recs)


def test_undecodable_messages_are_skipped(
    tmp_path: Path, capfd: Cap, monkeypatch: Patch, fault_log: FaultRecorder
) -> None:
    s = make_stream(12)
    clean = write_ros2(tmp_path / "clean.mcap", s)

    def cut(topic: str, k: int, data: bytes) -> bytes:
        if (topic, k) in ((tp.RS_COLOR_COMPRESSED, 5), (tp.RS_COLOR_INFO, 3)) or (
            topic == tp.RS_IMU and 40 <= k < 50
        ):
            return data[:10]  # a header cut short: the string length runs past the end
        return data

    bad = rewrite(clean, tmp_path / "undecodable.mcap", cut)
    res = replay(tmp_path, bad, capfd, monkeypatch)
    fault_log.check(res, set(s.stamps) - {s.stamps[5]})
    for counter in (
        f"undecodable:{tp.RS_COLOR_COMPRESSED} 1",
        f"undecodable:{tp.RS_COLOR_INFO} 1",
        f"undecodable:{tp.RS_IMU} 10",
    ):
        assert counter in res.out
    assert res.saw("does not decode")


def test_oversize_messages_and_images_are_refused_before_decoding(
    tmp_path: Path, capfd: Cap, monkeypatch: Patch, fault_log: FaultRecorder
) -> None:
    s = make_stream(12)

    def big(i: int, msg: dict, log: int) -> list[tuple[dict, int]] | None:
        if i == 4:  # 300 kB of padding after the JPEG: over the (test's) 100 kB cap
            return [({**msg, "data": msg["data"] + bytes(300_000)}, log)]
        if i == 7:  # a header that claims 60000 x 60000 pixels
            data = bytearray(msg["data"])
            sof = data.find(b"\xff\xc0")
            data[sof + 5 : sof + 9] = (60000).to_bytes(2, "big") * 2
            return [({**msg, "data": bytes(data)}, log)]
        return None

    src = write_ros2(tmp_path / "big.mcap", s, image=big, chunk_size=1 << 20)
    monkeypatch.setattr(ms, "Limits", lambda: Limits(max_message_bytes=100_000))
    opened: list[tuple[int, int]] = []
    real_open = images.Image.open

    def spy(fp, *a, **kw):  # type: ignore[no-untyped-def]
        im = real_open(fp, *a, **kw)
        opened.append(im.size)
        return im

    monkeypatch.setattr(images.Image, "open", spy)
    res = replay(tmp_path, src, capfd, monkeypatch)
    fault_log.check(res, set(s.stamps) - {s.stamps[4], s.stamps[7]})
    assert f"oversize_message:{tp.RS_COLOR_COMPRESSED} 1" in res.out
    assert "skipped_oversize_image 1" in res.out
    assert len(opened) == len(s.stamps) - 2 and (60000, 60000) not in opened
    assert res.saw("size cap") and res.saw("oversize image")


def test_no_camera_topic_is_an_error_listing_the_topics(
    tmp_path: Path, capfd: Cap, monkeypatch: Patch, fault_log: FaultRecorder
) -> None:
    s = make_stream(4)
    imu_only = write_ros2(
        tmp_path / "imu_only.mcap", s, image=lambda i, m, lt: [], info=lambda i, m, lt: []
    )
    no_info = write_ros2(tmp_path / "no_info.mcap", s, with_info=False)
    for src, why in ((imu_only, "no camera image topic"), (no_info, "no camera_info topic")):
        res = replay(tmp_path, src, capfd, monkeypatch)
        assert_clean_exit(res, 2)
        assert why in res.err and "Topics in this file:" in res.err
        assert f"{tp.RS_IMU}  [sensor_msgs/msg/Imu, cdr]" in res.err
        assert "--topics image=" in res.err and res.err.count("error:") == 1
    fault_log.tried_only(2)


def test_a_file_with_no_usable_frame_ends_with_an_error(
    tmp_path: Path, capfd: Cap, monkeypatch: Patch, fault_log: FaultRecorder
) -> None:
    s = make_stream(5)
    src = write_ros2(
        tmp_path / "all_bad.mcap",
        s,
        image=lambda i, m, lt: [({**m, "data": b"\x00" * 64}, lt)],
    )
    res = replay(tmp_path, src, capfd, monkeypatch)
    assert_clean_exit(res, 2)
    assert "no usable frame" in res.err and "skipped_unsupported_format:jpeg 5" in res.err
    assert res.results == {} and res.saw("unsupported format")  # finalised, and it says why
    fault_log.tried_only()
