"""The streaming commands in-process: ``record`` round trips through McapSource, bad input
ends with one line and exit status 2, and (with shipped pose weights) ``replay``/``live``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.writer import Writer

from jenga_stream.cli import main
from jenga_stream.geometry import invert
from jenga_stream.pose.infer import WEIGHTS as POSE_WEIGHTS
from jenga_stream.runtime.choice import choose
from jenga_stream.scene import as_matrix
from jenga_stream.streaming import topics as tp
from jenga_stream.streaming.mcap import McapSource
from jenga_stream.streaming.synthetic import EPOCH_NS, LiveConfig, LiveLikeSource
from recorders import ros2_msgs as rm

FPS = 15.0
NO_WEIGHTS = not POSE_WEIGHTS.exists()
needs_weights = pytest.mark.skipif(NO_WEIGHTS, reason=f"no shipped pose weights {POSE_WEIGHTS}")


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """``record --frames 3`` in both formats (rendering: ~1-2 s each)."""
    out = tmp_path_factory.mktemp("rec")
    paths = {}
    for fmt in ("ros2", "foxglove"):
        path = out / f"{fmt}.mcap"
        assert main(["record", "--frames", "3", "--out", str(path), "--format", fmt]) == 0
        paths[fmt] = path
    return paths


def expected_truth() -> tuple[LiveLikeSource, np.ndarray]:
    """The scene and trajectory ``record --seed 0`` renders (nothing is rendered here)."""
    src = LiveLikeSource(LiveConfig(fps=FPS, frames=3, realtime=False, seed=0))
    src.close()
    world_from_obj = np.stack([as_matrix(b.world_from_obj) for b in src.spec.bricks])
    return src, world_from_obj


@pytest.mark.render
@pytest.mark.parametrize("fmt", ["ros2", "foxglove"])
def test_record_round_trips_through_mcap_source(recordings: dict[str, Path], fmt: str) -> None:
    path = recordings[fmt]
    src = McapSource(path)
    frames = list(src)
    assert src.read_error is None
    assert src.stats["frames"] == 3
    want = {
        "ros2": (tp.RS_COLOR_COMPRESSED, tp.RS_COLOR_INFO, tp.RS_IMU),
        "foxglove": (tp.FG_IMAGE, tp.FG_CALIBRATION, tp.FG_IMU),
    }[fmt]
    assert (src.topics.image, src.topics.camera_info, src.topics.imu) == want
    assert [f.t_ns for f in frames] == [EPOCH_NS + round(i / FPS * 1e9) for i in range(3)]
    live, world_from_obj = expected_truth()
    for f in frames:
        assert f.rgb.shape == (480, 640, 3) and f.rgb.std() > 5
        np.testing.assert_allclose(f.camera_matrix, live.camera_matrix, atol=1e-9)
        np.testing.assert_allclose(f.cam_from_imu, live.cam_from_imu, atol=1e-9)
        assert f.truth is not None
        world_from_cam = live.trajectory.world_from_cam((f.t_ns - EPOCH_NS) * 1e-9)
        np.testing.assert_allclose(
            f.truth.cam_from_obj, invert(world_from_cam) @ world_from_obj, atol=1e-9
        )
        np.testing.assert_array_equal(f.truth.graspable, live.graspable)
        np.testing.assert_allclose(f.truth.up_cam, world_from_cam[:3, :3].T @ [0, 0, 1], atol=1e-9)
        assert len(f.imu) and 0 <= f.t_ns - f.imu.t_ns[-1] < 5_000_000  # up to the image
    # every 200 Hz sample of 0 .. 2/15 s, once
    imu_t = np.concatenate([f.imu.t_ns for f in frames])
    np.testing.assert_array_equal(imu_t, EPOCH_NS + np.arange(len(imu_t)) * 5_000_000)
    assert len(imu_t) == int(2 / FPS * 200) + 1


# -- bad input: exit status 2, one line, no traceback ------------------------------------


def one_error_line(capsys: pytest.CaptureFixture[str], command: str) -> str:
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert "Traceback" not in err
    errors = [line for line in lines if line.startswith(f"jenga-stream {command}: error: ")]
    assert len(errors) == 1, err
    assert all(not line.startswith(" ") for line in lines), err  # no continuation lines
    return errors[0]


def imu_only_mcap(path: Path) -> Path:
    with open(path, "wb") as f:
        w = Writer(f)
        schemas = {dt: w.register_msgdef(dt, rm.msgdef(dt)) for dt in (rm.IMU, rm.TF_MESSAGE)}
        t = 1_700_000_000_000_000_000
        imu = rm.imu(t, "imu", acc=[0.0, -9.8, 0.0], gyro=[0.0, 0.0, 0.0])
        w.write_message(tp.RS_IMU, schemas[rm.IMU], imu, log_time=t)
        tf = rm.tf_message([rm.transform_stamped(t, "a", "b", np.eye(4))])
        w.write_message(tp.TF_STATIC, schemas[rm.TF_MESSAGE], tf, log_time=t)
        w.finish()
    return path


def test_record_refuses_an_existing_output(tmp_path: Path, capsys) -> None:
    out = tmp_path / "x.mcap"
    out.write_bytes(b"keep me")
    assert main(["record", "--frames", "1", "--out", str(out)]) == 2
    assert "exists; use --force" in one_error_line(capsys, "record")
    assert out.read_bytes() == b"keep me"


def test_record_refuses_impossible_settings(tmp_path: Path, capsys) -> None:
    assert main(["record", "--frames", "0", "--out", str(tmp_path / "y.mcap")]) == 2
    assert "frames must be at least 1" in one_error_line(capsys, "record")
    assert not (tmp_path / "y.mcap").exists()


def test_replay_refuses_to_write_over_its_input(tmp_path: Path, capsys) -> None:
    src = imu_only_mcap(tmp_path / "in.mcap")
    before = src.read_bytes()
    for flag in ("--mcap", "--rrd", "--summary"):
        assert main(["replay", str(src), flag, str(src), "--force"]) == 2
        assert "is the input file" in one_error_line(capsys, "replay")
    # the same file under another spelling is still the input
    other = tmp_path / "sub" / ".." / "in.mcap"
    (tmp_path / "sub").mkdir()
    assert main(["replay", str(src), "--mcap", str(other)]) == 2
    assert "is the input file" in one_error_line(capsys, "replay")
    assert src.read_bytes() == before


def test_replay_refuses_existing_outputs_without_force(tmp_path: Path, capsys) -> None:
    src = imu_only_mcap(tmp_path / "in.mcap")
    rrd = tmp_path / "old.rrd"
    rrd.write_bytes(b"an earlier run")
    assert main(["replay", str(src), "--rrd", str(rrd)]) == 2
    assert f"{rrd} exists; use --force" in one_error_line(capsys, "replay")
    assert rrd.read_bytes() == b"an earlier run"


def test_a_refused_replay_deletes_nothing_even_with_force(tmp_path: Path, capsys) -> None:
    src = imu_only_mcap(tmp_path / "in.mcap")
    rrd = tmp_path / "old.rrd"
    rrd.write_bytes(b"an earlier run")
    # the second output is the input: refused before anything is replaced
    assert main(["replay", str(src), "--rrd", str(rrd), "--mcap", str(src), "--force"]) == 2
    assert "is the input file" in one_error_line(capsys, "replay")
    assert rrd.read_bytes() == b"an earlier run"
    assert main(["replay", str(src), "--rrd", str(rrd), "--summary", str(rrd), "--force"]) == 2
    assert "same path" in one_error_line(capsys, "replay")
    assert rrd.read_bytes() == b"an earlier run"


def test_a_bad_selection_is_refused_before_any_output_is_replaced(tmp_path: Path, capsys) -> None:
    src = imu_only_mcap(tmp_path / "in.mcap")
    rrd = tmp_path / "old.rrd"
    rrd.write_bytes(b"an earlier run")
    sel = tmp_path / "sel.yaml"
    sel.write_text("eps_vis: 0.9\neps_vis_fallback: [0.95]\n")
    for cmd in (["replay", str(src)], ["live", "--frames", "1"]):
        assert main([*cmd, "--rrd", str(rrd), "--force", "--selection", str(sel)]) == 2
        assert "eps_vis_fallback must descend" in one_error_line(capsys, cmd[0])
        assert rrd.read_bytes() == b"an earlier run"
    assert main(["replay", str(src), "--selection", "nonesuch"]) == 2
    assert "unknown selection 'nonesuch'" in one_error_line(capsys, "replay")


def test_no_camera_topic_lists_the_topics_on_one_line(tmp_path: Path, capsys) -> None:
    src = imu_only_mcap(tmp_path / "imu_only.mcap")
    assert main(["replay", str(src)]) == 2
    line = one_error_line(capsys, "replay")
    assert "no camera image topic" in line
    assert tp.RS_IMU in line and "sensor_msgs/msg/Imu" in line and tp.TF_STATIC in line
    assert "--topics image=" in line


def test_a_topic_that_is_not_there(tmp_path: Path, capsys) -> None:
    src = imu_only_mcap(tmp_path / "imu_only.mcap")
    assert main(["replay", str(src), "--topics", "image=/nope"]) == 2
    line = one_error_line(capsys, "replay")
    assert "'/nope' is not in this file" in line and tp.RS_IMU in line
    assert main(["replay", str(src), "--topics", "colour=/nope"]) == 2
    assert "bad --topics item" in one_error_line(capsys, "replay")


@pytest.mark.parametrize("content", [b"", b"definitely not an mcap file", b"\x89MCAP"])
def test_not_an_mcap_file(tmp_path: Path, capsys, content: bytes) -> None:
    src = tmp_path / "junk.mcap"
    src.write_bytes(content)
    assert main(["replay", str(src)]) == 2
    assert "not an MCAP file" in one_error_line(capsys, "replay")


def test_a_missing_input_file(tmp_path: Path, capsys) -> None:
    assert main(["replay", str(tmp_path / "gone.mcap")]) == 2
    assert "no such file" in one_error_line(capsys, "replay")


def test_unloadable_pose_weights(tmp_path: Path, capsys, recordings: dict[str, Path]) -> None:
    missing = tmp_path / "nope.pt"
    out = tmp_path / "out.mcap"
    args = ["replay", str(recordings["ros2"]), "--pose-weights", str(missing), "--mcap", str(out)]
    assert main(args) == 2
    line = one_error_line(capsys, "replay")
    assert "cannot load the networks" in line and "nope.pt" in line
    assert not out.exists()


def test_live_refuses_a_bad_rate(capsys) -> None:
    assert main(["live", "--fps", "0", "--frames", "1"]) == 2
    assert "fps" in one_error_line(capsys, "live")


# -- with the shipped networks -----------------------------------------------------------


def assert_outputs_readable(rrd: Path, mcap: Path, frames: int) -> None:
    from rerun.chunk import RrdReader

    assert rrd.exists() and mcap.exists()
    assert len(RrdReader(rrd).store()) > 0  # finalised (footer)
    with open(mcap, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None  # finalised
        results = [m for _, c, m in reader.iter_messages() if c.topic == "/pipeline/result"]
    assert len(results) == frames
    for m in results:  # the runner tracks: every pick names its brick's identity
        rec = json.loads(m.data)
        for pick in rec["picks"]:
            assert pick["track_id"] >= 0
            assert rec["detections"][pick["index"]]["track_id"] == pick["track_id"]


@needs_weights
def test_replay_with_the_networks(tmp_path: Path, capsys, recordings: dict[str, Path]) -> None:
    from rerun.chunk import RrdReader

    rrd, mcap, summary = tmp_path / "r.rrd", tmp_path / "r.mcap", tmp_path / "s.json"
    args = ["replay", str(recordings["ros2"]), "--rrd", str(rrd), "--mcap", str(mcap)]
    assert main([*args, "--max-frames", "2", "--no-progress", "--summary", str(summary)]) == 0
    captured = capsys.readouterr()
    out = captured.out
    assert "frames 2 processed" in out and f"wrote {rrd}" in out and f"wrote {mcap}" in out
    assert_outputs_readable(rrd, mcap, 2)
    # the runtime choice is printed at start and recorded in every output
    want = choose()
    assert captured.err.startswith("replaying") and want.describe() in captured.err
    assert f"networks on {want.backend} {want.precision}" in out
    recorded = json.loads(summary.read_text())["runtime"]
    assert recorded["backend"] == want.backend and recorded["cpu"]["model"] == want.cpu.model
    with open(mcap, "rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert json.loads(meta["jenga-stream"]["runtime"]) == recorded
    props = [
        ch.to_record_batch()
        for ch in RrdReader(rrd).stream()
        if ch.entity_path == "/__properties/jenga_stream"
    ]
    assert json.loads(props[0].column("runtime").to_pylist()[0][0]) == recorded


@needs_weights
@pytest.mark.render
def test_live_with_the_networks(tmp_path: Path, capsys) -> None:
    rrd, mcap = tmp_path / "l.rrd", tmp_path / "l.mcap"
    args = ["live", "--frames", "2", "--fast", "--rrd", str(rrd), "--mcap", str(mcap)]
    assert main([*args, "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "frames 2 processed, 0 skipped, 0 dropped" in out
    assert "selection vs ground truth over 2 frames" in out  # the live source has truth
    assert_outputs_readable(rrd, mcap, 2)


def test_no_track_turns_the_tracker_off(
    tmp_path: Path, capsys, monkeypatch, recordings: dict[str, Path]
) -> None:
    from jenga_stream.cli import stream as cli_stream
    from jenga_stream.streaming.fake_pipeline import FakePipeline

    monkeypatch.setattr(cli_stream, "_pipeline", lambda args, sel: FakePipeline(selection=sel))
    got = {}
    for flag in ((), ("--no-track",)):
        summary, out = tmp_path / f"s{len(flag)}.json", tmp_path / f"o{len(flag)}.mcap"
        args = ["replay", str(recordings["ros2"]), "--mcap", str(out), "--summary", str(summary)]
        assert main([*args, "--max-frames", "3", "--no-progress", *flag]) == 0
        with open(out, "rb") as f:
            recs = [
                json.loads(m.data)
                for _, c, m in make_reader(f).iter_messages()
                if c.topic == "/pipeline/result"
            ]
        got[flag] = (json.loads(summary.read_text())["tracking"], recs)
    capsys.readouterr()
    tracking, recs = got[()]
    assert tracking["frames"] == 3 and all(r["picks"][0]["track_id"] >= 0 for r in recs)
    tracking, recs = got[("--no-track",)]
    assert tracking is None and all(r["picks"][0]["track_id"] == -1 for r in recs)


def test_the_sink_process_writes_the_same_picks_as_the_worker_thread(
    tmp_path: Path, capsys, monkeypatch, recordings: dict[str, Path]
) -> None:
    from jenga_stream.cli import stream as cli_stream
    from jenga_stream.streaming.fake_pipeline import FakePipeline

    monkeypatch.setattr(cli_stream, "_pipeline", lambda args, sel: FakePipeline(selection=sel))
    picks = {}
    for flag in ((), ("--sink-process",)):
        rrd, mcap = tmp_path / f"p{len(flag)}.rrd", tmp_path / f"p{len(flag)}.mcap"
        args = ["replay", str(recordings["ros2"]), "--rrd", str(rrd), "--mcap", str(mcap)]
        assert main([*args, "--max-frames", "3", "--no-progress", *flag]) == 0
        printed = capsys.readouterr()
        # the sink process's own CPU a frame, beside its wall time (waits included)
        assert ("ms of it CPU" in printed.out + printed.err) == bool(flag)
        assert_outputs_readable(rrd, mcap, 3)
        with open(mcap, "rb") as f:
            picks[flag] = [
                json.loads(m.data)["picks"]
                for _, c, m in make_reader(f).iter_messages()
                if c.topic == "/pipeline/result"
            ]
    capsys.readouterr()
    assert picks[()] == picks[("--sink-process",)] and len(picks[()]) == 3
    # one way of writing the sinks at a time
    with pytest.raises(SystemExit):
        main(["replay", str(recordings["ros2"]), "--sync-sinks", "--sink-process"])
    capsys.readouterr()


def test_a_sink_that_cannot_start_in_the_sink_process_is_one_error_line(
    tmp_path: Path, capsys, monkeypatch, recordings: dict[str, Path]
) -> None:
    from jenga_stream.cli import stream as cli_stream
    from jenga_stream.streaming.fake_pipeline import FakePipeline

    monkeypatch.setattr(cli_stream, "_pipeline", lambda args, sel: FakePipeline(selection=sel))
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")
    out = blocker / "x.mcap"  # its parent is a file: the sink cannot open it
    args = ["replay", str(recordings["ros2"]), "--mcap", str(out), "--sink-process"]
    assert main([*args, "--no-progress"]) == 2
    line = one_error_line(capsys, "replay")
    assert "the sink process did not start" in line and "McapSink" in line
