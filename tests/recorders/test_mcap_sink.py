"""The annotated output MCAP: topics and schemas, stamps, the JSON result, images, overlays,
and what a reader can recover from a file whose writer never closed."""

from __future__ import annotations

import dataclasses
import json
import os
import re
import subprocess
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap_protobuf.decoder import DecoderFactory
from scipy.spatial.transform import Rotation

from jenga_stream.detections import Detections
from jenga_stream.geometry import invert, look_at, make_transform, project, rot_z
from jenga_stream.gravity import GravityEstimate
from jenga_stream.pose.decoding import RoI
from jenga_stream.pose.masks import RoiMasks
from jenga_stream.pose.poses import Poses
from jenga_stream.results import FrameResult
from jenga_stream.selection.select import Selection, SelectionConfig
from jenga_stream.streaming.frames import CameraFrame, ImuSamples
from jenga_stream.streaming.record import FrameRecord
from recorders import mcap_sink, style
from recorders.mcap_sink import McapSink
from recorders.renderings import code_image, mask_image
from recorders.style import FATE_LABELS, code_colours, fate_colour
from recorders.world import centred_box, world_frame

W, H = 160, 120
K = np.array([[140.0, 0.0, 80.0], [0.0, 140.0, 60.0], [0.0, 0.0, 1.0]])
EXTENTS = (0.240, 0.115, 0.071)
T0 = 1_722_000_000_123_456_789  # every digit in use: ns precision must survive
FRAME_NS = 100_000_000
#: three bricks (world, z up): two on the floor, one on top; the fates say why
BRICKS = [(-0.2, 0.0, 0.0355), (0.2, 0.0, 0.0355), (0.0, 0.0, 0.108)]
REASONS = ("occluded", "no_pose", "")
PICK = 2
WORLD_FROM_CAM = look_at([0.3, -0.9, 0.8], [0.0, 0.0, 0.05])
UP_CAM = WORLD_FROM_CAM[:3, :3].T @ np.array([0.0, 0.0, 1.0])
META = {"source": "unit test", "weights": json.dumps({"pose": "abc"})}


def poses() -> np.ndarray:
    cam_from_world = invert(WORLD_FROM_CAM)
    return np.stack([cam_from_world @ make_transform(rot_z(0.2), t) for t in BRICKS])


def box_of(pose: np.ndarray) -> np.ndarray:
    half = np.array(EXTENTS) / 2
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * half
    uv = project(K, corners @ pose[:3, :3].T + pose[:3, 3]) + 0.5
    return np.concatenate([uv.min(axis=0), uv.max(axis=0)])


def frame_result(gravity: GravityEstimate) -> FrameResult:
    p = poses()
    xyxy = np.stack([box_of(q) for q in p]).astype(np.float32)
    masks = np.zeros((3, H, W), bool)
    for i, (x0, y0, x1, y1) in enumerate(xyxy.astype(int)):
        masks[i, max(y0, 0) : y1, max(x0, 0) : x1] = True
    codes = np.full((3, 64, 64), -1, np.int32)
    codes[:, 16:48, 16:48] = np.arange(3)[:, None, None] * 40000 + 7
    heights = p[:, :3, 3] @ UP_CAM
    heights[1] = np.nan  # no pose, no height
    selection = Selection(
        picks=np.array([PICK]),
        reasons=REASONS,
        masks={"vision": np.array([False, False, True])},
        heights=heights,
        missing=None,
        unavailable=(),
        mode="full",
        config=SelectionConfig(),
    )
    return FrameResult(
        image_size=(W, H),
        camera_matrix=K,
        detections=Detections(xyxy, np.array([0.9, 0.7, 0.95], np.float32)),
        poses=Poses(
            cam_from_obj=p,
            ok=np.array([True, False, True]),
            n_inliers=np.array([50, 0, 70]),
            confidence=np.array([0.8, 0.0, 0.95]),
            masks=RoiMasks.from_full(masks, [RoI.around(b).window(W, H) for b in xyxy]),
            codes=codes,
            rois=tuple(RoI.around(b) for b in xyxy),
            timings_ms={"network": 5.0, "pnp_and_masks": 2.0},
        ),
        visible_px=masks.reshape(3, -1).sum(axis=1).astype(np.float64),
        amodal_px=np.full(3, 400.0),
        visib_ratio=np.array([0.62, np.nan, 0.97]),
        selection=selection,
        gravity=gravity,
        timings_ms={"detect": 12.5, "total": 30.0},
    )


def smooth_rgb(i: int) -> np.ndarray:
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float64)
    img = np.stack([120 + 70 * np.sin(xx / 17 + yy / 23 + i + c) for c in range(3)], axis=-1)
    return img.astype(np.uint8)


def camera_frame(i: int) -> CameraFrame:
    t = T0 + i * FRAME_NS
    return CameraFrame(
        index=i,
        t_ns=t,
        rgb=smooth_rgb(i),
        camera_matrix=K,
        cam_from_imu=np.eye(4),
        imu=ImuSamples(np.array([t], np.int64), UP_CAM[None] * 9.81, np.zeros((1, 3))),
    )


def gravity(i: int) -> GravityEstimate:
    if i == 1:  # finite but not trusted: drawn, not used
        return GravityEstimate(UP_CAM, False, 0.5, "IMU silent for 0.60 s")
    return GravityEstimate.from_up(UP_CAM, sigma_rad=np.radians(0.5))


STAMPS = [T0 + i * FRAME_NS for i in range(3)]
DIAG_T = T0 + 150_000_000


def write_run(path: Path, **kw: Any) -> McapSink:
    """Frames 0 and 2 with results, frame 1 skipped, one diagnostic; left open."""
    sink = McapSink(path, metadata=META, object_extents=EXTENTS, **kw)
    for i in range(3):
        result = None if i == 1 else frame_result(gravity(i))
        sink.write(
            FrameRecord(camera_frame(i), gravity(i), result, {"gravity": 0.25, "detect": 12.5})
        )
        if i == 1:
            sink.diagnostic(DIAG_T, "warning", "frame 1 skipped: bad image")
    return sink


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("mcap") / "run.mcap"
    write_run(path).close()
    return path


class JsonDecoders(McapDecoderFactory):
    def decoder_for(self, message_encoding: str, schema: Schema | None) -> Any:
        return json.loads if message_encoding == "json" else None


def read_all(path: Path) -> dict[str, list[tuple[Schema | None, Message, Any]]]:
    """topic -> [(schema, message, decoded)] in log-time order."""
    out: dict[str, list[tuple[Schema | None, Message, Any]]] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[JsonDecoders(), DecoderFactory()])
        for schema, channel, message, value in reader.iter_decoded_messages():
            out.setdefault(channel.topic, []).append((schema, message, value))
    return out


@pytest.fixture(scope="module")
def messages(recorded: Path) -> dict[str, list[tuple[Schema | None, Message, Any]]]:
    return read_all(recorded)


def documented_topics() -> dict[str, str]:
    """topic -> schema, from the table in the module docstring."""
    doc = mcap_sink.__doc__ or ""
    rows = re.findall(r"^\s+(/\S+)\s+(\S+)", doc, flags=re.M)
    assert len(rows) >= 10
    return dict(rows)


def enum_name(msg: Any, field: str) -> str:
    return msg.DESCRIPTOR.fields_by_name[field].enum_type.values_by_number[getattr(msg, field)].name


def stamp_ns(ts: Any) -> int:
    return int(ts.seconds) * 1_000_000_000 + int(ts.nanos)


# -- structure ----------------------------------------------------------------------------


def test_every_documented_topic_is_there_with_its_schema(recorded: Path) -> None:
    want = documented_topics()
    with open(recorded, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    got = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
    assert set(got) == set(want)
    for topic, schema in got.items():
        if want[topic] == "JSON":
            assert schema.name == "jenga.FrameResult" and schema.encoding == "jsonschema"
            assert json.loads(schema.data)["title"] == "jenga.FrameResult"
        else:
            assert schema.name == want[topic] and schema.encoding == "protobuf", topic
    encodings = {c.topic: c.message_encoding for c in summary.channels.values()}
    assert encodings["/pipeline/result"] == "json" and encodings["/tf"] == "protobuf"


def test_message_counts_and_log_times_are_the_source_stamps(recorded: Path, messages) -> None:
    counts = {t: len(v) for t, v in messages.items()}
    per_frame = {"/camera/image", "/camera/calibration", "/tf", "/pipeline/result"}
    with_result = {
        "/pipeline/annotations",
        "/pipeline/masks",
        "/pipeline/codes",
        "/pipeline/scene",
        "/pipeline/picks",
    }
    assert counts == {**dict.fromkeys(per_frame, 3), **dict.fromkeys(with_result, 2)} | {
        "/diagnostics": 1
    }
    for topic in per_frame:
        assert [m.log_time for _, m, _ in messages[topic]] == STAMPS, topic
    for topic in with_result:
        assert [m.log_time for _, m, _ in messages[topic]] == STAMPS[::2], topic
    assert [m.log_time for _, m, _ in messages["/diagnostics"]] == [DIAG_T]
    # the messages' own stamps agree, to the nanosecond
    assert [stamp_ns(v.timestamp) for _, _, v in messages["/camera/image"]] == STAMPS
    assert [stamp_ns(v.timestamp) for _, _, v in messages["/camera/calibration"]] == STAMPS
    with open(recorded, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    by_id = {c.id: c.topic for c in summary.channels.values()}
    assert {by_id[i]: n for i, n in summary.statistics.channel_message_counts.items()} == counts


def test_metadata_record(recorded: Path) -> None:
    with open(recorded, "rb") as f:
        records = list(make_reader(f).iter_metadata())
    assert [(r.name, r.metadata) for r in records] == [("jenga-stream", META)]


def test_refuses_to_overwrite(recorded: Path) -> None:
    before = recorded.read_bytes()
    with pytest.raises(FileExistsError, match="exists"):
        McapSink(recorded)
    assert recorded.read_bytes() == before


def test_close_is_idempotent_and_a_context_manager(tmp_path: Path) -> None:
    path = tmp_path / "sub" / "c.mcap"  # the folder is created
    with McapSink(path) as sink:
        sink.write(FrameRecord(camera_frame(0), GravityEstimate.unknown("not given"), None, {}))
    sink.close()
    assert sink.closed and sink.frames == 1
    messages = read_all(path)
    # no gravity: image up stands in for the world frame (recorders/world.py)
    assert set(messages) == {"/camera/image", "/camera/calibration", "/pipeline/result", "/tf"}
    ((_, _, rec),) = messages["/pipeline/result"]
    assert rec["skipped"] is True and rec["gravity"]["valid"] is False


# -- contents -----------------------------------------------------------------------------


def test_the_json_result_holds_the_frame_result(messages) -> None:
    recs = [v for _, _, v in messages["/pipeline/result"]]
    assert [r["t_ns"] for r in recs] == STAMPS and [r["frame"] for r in recs] == [0, 1, 2]
    assert [r["skipped"] for r in recs] == [False, True, False]
    assert "detections" not in recs[1] and "picks" not in recs[1]
    assert recs[1]["gravity"]["valid"] is False
    assert recs[1]["gravity"]["reason"] == "IMU silent for 0.60 s"
    want = frame_result(gravity(0))
    rec = recs[0]
    assert rec["gravity"]["valid"] is True
    assert rec["gravity"]["sigma_deg"] == pytest.approx(0.5)
    np.testing.assert_allclose(rec["gravity"]["up_cam"], UP_CAM)
    assert rec["timings_ms"] == {"gravity": 0.25, "detect": 12.5}
    assert rec["mode"] == "full" and rec["unavailable"] == []
    dets = rec["detections"]
    assert [d["reason"] for d in dets] == list(REASONS)
    assert [d["pose_ok"] for d in dets] == [True, False, True]
    assert [d["duplicate_of"] for d in dets] == [-1, -1, -1]  # no duplicate table: none
    sel = dataclasses.replace(want.selection, duplicate_of=np.array([2, -1, -1]))
    twin = FrameRecord(camera_frame(0), gravity(0), dataclasses.replace(want, selection=sel), {})
    rec_twin = mcap_sink.result_record(twin)
    assert [d["duplicate_of"] for d in rec_twin["detections"]] == [2, -1, -1]
    assert [d["filters"] for d in dets] == [{"vision": v} for v in (False, False, True)]
    assert dets[1]["height_m"] is None and dets[1]["visib_ratio"] is None  # NaN -> null
    np.testing.assert_allclose(
        [dets[i]["height_m"] for i in (0, 2)], want.heights[[0, 2]], atol=1e-4
    )
    np.testing.assert_allclose([d["box_xyxy"] for d in dets], want.detections.xyxy, atol=0.01)
    np.testing.assert_allclose(
        np.array([d["cam_from_obj"] for d in dets]).reshape(3, 4, 4),
        want.poses.cam_from_obj,
        atol=1e-6,
    )
    (pick,) = rec["picks"]
    assert (pick["rank"], pick["index"], pick["mode"]) == (0, PICK, "full")
    assert pick["height_m"] == pytest.approx(want.heights[PICK])
    assert pick["visib_ratio"] == pytest.approx(0.97) and pick["score"] == pytest.approx(0.95)
    np.testing.assert_allclose(
        np.reshape(pick["cam_from_obj"], (4, 4)), want.poses.cam_from_obj[PICK], atol=1e-6
    )


def decode_image(msg: Any) -> np.ndarray:
    bgr = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_COLOR)
    assert bgr is not None
    return bgr[..., ::-1]


def test_the_image_and_its_calibration(messages) -> None:
    for i, (_, _, msg) in enumerate(messages["/camera/image"]):
        assert msg.format == "jpeg" and msg.frame_id == "camera"
        got = decode_image(msg).astype(int)
        err = np.abs(got - smooth_rgb(i).astype(int))
        assert err.mean() < 3 and err.max() < 40  # JPEG q90: close, not equal
    other = np.abs(decode_image(messages["/camera/image"][0][2]).astype(int) - smooth_rgb(1))
    assert other.mean() > 10  # and each frame is its own image
    cal = messages["/camera/calibration"][0][2]
    assert (cal.width, cal.height, cal.frame_id) == (W, H, "camera")
    np.testing.assert_array_equal(np.reshape(cal.K, (3, 3)), K)
    np.testing.assert_array_equal(np.reshape(cal.P, (3, 4))[:, :3], K)


def test_masks_and_codes_are_lossless_renderings_of_the_result(messages) -> None:
    result = frame_result(gravity(0))
    masks = messages["/pipeline/masks"][0][2]
    assert masks.format == "png"
    np.testing.assert_array_equal(decode_image(masks), mask_image(result))
    # the picked brick is painted in the pick colour, the occluded one in orange
    painted = decode_image(masks)
    stack = result.poses.masks.stack()
    only = stack[PICK] & ~stack[:PICK].any(axis=0)
    assert only.any() and (painted[only] == fate_colour("")).all()
    codes = messages["/pipeline/codes"][0][2]
    assert codes.format == "png" and codes.frame_id == "codes"
    np.testing.assert_array_equal(decode_image(codes), code_image(result, 17))
    # tiled as the Rerun sink tiles them, in the shared code colours
    tiles, _ = style.code_mosaic(result.poses.codes, style.MOSAIC_GAP)
    np.testing.assert_array_equal(
        decode_image(codes)[tiles >= -1], code_colours(tiles, 17)[tiles >= -1]
    )


def test_annotations_have_one_box_per_detection_in_its_fate_colour(messages) -> None:
    ann = messages["/pipeline/annotations"][0][2]
    result = frame_result(gravity(0))
    assert len(ann.points) == len(ann.texts) == 3
    for i, (box, text) in enumerate(zip(ann.points, ann.texts, strict=True)):
        assert enum_name(box, "type") == "LINE_LOOP"
        x0, y0, x1, y1 = (float(v) for v in result.detections.xyxy[i])
        pts = [(p.x, p.y) for p in box.points]
        np.testing.assert_allclose(pts, [(x0, y0), (x1, y0), (x1, y1), (x0, y1)], atol=1e-4)
        want = np.array(fate_colour(REASONS[i])) / 255
        c = box.outline_color
        np.testing.assert_allclose([c.r, c.g, c.b, c.a], [*want, 1.0], atol=1e-6)
        assert text.text.startswith(f"#{i} {FATE_LABELS[REASONS[i]]}")
        t = text.text_color
        np.testing.assert_allclose([t.r, t.g, t.b], want, atol=1e-6)
        assert stamp_ns(box.timestamp) == T0
    h0 = frame_result(gravity(0)).heights[0]
    assert ann.texts[0].text == f"#0 occluded r=0.62 h={h0:.2f}m"  # as the Rerun sink's
    assert ann.texts[1].text == "#1 no pose r=n/a h=n/a"  # no ratio or height without a pose
    assert ann.points[PICK].thickness > ann.points[0].thickness  # the pick stands out


def test_tf_scene_and_picks(messages) -> None:
    for i, (_, _, tfs) in enumerate(messages["/tf"]):  # the skipped frame has one too
        (tf,) = tfs.transforms
        assert (tf.parent_frame_id, tf.child_frame_id) == ("world", "camera")
        q, c = tf.rotation, tf.translation
        world_from_cam = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
        # the frame the Rerun sink draws in: z along trusted gravity, else image up
        g = gravity(i)
        up = UP_CAM if g.usable_up is not None else np.array([0.0, -1.0, 0.0])
        np.testing.assert_allclose(world_from_cam @ up, [0.0, 0.0, 1.0], atol=1e-6)
        world = world_frame(None if i == 1 else frame_result(g), g, centred_box(EXTENTS))
        np.testing.assert_allclose(world_from_cam, world.world_from_cam, atol=1e-6)
        np.testing.assert_allclose([c.x, c.y, c.z], world.camera_position, atol=1e-9)
        # the camera sits at the stack's centre horizontally for frames with bricks
        assert (abs(c.x) > 1e-3) == (i != 1)
    (entity,) = messages["/pipeline/scene"][0][2].entities
    assert entity.frame_id == "camera" and stamp_ns(entity.timestamp) == T0
    assert len(entity.cubes) == 2  # the failed pose is not drawn
    p = poses()
    for cube, i in zip(entity.cubes, (0, 2), strict=True):
        np.testing.assert_allclose(
            [cube.pose.position.x, cube.pose.position.y, cube.pose.position.z],
            p[i, :3, 3],
            atol=1e-6,
        )
        np.testing.assert_allclose([cube.size.x, cube.size.y, cube.size.z], EXTENTS)
    assert len(entity.arrows) == 1 and len(entity.texts) == 1
    # Foxglove arrows point along their pose's +x: here the picked brick's +z (top normal)
    arrow = entity.arrows[0].pose
    q = arrow.orientation
    along = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()[:, 0]
    np.testing.assert_allclose(along, p[PICK, :3, 2], atol=1e-6)
    np.testing.assert_allclose(
        [arrow.position.x, arrow.position.y, arrow.position.z], p[PICK, :3, 3], atol=1e-6
    )
    assert entity.texts[0].text == f"pick 0 #{PICK} h={frame_result(gravity(0)).heights[PICK]:.2f}m"
    picks = messages["/pipeline/picks"][0][2]
    assert picks.frame_id == "camera" and len(picks.poses) == 1
    pose = picks.poses[0]
    q = pose.orientation
    rot = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
    np.testing.assert_allclose(rot, p[PICK, :3, :3], atol=1e-6)
    np.testing.assert_allclose(
        [pose.position.x, pose.position.y, pose.position.z], p[PICK, :3, 3], atol=1e-9
    )


def test_diagnostics_are_logs_at_their_time(messages) -> None:
    ((_, m, log),) = messages["/diagnostics"]
    assert m.log_time == DIAG_T and stamp_ns(log.timestamp) == DIAG_T
    assert enum_name(log, "level") == "WARNING"
    assert (log.message, log.name) == ("frame 1 skipped: bad image", "jenga-stream")


def strict_json(data: bytes) -> Any:
    def refuse(name: str) -> Any:
        raise ValueError(f"{name} is not JSON")

    return json.loads(data, parse_constant=refuse)


def test_a_frame_without_gravity_is_still_strict_json(tmp_path: Path) -> None:
    none = GravityEstimate(np.full(3, np.nan), False, np.inf, "no usable IMU sample yet")
    result = frame_result(none)
    nan = np.full(3, np.nan)
    vision_only = Selection(
        np.array([PICK]),
        REASONS,
        {},
        nan,
        None,
        ("structural: no gravity",),
        "vision_only",
        SelectionConfig(),
    )
    result = dataclasses.replace(result, camera_matrix=K, selection=vision_only, gravity=none)
    path = tmp_path / "nogravity.mcap"
    with McapSink(path) as sink:
        sink.write(FrameRecord(camera_frame(0), none, result, {"gravity": float("nan")}))
        sink.write(FrameRecord(camera_frame(1), none, None, {}))
    with open(path, "rb") as f:
        raw = [
            m.data for _, c, m in make_reader(f).iter_messages() if c.topic == "/pipeline/result"
        ]
    recs = [strict_json(d) for d in raw]  # Foxglove's (and a browser's) parser: no NaN
    assert recs[0]["gravity"] == {
        "up_cam": [None, None, None],
        "valid": False,
        "sigma_deg": None,
        "reason": "no usable IMU sample yet",
    }
    assert recs[0]["picks"][0]["height_m"] is None and recs[0]["mode"] == "vision_only"
    assert [d["height_m"] for d in recs[0]["detections"]] == [None] * 3
    assert recs[0]["timings_ms"] == {"gravity": None}
    assert recs[1]["skipped"] is True and recs[1]["gravity"]["up_cam"] == [None] * 3
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    # no direction from gravity: the world frame's up is the image's (recorders/world.py)
    assert "/tf" in {c.topic for c in summary.channels.values()}


# -- an unfinished file -------------------------------------------------------------------


def stream_messages(data: bytes, path: Path) -> tuple[dict[str, int], str]:
    """Messages per topic a sequential reader gets out of ``data``, and why it stopped."""
    path.write_bytes(data)
    topics: dict[int, str] = {}
    counts: dict[str, int] = {}
    stopped = ""
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f).records:
                if isinstance(rec, Channel):
                    topics[rec.id] = rec.topic
                elif isinstance(rec, Message):
                    counts[topics[rec.channel_id]] = counts.get(topics[rec.channel_id], 0) + 1
        except Exception as exc:  # the truncated tail
            stopped = type(exc).__name__
    return counts, stopped


def test_a_writer_that_never_closed_leaves_its_flushed_chunks_readable(tmp_path: Path) -> None:
    # flush after every frame, and only then
    flushed = write_run(tmp_path / "flushed.mcap", flush_s=0.0, background_flush=False)
    flushed.diagnostic(STAMPS[-1] + 1, "info", "after the last flush")  # in an open chunk
    snapshot = (tmp_path / "flushed.mcap").read_bytes()  # as if killed here
    counts, stopped = stream_messages(snapshot, tmp_path / "cut.mcap")
    assert stopped  # no footer: the reader hits the end of the data
    # everything up to the last frame's flush; the later diagnostic is in no complete chunk
    assert counts == {
        **dict.fromkeys(("/camera/image", "/camera/calibration", "/tf", "/pipeline/result"), 3),
        **dict.fromkeys(
            (
                "/pipeline/annotations",
                "/pipeline/masks",
                "/pipeline/codes",
                "/pipeline/scene",
                "/pipeline/picks",
            ),
            2,
        ),
        "/diagnostics": 1,
    }
    flushed.close()
    assert len(read_all(tmp_path / "flushed.mcap")["/diagnostics"]) == 2  # closed: all there
    # a writer that has not flushed yet has nothing to give
    late = write_run(tmp_path / "late.mcap", flush_s=3600.0, background_flush=False)
    counts, _ = stream_messages((tmp_path / "late.mcap").read_bytes(), tmp_path / "cut2.mcap")
    assert counts == {}
    late.close()
    assert sum(len(v) for v in read_all(tmp_path / "late.mcap").values()) == 23


def test_a_stalled_writer_still_flushes_what_it_was_given(tmp_path: Path) -> None:
    # the run stalls after three frames (a pipeline stuck on one frame) and is then killed:
    # the background flusher has closed the chunk, so nothing before the stall is lost
    sink = write_run(tmp_path / "stall.mcap", flush_s=0.2)
    deadline = time.monotonic() + 5.0
    counts: dict[str, int] = {}
    while time.monotonic() < deadline and counts.get("/pipeline/result", 0) < 3:
        time.sleep(0.1)
        snapshot = (tmp_path / "stall.mcap").read_bytes()
        counts, _ = stream_messages(snapshot, tmp_path / "cut.mcap")
    assert counts["/camera/image"] == 3 and counts["/pipeline/result"] == 3
    assert counts["/diagnostics"] == 1
    sink.close()
    with pytest.raises(ValueError, match="closed"):
        sink.write(FrameRecord(camera_frame(3), gravity(3), None, {}))
    sink.diagnostic(STAMPS[-1] + 1, "info", "after close")  # a no-op, not an error


# -- Rerun reads it -----------------------------------------------------------------------


def rerun_binary() -> Path | None:
    try:
        import rerun_cli
    except ImportError:
        return None
    exe = Path(rerun_cli.__file__).parent / "rerun"
    return exe if exe.exists() else None


@pytest.mark.skipif(rerun_binary() is None, reason="the rerun CLI is not installed")
def test_rerun_converts_the_file_with_every_topic(recorded: Path, tmp_path: Path) -> None:
    from rerun.chunk import RrdReader

    exe = rerun_binary()
    assert exe is not None
    out = tmp_path / "run.rrd"
    env = {**os.environ, "XDG_CONFIG_HOME": str(tmp_path), "XDG_DATA_HOME": str(tmp_path)}
    proc = subprocess.run(
        [str(exe), "mcap", "convert", str(recorded), "-o", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    entities = {ch.entity_path for ch in RrdReader(out).stream()}
    assert set(documented_topics()) <= entities, sorted(entities)


def test_a_pick_from_a_fallback_threshold_says_so(tmp_path: Path) -> None:
    g = gravity(0)
    result = frame_result(g)
    relaxed = dataclasses.replace(
        result.selection, config=SelectionConfig(eps_vis_fallback=(0.8,)), eps_vis_used=0.8
    )
    result = dataclasses.replace(result, selection=relaxed)
    assert relaxed.relaxed_to == 0.8
    path = tmp_path / "relaxed.mcap"
    with McapSink(path, object_extents=EXTENTS) as sink:
        sink.write(FrameRecord(camera_frame(0), g, result, {}))
    got = read_all(path)
    assert got["/pipeline/result"][0][2]["eps_vis_used"] == 0.8
    (entity,) = got["/pipeline/scene"][0][2].entities
    assert entity.texts[0].text.endswith(", vis>=0.8")
    # a pick at the config's own threshold is labelled as before
    plain = dataclasses.replace(relaxed, eps_vis_used=0.9)
    assert plain.relaxed_to is None
    assert style.pick_label(0, 2, 0.41, relaxed_to=plain.relaxed_to) == "pick 0 #2 h=0.41m"
