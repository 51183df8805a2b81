"""The Rerun sink: what lands in the .rrd (entities, timelines, values) and where it binds."""

from __future__ import annotations

import inspect
import io
import socket
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pyarrow as pa
import pytest
import rerun as rr
from PIL import Image
from rerun.chunk import RrdReader
from scipy.spatial.transform import Rotation

from jenga_stream.detections import Detections
from jenga_stream.geometry import invert, look_at, make_transform, project, rot_z
from jenga_stream.gravity import GravityEstimate
from jenga_stream.pose.decoding import RoI
from jenga_stream.pose.masks import RoiMasks
from jenga_stream.pose.poses import Poses
from jenga_stream.results import FrameResult
from jenga_stream.selection.select import Selection, SelectionConfig
from jenga_stream.streaming.frames import CameraFrame, FrameTruth, ImuSamples
from jenga_stream.streaming.record import FrameRecord
from recorders import rerun_sink, style
from recorders.renderings import FATE_CLASS, code_image, fate_label_image, mask_image
from recorders.rerun_sink import RerunSink
from recorders.rerun_viewer import DEFAULT_GRPC_PORT, make_sinks, viewer_url
from recorders.style import FATE_COLOURS, code_colours, code_mosaic, code_palette, colour_codes

W, H = 160, 120
K = np.array([[140.0, 0.0, 80.0], [0.0, 140.0, 60.0], [0.0, 0.0, 1.0]])
EXTENTS = (0.240, 0.115, 0.071)
T0_NS = 1_722_000_000_123_456_789  # a real epoch stamp: ns precision must survive
FRAME_DT_NS = 100_000_000
#: Four bricks (world, z up): three on the floor, one on top; the fates say why.
BRICKS_WORLD = [(-0.25, 0.0, 0.0355), (0.0, 0.0, 0.0355), (0.25, 0.0, 0.0355), (0.0, 0.0, 0.108)]
REASONS = ("occluded", "blocked", "no_pose", "")
PICK = 3

WORLD_FROM_CAM = look_at([0.3, -0.9, 0.8], [0.0, 0.0, 0.05])
UP_CAM = WORLD_FROM_CAM[:3, :3].T @ np.array([0.0, 0.0, 1.0])


def cam_from_obj() -> np.ndarray:
    cam_from_world = invert(WORLD_FROM_CAM)
    return np.stack([cam_from_world @ make_transform(rot_z(0.1), t) for t in BRICKS_WORLD])


def box_of(pose: np.ndarray) -> np.ndarray:
    half = np.array(EXTENTS) / 2
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * half
    uv = project(K, corners @ pose[:3, :3].T + pose[:3, 3]) + 0.5  # -> continuous coords
    return np.concatenate([uv.min(axis=0), uv.max(axis=0)])


def frame_result(gravity: GravityEstimate | None = None) -> FrameResult:
    """A hand-made result: 4 detections, one pick (#3), one failed pose (#2)."""
    poses = cam_from_obj()
    xyxy = np.stack([box_of(p) for p in poses]).astype(np.float32)
    rois = tuple(RoI.around(b) for b in xyxy)
    masks = np.zeros((4, H, W), bool)
    for i, (x0, y0, x1, y1) in enumerate(xyxy.astype(int)):
        masks[i, max(y0, 0) : y1, max(x0, 0) : x1] = True
    codes = np.full((4, 64, 64), -1, np.int32)
    codes[:, 16:48, 16:48] = np.arange(4)[:, None, None] * 30000 + 5
    ok = np.array([True, True, False, True])
    heights = poses[:, :3, 3] @ UP_CAM
    selection = Selection(
        picks=np.array([PICK]),
        reasons=REASONS,
        masks={"vision": np.array([False, True, False, True])},
        heights=heights,
        missing=None,
        unavailable=(),
        mode="full",
        config=SelectionConfig(),
    )
    return FrameResult(
        image_size=(W, H),
        camera_matrix=K,
        detections=Detections(xyxy, np.array([0.9, 0.8, 0.7, 0.95], np.float32)),
        poses=Poses(
            cam_from_obj=poses,
            ok=ok,
            n_inliers=np.array([50, 60, 0, 70]),
            confidence=np.array([0.8, 0.9, 0.0, 0.95]),
            masks=RoiMasks.from_full(masks, [r.window(W, H) for r in rois]),
            codes=codes,
            rois=rois,
            timings_ms={"network": 5.0, "pnp_and_masks": 2.0},
        ),
        visible_px=masks.reshape(4, -1).sum(axis=1).astype(np.float64),
        amodal_px=np.full(4, 400.0),
        visib_ratio=np.array([0.62, 0.9, np.nan, 0.97]),
        selection=selection,
        gravity=gravity,
        timings_ms={"detect": 12.5, "total": 30.0},
    )


def camera_frame(index: int, *, truth: bool = True) -> CameraFrame:
    t_ns = T0_NS + index * FRAME_DT_NS
    imu_t = t_ns - np.array([75, 50, 25, 0], np.int64) * 1_000_000
    acc = np.tile(UP_CAM * 9.81, (4, 1))
    acc[1, 2] = np.nan  # a missing axis: a gap, not a zero
    rgb = np.full((H, W, 3), 40 + 10 * index, np.uint8)
    return CameraFrame(
        index=index,
        t_ns=t_ns,
        rgb=rgb,
        camera_matrix=K,
        cam_from_imu=np.eye(4),
        imu=ImuSamples(imu_t, acc, np.zeros((4, 3))),
        truth=FrameTruth(cam_from_obj(), np.array([0, 0, 0, 1], bool), np.ones(4), UP_CAM)
        if truth
        else None,
    )


def gravity_estimate(tilt_error_rad: float = 0.0) -> GravityEstimate:
    # the camera's x axis is horizontal (look_at, no roll): tilting towards it by e
    # gives an estimate exactly e away from the truth
    up = np.cos(tilt_error_rad) * UP_CAM + np.sin(tilt_error_rad) * np.array([1.0, 0.0, 0.0])
    return GravityEstimate.from_up(up, sigma_rad=np.radians(1.5))


# -- reading the .rrd back ---------------------------------------------------------------


def chunks(path: Path) -> list[Any]:
    return list(RrdReader(path).stream())


def column(path: Path, entity: str, name: str) -> list[Any]:
    """All rows of one column (a component or a timeline) of an entity, in time order."""
    rows: list[tuple[Any, Any]] = []
    for ch in chunks(path):
        if ch.entity_path != "/" + entity.strip("/"):
            continue
        rb: pa.RecordBatch = ch.to_record_batch()
        if name not in rb.schema.names:
            continue
        order = rb.column("sensor_time") if "sensor_time" in rb.schema.names else None
        values = rb.column(name).to_pylist()
        keys = order.cast(pa.int64()).to_pylist() if order is not None else [0] * len(values)
        rows += zip(keys, values, strict=True)
    return [v for _, v in sorted(rows, key=lambda kv: kv[0])]


def first_row(path: Path, entity: str, name: str) -> Any:
    """The first non-empty row of a column (a Clear leaves rows empty)."""
    return next(v for v in column(path, entity, name) if v)


def sensor_ns(path: Path, entity: str) -> list[int]:
    return [int(v) for v in sorted(_int_column(path, entity, "sensor_time"))]


def _int_column(path: Path, entity: str, name: str) -> list[int]:
    out: list[int] = []
    for ch in chunks(path):
        rb = ch.to_record_batch()
        if ch.entity_path == "/" + entity and name in rb.schema.names:
            out += rb.column(name).cast(pa.int64()).to_pylist()
    return out


def texts(path: Path) -> list[tuple[int, str, str]]:
    """(sensor_time ns, level, text) of every log line."""
    out = []
    for ch in chunks(path):
        rb = ch.to_record_batch()
        if not ch.entity_path.startswith("/log"):
            continue
        if "sensor_time" in rb.schema.names:
            ts = rb.column("sensor_time").cast(pa.int64()).to_pylist()
        else:  # static lines (the session's viewer URL) have no time
            ts = [-1] * ch.num_rows
        for t, lvl, txt in zip(
            ts,
            rb.column("TextLog:level").to_pylist(),
            rb.column("TextLog:text").to_pylist(),
            strict=True,
        ):
            out.append((t, lvl[0], txt[0]))
    return sorted(out)


@pytest.fixture
def recorded(tmp_path: Path) -> Path:
    """Frames 0 and 2 with results, frame 1 skipped, one diagnostic; closed."""
    path = tmp_path / "run.rrd"
    with RerunSink(path, object_extents=EXTENTS) as sink:
        for i in range(3):
            g = gravity_estimate(np.radians(2.0))
            result = None if i == 1 else frame_result(g)
            stages = {} if result is None else result.timings_ms  # merged by the runner
            sink.write(FrameRecord(camera_frame(i), g, result, {"gravity": 0.25, **stages}))
        sink.diagnostic(T0_NS + 250_000_000, "warning", "imu: 3 samples out of order")
    return path


# -- the tests ---------------------------------------------------------------------------


def test_entity_tree_is_complete(recorded: Path) -> None:
    paths = {ch.entity_path for ch in chunks(recorded)}
    expected = {
        "/camera/image",
        "/camera/image/boxes",
        "/camera/image/masks",
        "/stages/codes",
        "/stages/codes/tiles",
        "/world",
        "/world/camera",
        "/world/camera/image",
        "/world/bricks",
        "/world/picks",
        "/world/truth",
        "/gravity/tilt_deg",
        "/gravity/sigma_deg",
        "/gravity/valid",
        "/gravity/error_deg",
        "/timing/detect",
        "/timing/gravity",
        "/timing/rerun_sink",
        "/counts/detections",
        "/counts/picks",
        "/log",
    } | {f"/imu/{s}/{a}" for s in ("acc", "gyro") for a in "xyz"}
    assert expected <= paths, sorted(expected - paths)


def test_timelines_use_the_source_timestamps(recorded: Path) -> None:
    stamps = [T0_NS + i * FRAME_DT_NS for i in range(3)]
    assert sensor_ns(recorded, "camera/image") == stamps
    assert sorted(_int_column(recorded, "camera/image", "frame")) == [0, 1, 2]
    # IMU: every sample at its own stamp, the NaN axis left out
    imu = sorted(int(t) for i in range(3) for t in camera_frame(i).imu.t_ns)
    assert sensor_ns(recorded, "imu/acc/x") == imu
    assert len(sensor_ns(recorded, "imu/acc/z")) == len(imu) - 3
    assert not any(np.isnan(v[0]) for v in column(recorded, "imu/acc/z", "Scalars:scalars"))


def times_of(path: Path, entity: str, component: str) -> list[int]:
    """sensor_time of the rows of ``entity`` that carry ``component``."""
    out: list[int] = []
    for ch in chunks(path):
        rb = ch.to_record_batch()
        if ch.entity_path == "/" + entity and component in rb.schema.names:
            out += rb.column("sensor_time").cast(pa.int64()).to_pylist()
    return sorted(out)


def blob_rgba(path: Path, entity: str) -> np.ndarray:
    """The first EncodedImage of ``entity``, decoded to RGBA."""
    data = bytes(first_row(path, entity, "EncodedImage:blob")[0])
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGBA"))


def test_masks_and_codes_are_pngs_of_the_shared_renderings(recorded: Path) -> None:
    assert first_row(recorded, "camera/image/masks", "EncodedImage:media_type") == ["image/png"]
    result = frame_result()
    masks = blob_rgba(recorded, "camera/image/masks")
    np.testing.assert_array_equal(masks[..., :3], mask_image(result))
    covered = result.poses.masks.stack().any(axis=0)
    assert (masks[..., 3][covered] == 255).all() and (masks[..., 3][~covered] == 0).all()
    codes = blob_rgba(recorded, "stages/codes")
    np.testing.assert_array_equal(codes[..., :3], code_image(result, 17))
    mosaic, _ = code_mosaic(result.poses.codes, style.MOSAIC_GAP)
    tiles = mosaic >= -1
    np.testing.assert_array_equal(codes[..., :3][tiles], code_colours(mosaic, 17)[tiles])
    assert (codes[..., :3][mosaic == style.MOSAIC_GAP] == 60).all()


def test_a_skipped_frame_logs_the_image_and_clears_the_overlays(recorded: Path) -> None:
    stamps = [T0_NS + i * FRAME_DT_NS for i in range(3)]
    assert stamps[1] in sensor_ns(recorded, "camera/image")
    assert stamps[1] in sensor_ns(recorded, "imu/acc/x")
    for entity in ("camera/image/boxes", "camera/image/masks", "stages/codes", "world/bricks"):
        assert times_of(recorded, entity, "Clear:is_recursive") == [stamps[1]], entity
    assert times_of(recorded, "camera/image/boxes", "Boxes2D:half_sizes") == stamps[::2]
    assert any(t == stamps[1] and "skipped" in txt for t, _, txt in texts(recorded))


def test_boxes_carry_fate_colours_and_readable_labels(recorded: Path) -> None:
    first = first_row(recorded, "camera/image/boxes", "Boxes2D:labels")
    assert first[0].startswith("#0 occluded r=0.62 h=")
    assert first[1].startswith("#1 blocked")
    assert first[2] == "#2 no pose r=n/a h=" + f"{frame_result().heights[2]:.2f}m"
    assert first[3].startswith("#3 PICK rank 0 r=0.97")
    colours = first_row(recorded, "camera/image/boxes", "Boxes2D:colors")
    want = [FATE_COLOURS[r] for r in REASONS]
    assert [((c >> 24) & 255, (c >> 16) & 255, (c >> 8) & 255) for c in colours] == want
    assert first_row(recorded, "stages/codes/tiles", "Boxes2D:labels") == ["#0", "#1", "#2", "#3"]
    tiles = first_row(recorded, "stages/codes/tiles", "Boxes2D:colors")
    assert [((c >> 24) & 255, (c >> 16) & 255, (c >> 8) & 255) for c in tiles] == want


def test_the_3d_view_is_gravity_aligned_with_z_the_height(recorded: Path) -> None:
    centres = first_row(recorded, "world/bricks", "Boxes3D:centers")
    up = gravity_estimate(np.radians(2.0)).up_cam  # the frame's estimate, as recorded
    heights = (cam_from_obj()[:, :3, 3] @ up)[[0, 1, 3]]  # the failed pose is not drawn
    np.testing.assert_allclose([c[2] for c in centres], heights, atol=1e-5)
    # the bricks lie flat in the truth; the view shows them tilted by the estimate's 2 deg
    quats = np.array(first_row(recorded, "world/bricks", "Boxes3D:quaternions"))
    rot = Rotation.from_quat(quats).as_matrix()  # xyzw, Rerun's and scipy's order
    np.testing.assert_allclose(np.abs(rot[:, 2, 2]), np.cos(np.radians(2.0)), atol=1e-6)
    picks = first_row(recorded, "world/picks", "Arrows3D:labels")
    assert picks == [f"pick 0 #3 h={heights[2]:.2f}m"]  # the label the MCAP sink uses too


def test_gravity_series_and_the_error_against_truth(recorded: Path) -> None:
    err = [v[0] for v in column(recorded, "gravity/error_deg", "Scalars:scalars")]
    np.testing.assert_allclose(err, 2.0, atol=1e-6)
    assert [v[0] for v in column(recorded, "gravity/valid", "Scalars:scalars")] == [1.0] * 3
    np.testing.assert_allclose(
        [v[0] for v in column(recorded, "gravity/sigma_deg", "Scalars:scalars")], 1.5
    )
    tilt = [v[0] for v in column(recorded, "gravity/tilt_deg", "Scalars:scalars")]
    assert all(30.0 < t < 60.0 for t in tilt)  # the camera looks ~40 degrees down


def test_timings_counts_and_the_per_frame_log_line(recorded: Path) -> None:
    assert [v[0] for v in column(recorded, "timing/detect", "Scalars:scalars")] == [12.5] * 2
    assert [v[0] for v in column(recorded, "timing/gravity", "Scalars:scalars")] == [0.25] * 3
    assert len(column(recorded, "timing/rerun_sink", "Scalars:scalars")) == 3
    assert [v[0] for v in column(recorded, "counts/picks", "Scalars:scalars")] == [1.0, 1.0]
    # sent as columns at flush time, each value still at its own frame's times
    stamps = [T0_NS + i * FRAME_DT_NS for i in range(3)]
    assert sensor_ns(recorded, "timing/detect") == stamps[::2]
    assert sensor_ns(recorded, "timing/gravity") == stamps
    assert sorted(_int_column(recorded, "timing/gravity", "frame")) == [0, 1, 2]
    lines = [txt for _, _, txt in texts(recorded) if txt.startswith("frame 0 ")]
    assert len(lines) == 1
    assert "rank 0 #3" in lines[0] and "1 occluded" in lines[0] and "1 blocked" in lines[0]


def test_diagnostics_appear_in_the_log_at_their_time(recorded: Path) -> None:
    hits = [(t, lvl) for t, lvl, txt in texts(recorded) if txt == "imu: 3 samples out of order"]
    assert hits == [(T0_NS + 250_000_000, "WARN")]


def test_close_writes_a_footer_and_the_blueprint(recorded: Path) -> None:
    reader = RrdReader(recorded)
    assert len(reader.store()) > 0  # store() needs the footer/manifest
    assert [b.kind for b in reader.blueprints()] == ["blueprint"]
    assert reader.recordings()[0].application_id == "jenga-stream"
    views = set()
    for ch in reader.stream(store=reader.blueprints()[0]):
        rb = ch.to_record_batch()
        if "ViewBlueprint:space_origin" in rb.schema.names:
            kind = rb.column("ViewBlueprint:class_identifier").to_pylist()[0][0]
            views.add((kind, rb.column("ViewBlueprint:space_origin").to_pylist()[0][0]))
    assert views >= {
        ("2D", "camera/image"),
        ("2D", "stages/codes"),
        ("3D", "world"),
        ("TextLog", "log"),
        ("TimeSeries", "gravity"),
        ("TimeSeries", "timing"),
        ("TimeSeries", "imu/acc"),
        ("TimeSeries", "imu/gyro"),
    }


def test_close_is_idempotent_and_the_global_recording_is_untouched(tmp_path: Path) -> None:
    sink = RerunSink(tmp_path / "a.rrd")
    sink.write(
        FrameRecord(
            camera_frame(0, truth=False), GravityEstimate.unknown("not given"), frame_result(), {}
        )
    )
    sink.close()
    sink.close()
    with pytest.raises(RuntimeError):
        sink.write(FrameRecord(camera_frame(1), GravityEstimate.unknown("not given"), None, {}))
    assert rr.get_global_data_recording() is None
    lines = texts(tmp_path / "a.rrd")
    assert any("no usable gravity" in txt for _, _, txt in lines)
    assert any("[full]" in txt for _, _, txt in lines)  # the selection's mode, as given


def empty_result() -> FrameResult:
    """No detections at all, and no gravity (vision-only)."""
    r = frame_result()
    none = np.zeros(0, np.int64)
    sel = Selection(
        none,
        (),
        {},
        np.zeros(0),
        None,
        ("structural: no gravity",),
        "vision_only",
        SelectionConfig(),
    )
    poses = Poses(
        np.zeros((0, 4, 4)),
        np.zeros(0, bool),
        none,
        np.zeros(0),
        np.zeros((0, H, W), bool),
        np.zeros((0, 64, 64), np.int32),
        (),
        {},
    )
    return FrameResult(
        image_size=(W, H),
        camera_matrix=K,
        detections=Detections.empty(),
        poses=poses,
        visible_px=np.zeros(0),
        amodal_px=np.zeros(0),
        visib_ratio=np.zeros(0),
        selection=sel,
        gravity=None,
        timings_ms=r.timings_ms,
    )


def test_an_empty_frame_clears_the_overlays_and_says_why(tmp_path: Path) -> None:
    path = tmp_path / "e.rrd"
    with RerunSink(path) as sink:
        sink.write(
            FrameRecord(camera_frame(0), gravity_estimate(), frame_result(gravity_estimate()), {})
        )
        sink.write(
            FrameRecord(
                camera_frame(1, truth=False),
                GravityEstimate.unknown("not given"),
                empty_result(),
                {},
            )
        )
    assert column(path, "camera/image/boxes", "Boxes2D:half_sizes")[-1] == []
    assert column(path, "world/bricks", "Boxes3D:centers")[-1] == []
    assert column(path, "gravity/valid", "Scalars:scalars")[-1] == [0.0]
    line = next(txt for _, _, txt in texts(path) if txt.startswith("frame 1 "))
    assert "no pick" in line and "vision_only" in line and "structural: no gravity" in line
    assert _int_column(path, "world/camera/image", "frame") == [0]  # same K: logged once


def test_masks_paint_fates_with_the_pick_on_top() -> None:
    result = frame_result()
    reasons = result.selection.reasons
    labels = fate_label_image(result, reasons, W, H)
    stack = result.poses.masks.stack()
    both = stack[0] & stack[PICK]
    only_first = stack[0] & ~stack[1:].any(axis=0)
    assert both.any() and only_first.any()
    assert (labels[both] == FATE_CLASS[""]).all()
    assert (labels[only_first] == FATE_CLASS["occluded"]).all()
    assert (labels[~stack.any(axis=0)] == 0).all()


def test_code_mosaic_places_tiles_by_index() -> None:
    tiles = np.zeros((10, 4, 4), np.int32)
    for i in range(10):
        tiles[i] = i + 1
    mosaic, origins = code_mosaic(tiles, style.MOSAIC_GAP)
    gap = style.MOSAIC_GAP_PX
    assert mosaic.shape == (2 * 4 + gap, 8 * 4 + 7 * gap)
    for i, (x, y) in enumerate(origins.astype(int)):
        assert (mosaic[y : y + 4, x : x + 4] == i + 1).all()
    assert tuple(origins[9]) == (1 * (4 + gap), 4 + gap)
    assert (mosaic[:, 4 : 4 + gap] == style.MOSAIC_GAP).all()


@pytest.mark.parametrize("bits", [17, 9, 6, 22])  # 22: above the lookup table's reach
def test_the_fast_code_colouring_matches_the_shared_style(bits: int) -> None:
    codes = np.random.default_rng(bits).integers(-1, 2**bits, (3, 64, 64)).astype(np.int32)
    np.testing.assert_array_equal(colour_codes(codes, bits), code_colours(codes, bits))
    gap = colour_codes(np.full((2, 2), style.MOSAIC_GAP, np.int32), bits)
    assert (gap == 60).all()
    # 7 leading bits: codes that differ only below them share a colour, others do not
    shift = max(bits - style.CODE_COLOUR_BITS, 0)
    same = np.array([5 << shift, (5 << shift) + (1 << shift) - 1])
    assert (code_colours(same, bits)[0] == code_colours(same, bits)[1]).all()
    assert len({tuple(c) for c in code_palette(bits)[: 2**style.CODE_COLOUR_BITS]}) == 128


class FakeServerSink:
    calls: ClassVar[list[dict[str, Any]]] = []

    def __init__(self, **kwargs: Any) -> None:
        FakeServerSink.calls.append(kwargs)
        self.uri = "fake"


def test_serving_binds_loopback_unless_told_otherwise(monkeypatch: pytest.MonkeyPatch) -> None:
    FakeServerSink.calls = []
    monkeypatch.setattr(rerun_sink.rr, "GrpcServerSink", FakeServerSink)
    make_sinks(
        None, serve=True, bind=inspect.signature(RerunSink).parameters["bind"].default, port=None
    )
    make_sinks(None, serve=True, bind="::1", port=9999)
    assert FakeServerSink.calls == [
        {"bind_ip": "127.0.0.1", "port": DEFAULT_GRPC_PORT},
        {"bind_ip": "::1", "port": 9999},
    ]
    with pytest.raises(ValueError, match="IP address"):
        make_sinks(None, serve=True, bind="localhost; 0.0.0.0", port=None)
    with pytest.raises(ValueError, match="needs"):
        make_sinks(None, serve=False, bind="127.0.0.1", port=None)


def listening(port: int) -> set[str]:
    """Local addresses (hex, as /proc/net/tcp writes them) listening on ``port``."""
    out = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            local, state = line.split()[1], line.split()[3]
            addr, p = local.split(":")
            if state == "0A" and int(p, 16) == port:
                out.add(addr)
    return out


@pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="needs Linux /proc/net/tcp")
def test_a_real_server_listens_on_loopback_only(tmp_path: Path) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with RerunSink(tmp_path / "s.rrd", serve=True, port=port) as sink:
        sink.write(
            FrameRecord(camera_frame(0), gravity_estimate(), frame_result(gravity_estimate()), {})
        )
        assert sink.url is not None and "127.0.0.1" in sink.url
        assert sink.url == viewer_url("127.0.0.1", port)  # what the CLI prints for a process
        assert listening(port) == {"0100007F"}  # 127.0.0.1, and not 00000000 (0.0.0.0)
    assert any("viewer: rerun" in txt for _, _, txt in texts(tmp_path / "s.rrd"))
