"""The sinks in a child process: order kept, the records arrive whole (masks as RoI
crops, no full-image stack crosses), a sink's error raised in the caller, every sink
closed."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from sink_probe import ProbeSink, digest, read

from jenga_stream.gravity import GravityEstimate
from jenga_stream.streaming.fake_pipeline import FakePipeline
from jenga_stream.streaming.frames import CameraFrame, ImuSamples
from jenga_stream.streaming.record import FrameRecord
from jenga_stream.streaming.sink_process import SinkFailure, SinkProcess, SinkSpec
from jenga_stream.streaming.sink_thread import SinkCloseError

K = np.array([[615.0, 0, 320.0], [0, 615.0, 240.0], [0, 0, 1]])


UP = GravityEstimate.from_up(np.array([0.0, -1.0, 0.0]))


def _results(n: int) -> list:
    pipe = FakePipeline()
    rgb = np.zeros((480, 640, 3), np.uint8)
    return [pipe(rgb, K, UP) for _ in range(n)]


def _record(i: int, result: object, timings: dict[str, float] | None = None) -> FrameRecord:
    frame = CameraFrame(i, i, np.zeros((480, 640, 3), np.uint8), K, np.eye(4), ImuSamples.empty())
    return FrameRecord(frame, UP, result, timings or {})  # type: ignore[arg-type]


def test_the_sinks_and_the_results_load_without_torch() -> None:
    # the sink process imports these to unpickle results and build its sinks: importing
    # the networks (torch) would cost it seconds at every start
    code = (
        "import sys, recorders.mcap_sink, recorders.rerun_sink, jenga_stream.results, "
        "jenga_stream.streaming.sink_process; print('torch' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_the_cli_offers_exactly_the_sink_process_priorities() -> None:
    from jenga_stream.cli.stream import SINK_PRIORITIES
    from jenga_stream.streaming.sink_process import PRIORITIES

    assert SINK_PRIORITIES == PRIORITIES


def test_the_record_crosses_with_its_mask_crops_and_no_full_image_stack() -> None:
    import pickle

    (result,) = _results(1)
    record = _record(0, result, {"total": 1.0})
    blob = pickle.dumps(("write", (record,)), protocol=5)
    _, (back,) = pickle.loads(blob)
    masks = back.result.poses.masks
    assert np.array_equal(masks.stack(), result.poses.masks.stack())
    assert back.timings_ms == {"total": 1.0} and back.index == 0
    # what crosses is the image plus crops: far less than an (N, H, W) stack would add
    stack_bytes = np.prod(result.poses.masks.shape)
    assert len(blob) < 640 * 480 * 3 + stack_bytes / 4
    assert sum(c.size for c in masks.crops) < stack_bytes / 10


def test_writes_and_diagnostics_arrive_in_order_in_another_process(tmp_path: Path) -> None:
    results = _results(6)
    a, b = tmp_path / "a.jsonl", tmp_path / "b.jsonl"
    sinks = SinkProcess([SinkSpec(ProbeSink, (a,)), SinkSpec(ProbeSink, (b,))], depth=2)
    for i, r in enumerate(results):
        sinks.write(_record(i, r if i != 2 else None, {"total": float(i)}))
        if i == 3:
            sinks.diagnostic(33, "info", "note")
    sinks.close()
    for path in (a, b):
        got = read(path)
        assert [g["call"] for g in got] == ["write"] * 4 + ["diagnostic"] + ["write"] * 2 + [
            "close"
        ]
        writes = [g for g in got if g["call"] == "write"]
        assert [w["frame"] for w in writes] == list(range(6))
        assert all(w["pid"] != os.getpid() for w in writes)
        if hasattr(os, "SCHED_IDLE"):  # the default: only the CPU nothing else wants
            assert all(w["policy"] == os.SCHED_IDLE for w in writes)
        assert [w["timings"] for w in writes] == [{"total": float(i)} for i in range(6)]
        for w, r in zip(writes, results, strict=True):
            if w["frame"] == 2:
                assert w["masks"] is None and w["picks"] is None
            else:
                assert w["masks"] == [list(r.poses.masks.shape), digest(r.poses.masks.stack())]
                assert w["picks"] == r.selection.picks.tolist()
    assert sinks.cpu_s is not None and sinks.cpu_s >= 0.0
    with pytest.raises(RuntimeError, match="closed"):
        sinks.write(99)  # type: ignore[arg-type]


def test_the_nice_priority_lowers_the_child_and_a_bad_one_is_refused(tmp_path: Path) -> None:
    (result,) = _results(1)
    path = tmp_path / "a.jsonl"
    sinks = SinkProcess([SinkSpec(ProbeSink, (path,))], priority="nice")
    sinks.write(_record(0, result))
    sinks.close()
    (write,) = [g for g in read(path) if g["call"] == "write"]
    assert write["nice"] == min(os.nice(0) + 10, 19)
    if hasattr(os, "sched_getscheduler"):
        assert write["policy"] == os.sched_getscheduler(0)  # not idle
    with pytest.raises(ValueError, match="priority must be one of"):
        SinkProcess([SinkSpec(ProbeSink, (path,))], priority="low")


def test_a_failing_sink_is_reported_and_every_sink_still_closes(tmp_path: Path) -> None:
    bad, good = tmp_path / "bad.jsonl", tmp_path / "good.jsonl"
    sinks = SinkProcess(
        [SinkSpec(ProbeSink, (bad,), {"fail_at": 3}), SinkSpec(ProbeSink, (good,))], depth=1
    )
    with pytest.raises(SinkFailure, match="ProbeSink: OSError: disk full"):
        for i in range(200):
            sinks.write(i)  # type: ignore[arg-type]
        sinks.close()
    sinks.close()  # nothing more to raise: the failure was reported once
    # nothing after the failing frame reached either sink; both were closed
    assert [g.get("frame") for g in read(good)] == [0, 1, 2, None]
    assert read(bad)[-1] == {"call": "close"}


def test_a_sink_that_cannot_start_or_close_is_named(tmp_path: Path) -> None:
    with pytest.raises(SinkFailure, match="ProbeSink could not start: IsADirectoryError"):
        SinkProcess([SinkSpec(ProbeSink, (tmp_path,))])  # a directory: cannot open
    closing = SinkProcess([SinkSpec(ProbeSink, (tmp_path / "c.jsonl",), {"fail_close": True})])
    closing.write(0)  # type: ignore[arg-type]
    with pytest.raises(SinkCloseError, match="ProbeSink: cannot finalise"):
        closing.close()


def test_the_child_outlives_a_ctrl_c_and_finalises_when_orphaned(tmp_path: Path) -> None:
    """Ctrl-C reaches the whole process group: the child ignores it (the runner closes
    the sinks in order). With its parent gone, it closes the sinks and exits."""
    import signal
    import subprocess
    import sys
    import time

    script = f"""
import sys, time
sys.path.insert(0, {str(Path(__file__).parent)!r})
from sink_probe import ProbeSink
from jenga_stream.streaming.sink_process import SinkProcess, SinkSpec
s = SinkProcess([SinkSpec(ProbeSink, ({str(tmp_path / "o.jsonl")!r},))])
s.write(1)
print(s._process.pid, flush=True)
time.sleep(60)
"""
    parent = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    assert parent.stdout is not None
    child = int(parent.stdout.readline())
    os.kill(child, signal.SIGINT)  # as a terminal's Ctrl-C would, to the child too
    time.sleep(0.5)
    os.kill(child, 0)  # still alive
    parent.kill()  # no close(): the child must notice and finalise by itself
    parent.wait()
    parent.stdout.close()
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        got = read(tmp_path / "o.jsonl") if (tmp_path / "o.jsonl").exists() else []
        if got and got[-1] == {"call": "close"}:
            break
        time.sleep(0.2)
    assert [g["call"] for g in got] == ["write", "close"]
