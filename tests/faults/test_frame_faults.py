"""Bad frames: corrupt or truncated JPEG/PNG, wrong or unsupported encodings, zero-size and
enormous images, missing or inconsistent camera_info, stamps out of order, duplicated or
jumping. The bad frame is skipped (or handled), counted, and its diagnostic reaches both
sinks; every other frame is processed and in both outputs."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from fault_kit import (
    FaultRecorder,
    K,
    Msg,
    fault_log_fixture,  # noqa: F401 (the fault_log fixture)
    make_stream,
    replay,
    write_ros2,
)
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoders

from jenga_stream.streaming import topics as tp

pytestmark = pytest.mark.faults

Cap = pytest.CaptureFixture[str]
Patch = pytest.MonkeyPatch
BAD = 5  # the frame that gets the fault


def _png(rgb: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", rgb[..., ::-1])
    assert ok
    return buf.tobytes()


def _corrupt(kind: str, jpeg: bytes, rgb: np.ndarray) -> tuple[bytes, str]:
    if kind == "jpeg_truncated":
        return jpeg[: len(jpeg) // 2], "jpeg"
    if kind == "jpeg_broken_header":
        return jpeg[:3] + bytes(60) + jpeg[63:], "jpeg"
    png = _png(rgb)
    if kind == "png_truncated":
        return png[: len(png) // 2], "png"
    if kind == "png_bad_crc":
        return png[:60] + bytes([png[60] ^ 0xFF]) + png[61:], "png"
    return bytes(np.random.default_rng(0).integers(0, 256, 400, dtype=np.uint8)), "jpeg"


@pytest.mark.parametrize(
    ("kind", "counter"),
    [
        ("jpeg_truncated", "skipped_corrupt_image"),
        ("jpeg_broken_header", "skipped_corrupt_image"),
        ("png_truncated", "skipped_corrupt_image"),
        ("png_bad_crc", "skipped_corrupt_image"),
        ("random_bytes", "skipped_unsupported_format:jpeg"),
    ],
)
def test_corrupt_compressed_image(
    tmp_path: Path,
    capfd: Cap,
    monkeypatch: Patch,
    fault_log: FaultRecorder,
    kind: str,
    counter: str,
) -> None:
    s = make_stream(10)

    def hook(i: int, msg: Msg, log: int) -> list[tuple[Msg, int]] | None:
        if i != BAD:
            return None
        data, fmt = _corrupt(kind, msg["data"], s.rgbs[i])
        return [({**msg, "data": data, "format": fmt}, log)]

    res = replay(tmp_path, write_ros2(tmp_path / f"{kind}.mcap", s, image=hook), capfd, monkeypatch)
    fault_log.check(res, set(s.stamps) - {s.stamps[BAD]})
    assert f"{counter} 1" in res.out
    assert res.saw(f"frame {BAD} (stamp {s.stamps[BAD]}) skipped")
    assert "Corrupt JPEG" not in res.err and "libpng" not in res.err  # no decoder noise


def test_a_png_frame_among_jpegs_is_fine(
    tmp_path: Path, capfd: Cap, monkeypatch: Patch, fault_log: FaultRecorder
) -> None:
    s = make_stream(6)

    def hook(i: int, msg: Msg, log: int) -> list[tuple[Msg, int]] | None:
        # a PNG labelled "jpeg": the bytes decide
        return [({**msg, "data": _png(s.rgbs[i])}, log)] if i == 2 else None

    res = replay(tmp_path, write_ros2(tmp_path / "png.mcap", s, image=hook), capfd, monkeypatch)
    fault_log.check(res, s.stamps)


def test_raw_encodings_wrong_unsupported_and_converted(
    tmp_path: Path, capfd: Cap, monkeypatch: Patch, fault_log: FaultRecorder
) -> None:
    s = make_stream(12)

    def hook(i: int, msg: Msg, log: int) -> list[tuple[Msg, int]] | None:
        rgb = s.rgbs[i]
        if i == 3:
            return [({**msg, "encoding": "16UC1"}, log)]  # depth: unsupported
        if i == 5:  # says rgb8, carries one byte per pixel
            return [({**msg, "data": rgb[..., 0].tobytes()}, log)]
        if i == 7:
            return [({**msg, "encoding": "bgr8", "data": rgb[..., ::-1].tobytes()}, log)]
        if i == 9:  # mono16, rows padded
            mono = (rgb[..., 1].astype(np.uint16) << 8).astype("<u2")
            padded = np.zeros((rgb.shape[0], rgb.shape[1] + 3), "<u2")
            padded[:, : rgb.shape[1]] = mono
            step = padded.shape[1] * 2
            return [({**msg, "encoding": "mono16", "step": step, "data": padded.tobytes()}, log)]
        if i == 10:
            yuyv = b"\x80" * (rgb.size // 3 * 2)
            return [({**msg, "encoding": "yuv422_yuy2", "step": 0, "data": yuyv}, log)]
        return None

    src = write_ros2(tmp_path / "raw.mcap", s, compressed=False, image=hook)
    res = replay(tmp_path, src, capfd, monkeypatch)
    fault_log.check(res, set(s.stamps) - {s.stamps[3], s.stamps[5]})
    assert "skipped_unsupported_encoding:16UC1 1" in res.out
    assert "skipped_image_size_mismatch 1" in res.out
    assert res.saw("unsupported encoding") and res.saw("image size mismatch")
    imgs = _mcap_images(tmp_path / "out_raw" / "out.mcap")
    np.testing.assert_allclose(imgs[s.stamps[7]].astype(int), s.rgbs[7].astype(int), atol=12)
    grey = imgs[s.stamps[9]].astype(int)
    np.testing.assert_allclose(grey[..., 0], s.rgbs[9][..., 1].astype(int), atol=12)


def _mcap_images(path: Path) -> dict[int, np.ndarray]:
    pb, out = ProtobufDecoders(), {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(topics=["/camera/image"]):
            msg = pb.decoder_for(channel.message_encoding, schema)(message.data)  # type: ignore[misc]
            bgr = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_COLOR)
            out[int(message.log_time)] = bgr[..., ::-1]
    return out


def test_zero_size_and_enormous_images(
    tmp_path: Path, capfd: Cap, monkeypatch: Patch, fault_log: FaultRecorder
) -> None:
    s = make_stream(10)

    def hook(i: int, msg: Msg, log: int) -> list[tuple[Msg, int]] | None:
        if i == 2:
            return [({**msg, "width": 0, "step": 0, "data": b""}, log)]
        if i == 6:  # claims 100000 x 100000 with a few bytes: refused before the data is read
            return [({**msg, "width": 100_000, "height": 100_000, "step": 300_000}, log)]
        return None

    src = write_ros2(tmp_path / "sizes.mcap", s, compressed=False, image=hook)
    res = replay(tmp_path, src, capfd, monkeypatch)
    fault_log.check(res, set(s.stamps) - {s.stamps[2], s.stamps[6]})
    assert "skipped_empty_image 1" in res.out and "skipped_oversize_image 1" in res.out
    assert res.saw("empty image") and res.saw("oversize image")


def _calibrations(path: Path) -> dict[int, Any]:
    pb, out = ProtobufDecoders(), {}
    with open(path, "rb") as f:
        for schema, ch, message in make_reader(f).iter_messages(topics=["/camera/calibration"]):
            msg = pb.decoder_for(ch.message_encoding, schema)(message.data)  # type: ignore[misc]
            out[int(message.log_time)] = np.array(msg.K).reshape(3, 3)
    return out


def test_missing_invalid_and_inconsistent_camera_info(
    tmp_path: Path, capfd: Cap, monkeypatch: Patch, fault_log: FaultRecorder
) -> None:
    s = make_stream(12)

    def hook(i: int, msg: Msg, log: int) -> list[tuple[Msg, int]] | None:
        if i < 3:
            return []  # no camera_info yet: frames 0-2 cannot be processed
        if i == 6:
            return [({**msg, "k": [float("nan")] * 9}, log)]  # ignored: the last K stays
        if i == 8:  # a 2x camera_info for this image: K is scaled down
            k2 = (K * [[2], [2], [1]]).ravel().tolist()
            return [({**msg, "k": k2, "width": 128, "height": 96}, log)]
        if i == 10:  # another aspect ratio: no K fits
            return [({**msg, "width": 64, "height": 64}, log)]
        return None

    res = replay(tmp_path, write_ros2(tmp_path / "info.mcap", s, info=hook), capfd, monkeypatch)
    good = set(s.stamps) - set(s.stamps[:3]) - {s.stamps[10]}
    fault_log.check(res, good)
    assert "skipped_no_camera_info 3" in res.out and "invalid_camera_info 1" in res.out
    assert "skipped_camera_info_mismatch 1" in res.out and "camera_info_scaled 1" in res.out
    assert res.saw("no camera_info yet") and res.saw("unusable camera matrix")
    assert res.saw("K scaled to the image") and res.saw("another aspect ratio")
    calib = _calibrations(tmp_path / "out_info" / "out.mcap")
    for t in good:
        np.testing.assert_allclose(calib[t], K, atol=1e-9)


def test_stamps_out_of_order_duplicated_and_late(
    tmp_path: Path, capfd: Cap, monkeypatch: Patch, fault_log: FaultRecorder
) -> None:
    s = make_stream(16, fps=5)

    def hook(i: int, msg: Msg, log: int) -> list[tuple[Msg, int]] | None:
        if i == 3:  # logged after frame 4 (within the reorder window)
            return [(msg, log + 250_000_000)]
        if i == 6:  # written twice
            return [(msg, log), (msg, log + 1)]
        if i == 9:  # logged 2 s late: beyond the window, dropped
            return [(msg, log + 2_000_000_000)]
        return None

    res = replay(tmp_path, write_ros2(tmp_path / "order.mcap", s, image=hook), capfd, monkeypatch)
    fault_log.check(res, set(s.stamps) - {s.stamps[9]})
    assert "skipped_duplicate_stamp 1" in res.out
    assert f"dropped_late:{tp.RS_COLOR_COMPRESSED} 1" in res.out
    assert res.saw("same stamp") and res.saw("arrived more than")
    assert res.summary["frames"] == len(s.stamps) - 1


def _shift(t0: int, by: int) -> Any:
    """A hook moving every stamp from ``t0`` on by ``by`` ns (log times unchanged)."""

    def hook(i: int, msg: Msg, log: int) -> list[tuple[Msg, int]] | None:
        stamp = msg["header"]["stamp"]
        t = stamp["sec"] * 1_000_000_000 + stamp["nanosec"]
        if t < t0:
            return None
        sec, nsec = divmod(t + by, 1_000_000_000)
        return [({**msg, "header": {**msg["header"], "stamp": {"sec": sec, "nanosec": nsec}}}, log)]

    return hook


@pytest.mark.parametrize("by_s", [3600.0, -1000.0])
def test_a_single_stamp_far_off_is_an_outlier(
    tmp_path: Path, capfd: Cap, monkeypatch: Patch, fault_log: FaultRecorder, by_s: float
) -> None:
    s = make_stream(14)
    one = _shift(s.stamps[BAD], round(by_s * 1e9))

    def hook(i: int, msg: Msg, log: int) -> list[tuple[Msg, int]] | None:
        return one(i, msg, log) if i == BAD else None

    src = write_ros2(tmp_path / "outlier.mcap", s, image=hook)
    res = replay(tmp_path, src, capfd, monkeypatch)
    fault_log.check(res, set(s.stamps) - {s.stamps[BAD]})
    assert f"stamp_outlier:{tp.RS_COLOR_COMPRESSED} 1" in res.out
    assert res.saw("the stamp is inconsistent")


@pytest.mark.parametrize("by_s", [100.0, -1000.0])
def test_a_clock_that_jumps_or_resets_is_followed(
    tmp_path: Path, capfd: Cap, monkeypatch: Patch, fault_log: FaultRecorder, by_s: float
) -> None:
    """Every stamp (image, camera_info, IMU) from frame 8 on moves by ``by_s``: a clock
    change, not an outlier; every frame is processed, at its new stamp."""
    s = make_stream(16)
    by = round(by_s * 1e9)
    t0 = s.stamps[8] - 2_000_000  # the IMU sample just before frame 8 moves too
    hook = _shift(t0, by)
    src = write_ros2(tmp_path / "clock.mcap", s, image=hook, info=hook, imu=hook)
    res = replay(tmp_path, src, capfd, monkeypatch)
    good = {t if t < t0 else t + by for t in s.stamps}
    fault_log.check(res, good)
    kind = "clock_jump" if by > 0 else "clock_reset"
    assert f"{kind}:{tp.RS_COLOR_COMPRESSED} 1" in res.out
    assert res.saw("jumped ahead" if by > 0 else "went back in time")
    if by < 0:
        assert res.saw("gravity filter reset, pick tracks restarted")
    late = [res.results[t] for t in sorted(good) if t >= t0 + by][-4:]
    assert all(r["gravity"]["valid"] for r in late)  # gravity follows the new clock
