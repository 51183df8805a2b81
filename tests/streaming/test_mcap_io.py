"""MCAP input side: InputRecorder writes, McapSource reads back typed frames.

Fixtures are a handful of 64x48 frames built in code: smooth images (JPEG-friendly), a
known K and cam_from_imu, a 200 Hz IMU whose samples are split between frames by stamp,
and ground truth. Real-bag cases are written with a plain mcap_ros2 Writer.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoders
from mcap_ros2.decoder import DecoderFactory as Ros2Decoders
from mcap_ros2.writer import Writer

from jenga_stream.geometry import invert, make_transform, rotation_from_rpy
from jenga_stream.gravity import GravityEstimate
from jenga_stream.streaming import topics as tp
from jenga_stream.streaming.frames import CameraFrame, FrameTruth, ImuSamples
from jenga_stream.streaming.mcap import McapSource, time_range
from jenga_stream.streaming.record import FrameRecord
from jenga_stream.streaming.topics import ChannelInfo, TopicMap
from recorders import ros2_msgs as rm
from recorders.input_recorder import Format, InputRecorder

T0 = 1_700_000_000_123_456_789  # an epoch stamp with every digit in use
FRAME_NS = 33_333_333  # 30 Hz camera
IMU_NS = 5_000_000  # 200 Hz IMU
K = np.array([[52.0, 0.0, 31.5], [0.0, 51.0, 23.5], [0.0, 0.0, 1.0]])
CAM_FROM_IMU = make_transform(rotation_from_rpy(0.01, -0.02, 0.03), [0.011, -0.005, 0.002])
OBJECT = {"kind": "cuboid", "size_m": [0.24, 0.115, 0.071], "bevel_m": 0.003}


def smooth_image(rng: np.random.Generator, w: int = 64, h: int = 48) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    ph = rng.uniform(0, 2 * np.pi, 3)
    img = np.stack([128 + 80 * np.sin(xx / 9 + yy / 13 + p) for p in ph], axis=-1)
    return np.clip(img + rng.normal(0, 2, img.shape), 0, 255).astype(np.uint8)


def make_frames(n: int = 6, *, seed: int = 0, truth: bool = True) -> list[CameraFrame]:
    """Frame i at T0 + i * 33.3 ms; the IMU runs from T0 - 35 ms every 5 ms (one sample
    lands exactly on T0: it belongs to frame 0, t <= stamp)."""
    rng = np.random.default_rng(seed)
    stamps = [T0 + i * FRAME_NS for i in range(n)]
    imu_t = np.arange(T0 - 35_000_000, stamps[-1] + 1, IMU_NS, dtype=np.int64)
    acc = rng.normal([0.0, -9.8, 0.0], 0.3, (len(imu_t), 3))
    gyro = rng.normal(0.0, 0.2, (len(imu_t), 3))
    frames, prev = [], -np.inf
    for i, t in enumerate(stamps):
        sel = (imu_t > prev) & (imu_t <= t)
        gt = None
        if truth:
            poses = np.stack(
                [
                    make_transform(
                        rotation_from_rpy(*rng.uniform(-1, 1, 3)),
                        rng.uniform(-0.3, 0.3, 3) + [0, 0, 1.2],
                    )
                    for _ in range(2)
                ]
            )
            up = rng.normal(size=3)
            gt = FrameTruth(
                poses, np.array([True, False]), np.array([0.9, 0.25]), up / np.linalg.norm(up)
            )
        frames.append(
            CameraFrame(
                index=i,
                t_ns=t,
                rgb=smooth_image(rng),
                camera_matrix=K,
                cam_from_imu=CAM_FROM_IMU,
                imu=ImuSamples(imu_t[sel], acc[sel], gyro[sel]),
                truth=gt,
            )
        )
        prev = t
    return frames


def record(path: Path, frames: list[CameraFrame], fmt: Format = "ros2", **kw: Any) -> Path:
    with InputRecorder(path, fmt, object_source=OBJECT, **kw) as rec:
        for f in frames:
            rec.write(f)
    return path


def assert_frames_match(got: list[CameraFrame], want: list[CameraFrame], *, exact: bool) -> None:
    assert [f.t_ns for f in got] == [f.t_ns for f in want]
    assert [f.index for f in got] == list(range(len(want)))
    for g, w in zip(got, want, strict=True):
        assert g.rgb.shape == w.rgb.shape and g.rgb.dtype == np.uint8
        err = np.abs(g.rgb.astype(int) - w.rgb.astype(int))
        if exact:
            assert err.max() == 0
        else:  # JPEG q90 of a smooth image: small mean error, but not lossless
            assert 0 < err.mean() < 4
        np.testing.assert_array_equal(g.camera_matrix, K)
        np.testing.assert_allclose(g.cam_from_imu, CAM_FROM_IMU, atol=1e-12)
        # every IMU sample lands in the frame whose (previous stamp, stamp] holds it
        np.testing.assert_array_equal(g.imu.t_ns, w.imu.t_ns)
        np.testing.assert_allclose(g.imu.acc, w.imu.acc, atol=1e-12)
        np.testing.assert_allclose(g.imu.gyro, w.imu.gyro, atol=1e-12)
        assert g.truth is not None and w.truth is not None
        np.testing.assert_allclose(g.truth.cam_from_obj, w.truth.cam_from_obj, atol=1e-12)
        np.testing.assert_array_equal(g.truth.graspable, w.truth.graspable)
        np.testing.assert_allclose(g.truth.visib_fract, w.truth.visib_fract)
        np.testing.assert_allclose(g.truth.up_cam, w.truth.up_cam)
        assert g.notes == ()


ROLES = {t: "image" for t in (tp.RS_COLOR_IMAGE, tp.RS_COLOR_COMPRESSED, tp.FG_IMAGE)} | {
    t: "imu" for t in (tp.RS_IMU, tp.RS_ACCEL, tp.RS_GYRO, tp.FG_IMU)
}


def log_order(path: Path) -> list[tuple[str, int]]:
    """(role, header stamp) of images and IMU messages in log-time order, decoded with the
    plain mcap decoders (not McapSource)."""
    ros, pb = Ros2Decoders(), ProtobufDecoders()
    out = []
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            role = ROLES.get(channel.topic)
            if role is None:
                continue
            if channel.message_encoding == "json":
                out.append((role, json.loads(message.data)["timestamp_ns"]))
                continue
            enc = channel.message_encoding
            decode = ros.decoder_for(enc, schema) or pb.decoder_for(enc, schema)
            assert decode is not None
            msg = decode(message.data)
            if hasattr(msg, "header"):
                out.append((role, rm.stamp_ns(msg.header.stamp)))
            else:
                out.append((role, msg.timestamp.seconds * 1_000_000_000 + msg.timestamp.nanos))
    return out


def imu_logged_before_earlier_image(path: Path) -> int:
    """How many images are logged after an IMU message stamped later than the image."""
    n, max_imu = 0, -1
    for role, stamp in log_order(path):
        if role == "imu":
            max_imu = max(max_imu, stamp)
        elif role == "image" and max_imu > stamp:
            n += 1
    return n


@pytest.mark.parametrize("compressed", [True, False], ids=["jpeg", "raw"])
@pytest.mark.parametrize("united", [True, False], ids=["united", "accel+gyro"])
def test_ros2_round_trip(tmp_path: Path, compressed: bool, united: bool) -> None:
    frames = make_frames()
    path = record(tmp_path / "in.mcap", frames, compressed=compressed, united_imu=united)
    assert imu_logged_before_earlier_image(path) > 0  # log order alone would misassign
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert summary is not None  # one serialisation format, or `ros2 bag play` refuses
        assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
        in_file_order = [m.log_time for _, _, m in reader.iter_messages(log_time_order=False)]
    assert in_file_order == sorted(in_file_order)  # written as a recorder would
    src = McapSource(path)
    image = tp.RS_COLOR_COMPRESSED if compressed else tp.RS_COLOR_IMAGE
    if united:
        assert src.topics == TopicMap(image, tp.RS_COLOR_INFO, imu=tp.RS_IMU)
    else:
        assert src.topics == TopicMap(image, tp.RS_COLOR_INFO, accel=tp.RS_ACCEL, gyro=tp.RS_GYRO)
    got = list(src)
    assert_frames_match(got, frames, exact=not compressed)
    assert src.calibration is not None and src.calibration["object"] == OBJECT
    assert src.stats["frames"] == len(frames)
    assert not [k for k in src.stats if k.startswith(("skipped", "dropped", "undecodable"))]


@pytest.mark.parametrize("compressed", [True, False], ids=["jpeg", "raw"])
def test_foxglove_round_trip(tmp_path: Path, compressed: bool) -> None:
    frames = make_frames(seed=1)
    path = record(tmp_path / "in.mcap", frames, "foxglove", compressed=compressed)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    schemas = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert schemas[tp.FG_IMAGE] == (
        "foxglove.CompressedImage" if compressed else "foxglove.RawImage"
    )
    assert schemas[tp.FG_CALIBRATION] == "foxglove.CameraCalibration"
    assert imu_logged_before_earlier_image(path) > 0
    src = McapSource(path)
    assert src.topics == TopicMap(tp.FG_IMAGE, tp.FG_CALIBRATION, imu=tp.FG_IMU)
    assert_frames_match(list(src), frames, exact=not compressed)


def test_reorder_window_is_what_fixes_interleaving(tmp_path: Path) -> None:
    # images are logged 30 ms after capture; a 1 ms window releases later IMU samples first
    path = record(tmp_path / "in.mcap", make_frames(truth=False), compressed=False)
    tight = McapSource(path, reorder_window_ns=1_000_000)
    got = list(tight)
    assert tight.stats[f"dropped_late:{tp.RS_COLOR_IMAGE}"] > 0
    assert len(got) < 6
    assert len(list(McapSource(path))) == 6


def test_time_range(tmp_path: Path) -> None:
    frames = make_frames()
    path = record(tmp_path / "in.mcap", frames)
    got = list(McapSource(path, start_ns=frames[2].t_ns, end_ns=frames[4].t_ns))  # inclusive
    assert [f.index for f in got] == [2, 3, 4]
    # the first frame of the range still gets exactly the samples since frame 1
    np.testing.assert_array_equal(got[0].imu.t_ns, frames[2].imu.t_ns)
    # seconds from the first stamp (the first IMU sample, T0 - 35 ms):
    # 0.05 s -> T0 + 15 ms, 0.14 s -> T0 + 105 ms: frames 1..3 (T0 + 33, 67, 100 ms)
    src = McapSource(path)
    assert src.first_stamp_ns() == T0 - 35_000_000
    start, end = time_range(src, 0.05, 0.14)
    assert (start, end) == (T0 + 15_000_000, T0 + 105_000_000)
    src.start_ns, src.end_ns = start, end
    assert [f.index for f in src] == [1, 2, 3]
    assert time_range(src, None, 0.0) == (None, T0 - 35_000_000)


def _ch(topic: str, schema: str, enc: str = "cdr") -> ChannelInfo:
    return ChannelInfo(topic, schema, enc)


REALSENSE = [
    _ch("/camera/camera/depth/image_rect_raw", "sensor_msgs/msg/Image"),
    _ch("/camera/camera/depth/camera_info", "sensor_msgs/msg/CameraInfo"),
    _ch(tp.RS_COLOR_COMPRESSED, "sensor_msgs/msg/CompressedImage"),
    _ch(tp.RS_COLOR_IMAGE, "sensor_msgs/msg/Image"),
    _ch(tp.RS_COLOR_INFO, "sensor_msgs/msg/CameraInfo"),
    _ch(tp.RS_ACCEL, "sensor_msgs/msg/Imu"),
    _ch(tp.RS_GYRO, "sensor_msgs/msg/Imu"),
    _ch(tp.TF_STATIC, "tf2_msgs/msg/TFMessage"),
    _ch("/camera/camera/extrinsics/depth_to_color", "realsense2_camera_msgs/msg/Extrinsics"),
]


def test_detect_topics() -> None:
    # colour over depth, raw over compressed, the colour camera_info, accel + gyro
    assert tp.detect_topics(REALSENSE) == TopicMap(
        tp.RS_COLOR_IMAGE, tp.RS_COLOR_INFO, accel=tp.RS_ACCEL, gyro=tp.RS_GYRO
    )
    # raw wins even where the compressed topic's name sorts first
    both = [
        _ch("/cam/color/compressed", "sensor_msgs/msg/CompressedImage"),
        _ch("/cam/color/raw", "sensor_msgs/msg/Image"),
    ]
    assert tp.detect_topics(both).image == "/cam/color/raw"
    compressed_only = [c for c in REALSENSE if c.topic != tp.RS_COLOR_IMAGE]
    assert tp.detect_topics(compressed_only).image == tp.RS_COLOR_COMPRESSED
    united = [*REALSENSE, _ch(tp.RS_IMU, "sensor_msgs/msg/Imu")]
    assert tp.detect_topics(united) == TopicMap(tp.RS_COLOR_IMAGE, tp.RS_COLOR_INFO, imu=tp.RS_IMU)
    foxglove = [
        _ch("/cam/img", "foxglove.RawImage", "protobuf"),
        _ch("/cam/calib", "foxglove.CameraCalibration", "protobuf"),
        _ch("/imu", "jenga.ImuSample", "json"),
        _ch("/jenga/calibration", "jenga.Calibration", "json"),
    ]
    assert tp.detect_topics(foxglove) == TopicMap("/cam/img", "/cam/calib", imu="/imu")


def test_topic_overrides() -> None:
    assert tp.parse_topic_overrides("image=/x camera_info=/y imu=/z") == {
        "image": "/x",
        "camera_info": "/y",
        "imu": "/z",
    }
    assert tp.parse_topic_overrides(["image=/x,", "imu=none"]) == {"image": "/x", "imu": None}
    for bad in ("picture=/x", "image", "image:/x"):
        with pytest.raises(ValueError, match="ROLE=TOPIC"):
            tp.parse_topic_overrides(bad)
    # on top of detection: the other roles stay detected; imu clears accel/gyro
    ov = tp.parse_topic_overrides(f"image={tp.RS_COLOR_COMPRESSED} imu={tp.RS_ACCEL}")
    assert tp.resolve_topics(REALSENSE, None, ov) == TopicMap(
        tp.RS_COLOR_COMPRESSED, tp.RS_COLOR_INFO, imu=tp.RS_ACCEL
    )
    assert tp.resolve_topics(REALSENSE, None, {"accel": None, "gyro": None}).accel is None
    with pytest.raises(ValueError, match=r"'/nope' is not in this file(.|\n)*/tf_static"):
        tp.resolve_topics(REALSENSE, None, {"camera_info": "/nope"})
    with pytest.raises(ValueError, match="cannot be the image"):
        tp.resolve_topics(REALSENSE, None, {"image": tp.RS_ACCEL})
    with pytest.raises(ValueError, match="cannot be the camera_info"):
        tp.resolve_topics(REALSENSE, None, {"camera_info": tp.RS_COLOR_IMAGE})


def _plain_writer(path: Path) -> tuple[Writer, Any, dict[str, Any]]:
    f = open(path, "wb")  # noqa: SIM115 - closed by _finish
    w = Writer(f)
    return w, f, {dt: w.register_msgdef(dt, rm.msgdef(dt)) for dt in rm.DATATYPES}


def _finish(w: Writer, f: Any) -> None:
    w.finish()
    f.close()


def test_no_camera_topic_lists_topics(tmp_path: Path) -> None:
    path = tmp_path / "imu_only.mcap"
    w, f, s = _plain_writer(path)
    w.write_message(
        tp.RS_IMU, s[rm.IMU], rm.imu(T0, "imu", acc=[0, -9.8, 0], gyro=[0, 0, 0]), log_time=T0
    )
    tfm = rm.tf_message([rm.transform_stamped(T0, "a", "b", np.eye(4))])
    w.write_message(tp.TF_STATIC, s[rm.TF_MESSAGE], tfm, log_time=T0)
    _finish(w, f)
    with pytest.raises(ValueError) as e:
        McapSource(path)
    msg = str(e.value)
    assert "no camera image topic" in msg
    assert f"{tp.RS_IMU}  [sensor_msgs/msg/Imu, cdr]" in msg
    assert f"{tp.TF_STATIC}  [tf2_msgs/msg/TFMessage, cdr]" in msg
    assert "--topics image=" in msg and "camera_info=" in msg


def test_bad_files_raise_value_error(tmp_path: Path) -> None:
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"definitely not an mcap file")
    with pytest.raises(ValueError, match="not an MCAP"):
        McapSource(junk)
    (tmp_path / "empty.mcap").write_bytes(b"")
    with pytest.raises(ValueError, match="not an MCAP"):
        McapSource(tmp_path / "empty.mcap")
    with pytest.raises(ValueError, match="no such file"):
        McapSource(tmp_path / "missing.mcap")


def test_plain_realsense_bag(tmp_path: Path) -> None:
    """A real-bag stand-in: bgr8 images, accel 100 Hz + gyro 200 Hz (offset by 1 ms), no
    /jenga channels, no /tf_static, log time = stamp + a delay."""
    rng = np.random.default_rng(3)
    path = tmp_path / "bag.mcap"
    w, f, s = _plain_writer(path)
    stamps = [T0 + i * FRAME_NS for i in range(4)]
    rgbs = [smooth_image(rng) for _ in stamps]
    gyro_t = np.arange(T0 - 20_000_000, stamps[-1] + 1, 5_000_000) + 1_000_000
    accel_t = np.arange(T0 - 20_000_000, stamps[-1] + 1, 10_000_000)
    gyros = rng.normal(size=(len(gyro_t), 3))
    accs = rng.normal(size=(len(accel_t), 3))
    for t, g in zip(gyro_t, gyros, strict=True):
        w.write_message(
            tp.RS_GYRO,
            s[rm.IMU],
            rm.imu(int(t), tp.RS_GYRO_FRAME, acc=None, gyro=g),
            log_time=int(t) + 1_000_000,
        )
    for t, a in zip(accel_t, accs, strict=True):
        w.write_message(
            tp.RS_ACCEL,
            s[rm.IMU],
            rm.imu(int(t), tp.RS_ACCEL_FRAME, acc=a, gyro=None),
            log_time=int(t) + 1_000_000,
        )
    for t, rgb in zip(stamps, rgbs, strict=True):
        img = rm.image(t, tp.RS_COLOR_FRAME, rgb)
        img.update(encoding="bgr8", data=np.ascontiguousarray(rgb[..., ::-1]).tobytes())
        w.write_message(tp.RS_COLOR_IMAGE, s[rm.IMAGE], img, log_time=t + 20_000_000)
        info = rm.camera_info(t, tp.RS_COLOR_FRAME, K, width=64, height=48)
        w.write_message(tp.RS_COLOR_INFO, s[rm.CAMERA_INFO], info, log_time=t + 20_000_000)
    _finish(w, f)

    src = McapSource(path)
    got = list(src)
    assert [g.t_ns for g in got] == stamps
    prev = -np.inf
    for g, t, rgb in zip(got, stamps, rgbs, strict=True):
        np.testing.assert_array_equal(g.rgb, rgb)  # bgr8 -> RGB
        np.testing.assert_array_equal(g.cam_from_imu, np.eye(4))
        assert len(g.notes) == 1 and "identity" in g.notes[0]
        # accel times, each with the latest gyro at or before it (NaN before the first)
        sel = (accel_t > prev) & (accel_t <= t)
        np.testing.assert_array_equal(g.imu.t_ns, accel_t[sel])
        np.testing.assert_array_equal(g.imu.acc, accs[sel])
        for ts, gy in zip(g.imu.t_ns, g.imu.gyro, strict=True):
            earlier = np.flatnonzero(gyro_t <= ts)
            if len(earlier):
                np.testing.assert_array_equal(gy, gyros[earlier[-1]])
            else:
                assert np.isnan(gy).all()
        prev = t
    assert np.isnan(got[0].imu.gyro[0]).all()  # accel at T0 - 20 ms precedes every gyro


def test_tf_static_tree_gives_cam_from_imu(tmp_path: Path) -> None:
    # realsense-like tree rooted at camera_link (parent_from_child on every edge)
    link_from_color = make_transform(rotation_from_rpy(0.0, 0.0, 0.02), [0.0, 0.015, 0.0])
    color_from_optical = make_transform(rotation_from_rpy(-np.pi / 2, 0.0, -np.pi / 2), [0, 0, 0])
    link_from_gyro = make_transform(rotation_from_rpy(0.01, 0.0, 0.0), [-0.01, -0.005, 0.003])
    gyro_from_imu = color_from_optical
    want = invert(link_from_color @ color_from_optical) @ link_from_gyro @ gyro_from_imu
    path = tmp_path / "tf.mcap"
    w, f, s = _plain_writer(path)
    edges = [
        ("camera_link", "camera_color_frame", link_from_color),
        ("camera_color_frame", tp.RS_COLOR_FRAME, color_from_optical),
        ("camera_link", "camera_gyro_frame", link_from_gyro),
        ("camera_gyro_frame", tp.RS_IMU_FRAME, gyro_from_imu),
    ]
    tfm = rm.tf_message([rm.transform_stamped(T0, p, c, m) for p, c, m in edges])
    w.write_message(tp.TF_STATIC, s[rm.TF_MESSAGE], tfm, log_time=T0)
    rgb = smooth_image(np.random.default_rng(0))
    imu = rm.imu(T0, tp.RS_IMU_FRAME, acc=[0, -9.8, 0], gyro=[0, 0, 0])
    w.write_message(tp.RS_IMU, s[rm.IMU], imu, log_time=T0)
    info = rm.camera_info(T0, tp.RS_COLOR_FRAME, K, width=64, height=48)
    w.write_message(tp.RS_COLOR_INFO, s[rm.CAMERA_INFO], info, log_time=T0)
    w.write_message(
        tp.RS_COLOR_IMAGE, s[rm.IMAGE], rm.image(T0, tp.RS_COLOR_FRAME, rgb), log_time=T0
    )
    _finish(w, f)
    (frame,) = list(McapSource(path))
    assert frame.notes == ()
    np.testing.assert_allclose(frame.cam_from_imu, want, atol=1e-9)
    assert not np.allclose(frame.cam_from_imu, np.eye(4), atol=1e-3)


def test_frames_before_camera_info_and_bad_encodings_are_skipped(tmp_path: Path) -> None:
    rng = np.random.default_rng(4)
    path = tmp_path / "late_info.mcap"
    w, f, s = _plain_writer(path)
    stamps = [T0 + i * FRAME_NS for i in range(5)]
    imu_t = np.arange(T0 - 10_000_000, stamps[-1] + 1, IMU_NS)
    for t in imu_t:
        msg = rm.imu(int(t), tp.RS_IMU_FRAME, acc=[0, -9.8, 0], gyro=[0, 0, 0])
        w.write_message(tp.RS_IMU, s[rm.IMU], msg, log_time=int(t))
    for i, t in enumerate(stamps):
        img = rm.image(t, tp.RS_COLOR_FRAME, smooth_image(rng))
        if i == 3:
            img.update(encoding="16UC1")
        if i == 4:  # mono8, rows padded to 70 bytes
            mono = rng.integers(0, 255, (48, 64), dtype=np.uint8)
            padded = np.zeros((48, 70), np.uint8)
            padded[:, :64] = mono
            img.update(encoding="mono8", step=70, data=padded.tobytes())
        w.write_message(tp.RS_COLOR_IMAGE, s[rm.IMAGE], img, log_time=t)
        if i >= 2:  # camera_info only from frame 2 on
            info = rm.camera_info(t, tp.RS_COLOR_FRAME, K, width=64, height=48)
            w.write_message(tp.RS_COLOR_INFO, s[rm.CAMERA_INFO], info, log_time=t)
    _finish(w, f)
    src = McapSource(path)
    got = list(src)
    assert [g.index for g in got] == [2, 4]  # indices count the skipped frames
    assert src.stats["skipped_no_camera_info"] == 2
    assert src.stats["skipped_unsupported_encoding:16UC1"] == 1
    # skipped frames' samples move on: frame 2 has all up to its stamp, frame 4 since 2
    np.testing.assert_array_equal(got[0].imu.t_ns, imu_t[imu_t <= stamps[2]])
    np.testing.assert_array_equal(
        got[1].imu.t_ns, imu_t[(imu_t > stamps[2]) & (imu_t <= stamps[4])]
    )
    np.testing.assert_array_equal(got[1].rgb, np.repeat(mono[:, :, None], 3, axis=2))


def test_refuses_to_overwrite(tmp_path: Path) -> None:
    frames = make_frames(2)
    fmts: list[Format] = ["ros2", "foxglove"]
    for fmt in fmts:
        path = record(tmp_path / f"{fmt}.mcap", frames, fmt)
        size = path.stat().st_size
        with pytest.raises(FileExistsError):
            InputRecorder(path, fmt)
        assert path.stat().st_size == size
        record(path, frames[:1], fmt, overwrite=True)
        assert len(list(McapSource(path))) == 1


def test_truncated_recording_keeps_complete_chunks(tmp_path: Path) -> None:
    path = record(tmp_path / "in.mcap", make_frames(12), compressed=False, chunk_size=16_384)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 6 // 10])  # a killed recorder: no summary, torn chunk
    src = McapSource(cut)
    got = list(src)
    assert 0 < len(got) < 12
    assert [f.t_ns for f in got] == [T0 + i * FRAME_NS for i in range(len(got))]
    assert src.stats["file_truncated_or_corrupt"] == 1


def test_corrupt_chunk_stops_cleanly(tmp_path: Path) -> None:
    path = record(tmp_path / "in.mcap", make_frames(12), compressed=False, chunk_size=16_384)
    data = bytearray(path.read_bytes())
    mid = len(data) // 2
    data[mid : mid + 2000] = bytes(b ^ 0x5A for b in data[mid : mid + 2000])  # summary intact
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    src = McapSource(bad)
    got = list(src)  # no exception: the frames before the bad chunk, then a flag
    assert 0 < len(got) < 12
    assert src.stats["file_truncated_or_corrupt"] == 1 and src.read_error


def test_recorded_jpeg_passes_through_to_the_sinks(tmp_path: Path) -> None:
    """A compressed frame keeps its recorded JPEG bytes; the annotated MCAP logs exactly
    those (no second encode), and a raw frame has none."""
    from recorders.mcap_sink import McapSink

    frames = make_frames(3)
    got = list(McapSource(record(tmp_path / "c.mcap", frames, compressed=True)))
    assert all(f.jpeg is not None and f.jpeg[:2] == b"\xff\xd8" for f in got)
    raw = list(McapSource(record(tmp_path / "r.mcap", frames, compressed=False)))
    assert all(f.jpeg is None for f in raw)
    with McapSink(tmp_path / "out.mcap") as sink:
        for f in got:
            sink.write(FrameRecord(f, GravityEstimate.unknown("not given"), None, {}))
    with open(tmp_path / "out.mcap", "rb") as fh:
        logged = [
            m.data
            for _, _, _, m in make_reader(
                fh, decoder_factories=[ProtobufDecoders()]
            ).iter_decoded_messages(topics=["/camera/image"])
        ]
    assert logged == [f.jpeg for f in got]
