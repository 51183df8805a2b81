"""The runner with a fake pipeline and recording sinks: order, skips, interrupts, closing."""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Collection, Iterator
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from jenga_stream.gravity import GravityEstimate
from jenga_stream.streaming import run_summary
from jenga_stream.streaming.frames import CameraFrame, ImuSamples
from jenga_stream.streaming.record import FrameRecord
from jenga_stream.streaming.run_summary import RunSummary, StageTimes
from jenga_stream.streaming.runner import Runner
from jenga_stream.streaming.sink import FrameList

T0 = 1_700_000_000_000_000_000
FRAME_NS = 100_000_000
IMU_NS = 5_000_000
K = np.array([[50.0, 0.0, 16.0], [0.0, 50.0, 12.0], [0.0, 0.0, 1.0]])


def frame(i: int, *, notes: tuple[str, ...] = ()) -> CameraFrame:
    """A tiny frame carrying the 20 samples of a level IMU at rest since the previous one."""
    t = T0 + i * FRAME_NS
    imu_t = t - np.arange(19, -1, -1, dtype=np.int64) * IMU_NS
    return CameraFrame(
        index=i,
        t_ns=t,
        rgb=np.full((24, 32, 3), i, np.uint8),
        camera_matrix=K,
        cam_from_imu=np.eye(4),
        imu=ImuSamples(imu_t, np.tile([0.0, -9.81, 0.0], (20, 1)), np.zeros((20, 3))),
        notes=notes,
    )


class FakePipeline:
    """Returns a minimal FrameResult look-alike; ValueError for the frames in ``refuse``."""

    def __init__(
        self, refuse: Collection[int] = (), picks: int = 1, fail: Collection[int] = ()
    ) -> None:
        self.refuse, self.fail, self.picks = set(refuse), set(fail), picks
        self.calls: list[tuple[int, GravityEstimate]] = []

    def __call__(self, rgb: np.ndarray, k: np.ndarray, g: GravityEstimate) -> Any:
        index = int(rgb[0, 0, 0])
        self.calls.append((index, g))
        if index in self.refuse:
            raise ValueError(f"bad image {index}")
        if index in self.fail:
            raise RuntimeError("the network crashed")
        return SimpleNamespace(
            index=index,
            timings_ms={"detect": 10.0 + index, "total": 20.0 + index},
            selection=SimpleNamespace(picks=np.arange(self.picks)),
        )


class RecordingSink:
    def __init__(self, log: list[tuple[Any, ...]], name: str = "sink") -> None:
        self.log, self.name = log, name
        self.closes = 0

    def write(self, record: FrameRecord) -> None:
        result = record.result
        self.log.append(
            (
                self.name,
                "write",
                record.index,
                None if result is None else result.index,
                record.gravity,
            )  # type: ignore[attr-defined]
        )

    def diagnostic(self, t_ns: int, level: str, text: str) -> None:
        self.log.append((self.name, "diagnostic", t_ns, level, text))

    def close(self) -> None:
        self.closes += 1
        self.log.append((self.name, "close"))


class FailingCloseSink(RecordingSink):
    def close(self) -> None:
        super().close()
        raise OSError("disk full")


class SignalOnCloseSink(RecordingSink):
    """A second SIGTERM arrives while this sink finalises its file."""

    def close(self) -> None:
        self.closes += 1
        os.kill(os.getpid(), signal.SIGTERM)
        self.log.append((self.name, "close"))  # only reached if close was not interrupted


class Source:
    """Frames 0..n-1; ``interrupt`` raises (or signals) after that many frames."""

    def __init__(self, n: int, *, after: int | None = None, how: str = "", dropped: int = 0):
        self.n, self.after, self.how, self.dropped = n, after, how, dropped
        self.closed = 0

    def __iter__(self) -> Iterator[CameraFrame]:
        for i in range(self.n):
            if i == self.after:
                if self.how == "sigint":
                    raise KeyboardInterrupt
                os.kill(os.getpid(), signal.SIGTERM)
            yield frame(i)

    def take_diagnostics(self) -> list[tuple[int, str, str]]:
        return []

    def close(self) -> None:
        self.closed += 1


def run(
    source: Any, pipeline: Any, sinks: list[Any], *, sink_thread: bool = False, **kw: Any
) -> tuple[Runner, RunSummary]:
    runner = Runner(  # track=False: the fake pipeline returns a look-alike result
        source, pipeline, sinks, progress=False, track=False, sink_thread=sink_thread
    )
    return runner, runner.run(**kw)


@pytest.fixture(params=[False, True], ids=["sync-sinks", "sink-thread"])
def sink_thread(request: pytest.FixtureRequest) -> bool:
    """Run the test with the sinks written in the frame loop and from the worker thread."""
    return bool(request.param)


def writes(log: list[tuple[Any, ...]], name: str) -> list[tuple[int, Any]]:
    return [(e[2], e[3]) for e in log if e[0] == name and e[1] == "write"]


@pytest.fixture
def restore_sigterm() -> Iterator[None]:
    before = signal.getsignal(signal.SIGTERM)
    yield
    signal.signal(signal.SIGTERM, before)


def test_every_frame_reaches_every_sink_in_order(sink_thread: bool) -> None:
    log: list[tuple[Any, ...]] = []
    sinks = [RecordingSink(log, "a"), RecordingSink(log, "b")]
    source = Source(5, dropped=2)
    pipeline = FakePipeline(picks=2)
    runner, summary = run(source, pipeline, sinks, sink_thread=sink_thread)
    for name in ("a", "b"):
        assert writes(log, name) == [(i, i) for i in range(5)]
    # per frame: a then b; then both closed, once, after the last write
    assert [e[:3] for e in log[:4]] == [
        ("a", "write", 0),
        ("b", "write", 0),
        ("a", "write", 1),
        ("b", "write", 1),
    ]
    assert log[-2:] == [("a", "close"), ("b", "close")]
    assert [s.closes for s in sinks] == [1, 1] and source.closed == 1
    assert (summary.frames, summary.skipped, summary.dropped) == (5, 0, 2)
    assert (summary.picks, summary.frames_with_picks) == (10, 5)
    assert summary.interrupted == "" and summary.wall_s > 0
    # the runner's gravity goes to the pipeline and the sinks: level IMU -> up = -y
    g = [e[4] for e in log if e[0] == "a" and e[1] == "write"]
    assert [p[1] for p in pipeline.calls] == g
    assert all(e.valid for e in g[1:]) and summary.gravity_valid >= 4
    np.testing.assert_allclose(g[-1].up_cam, [0.0, -1.0, 0.0], atol=1e-9)
    assert runner.gravity.accepted == 100
    assert set(summary.stage_ms) == {"gravity", "detect", "total", "sinks"}
    assert summary.stage_ms["detect"].exact == [10.0, 11.0, 12.0, 13.0, 14.0]
    # threaded: the worker's own time is reported beside the loop's wait
    assert (summary.sink_worker_ms is not None) == sink_thread
    assert ("sinks off the loop" in summary.text()) == sink_thread


def test_max_frames_stops_early(sink_thread: bool) -> None:
    log: list[tuple[Any, ...]] = []
    source = Source(10)
    _, summary = run(
        source,
        FakePipeline(refuse={1}),
        [RecordingSink(log)],
        max_frames=3,
        sink_thread=sink_thread,
    )
    assert writes(log, "sink") == [(0, 0), (1, None), (2, 2)]
    assert (summary.frames, summary.skipped) == (2, 1)
    assert log[-1] == ("sink", "close") and source.closed == 1


def test_a_frame_the_pipeline_refuses_is_skipped_and_said(sink_thread: bool) -> None:
    log: list[tuple[Any, ...]] = []
    sinks = [RecordingSink(log, "a"), RecordingSink(log, "b")]
    _, summary = run(Source(4), FakePipeline(refuse={2}), sinks, sink_thread=sink_thread)
    assert writes(log, "a") == [(0, 0), (1, 1), (2, None), (3, 3)]
    assert writes(log, "b") == writes(log, "a")
    diag = [e for e in log if e[1] == "diagnostic"]
    stamp = T0 + 2 * FRAME_NS
    assert [e[:4] for e in diag] == [("a", "diagnostic", stamp, "error")] + [
        ("b", "diagnostic", stamp, "error")
    ]
    assert diag[0][4] == diag[1][4] == "frame 2 skipped: bad image 2"
    # said before the frame's (empty) write, so a viewer shows it with the frame
    written = next(i for i, e in enumerate(log) if e[:3] == ("a", "write", 2))
    assert log.index(diag[0]) < written
    assert (summary.frames, summary.skipped) == (3, 1)
    assert summary.diagnostics == ["frame 2 skipped: bad image 2"]
    assert "detect" in summary.stage_ms and len(summary.stage_ms["gravity"]) == 4
    assert len(summary.stage_ms["detect"]) == 3


def test_frame_notes_become_warnings(sink_thread: bool) -> None:
    log: list[tuple[Any, ...]] = []
    source = FrameList([frame(0, notes=("camera_info missing: last K used",)), frame(1)])
    _, summary = run(source, FakePipeline(), [RecordingSink(log)], sink_thread=sink_thread)
    assert [e for e in log if e[1] == "diagnostic"] == [
        ("sink", "diagnostic", T0, "warning", "frame 0: camera_info missing: last K used")
    ]
    assert summary.diagnostics == ["frame 0: camera_info missing: last K used"]


def test_ctrl_c_mid_stream_closes_every_sink_once(sink_thread: bool) -> None:
    log: list[tuple[Any, ...]] = []
    sinks = [RecordingSink(log, "a"), RecordingSink(log, "b")]
    source = Source(6, after=3, how="sigint")
    _, summary = run(source, FakePipeline(), sinks, sink_thread=sink_thread)
    assert summary.interrupted == "SIGINT" and summary.frames == 3
    assert writes(log, "a") == [(0, 0), (1, 1), (2, 2)]
    assert [s.closes for s in sinks] == [1, 1] and source.closed == 1
    assert "(stopped: SIGINT)" in summary.text()


def test_ctrl_c_inside_the_pipeline_closes_every_sink_once(sink_thread: bool) -> None:
    class Interrupting(FakePipeline):
        def __call__(self, rgb: np.ndarray, k: np.ndarray, g: GravityEstimate) -> Any:
            if int(rgb[0, 0, 0]) == 1:
                raise KeyboardInterrupt
            return super().__call__(rgb, k, g)

    log: list[tuple[Any, ...]] = []
    sinks = [RecordingSink(log, "a"), RecordingSink(log, "b")]
    _, summary = run(Source(4), Interrupting(), sinks, sink_thread=sink_thread)
    assert summary.interrupted == "SIGINT" and writes(log, "a") == [(0, 0)]
    assert [s.closes for s in sinks] == [1, 1]


@pytest.mark.skipif(not hasattr(signal, "SIGTERM") or os.name == "nt", reason="POSIX signals")
def test_sigterm_ends_the_run_cleanly_and_restores_the_handler(
    restore_sigterm: None, sink_thread: bool
) -> None:
    def previous(signum: int, frame: Any) -> None:  # must be back in place after the run
        raise AssertionError("the run's own handler should have been active")

    signal.signal(signal.SIGTERM, previous)
    log: list[tuple[Any, ...]] = []
    sinks = [RecordingSink(log, "a"), RecordingSink(log, "b")]
    source = Source(6, after=2)
    _, summary = run(source, FakePipeline(), sinks, sink_thread=sink_thread)
    assert summary.interrupted == "SIGTERM" and summary.frames == 2
    assert writes(log, "b") == [(0, 0), (1, 1)]
    assert [s.closes for s in sinks] == [1, 1] and source.closed == 1
    assert signal.getsignal(signal.SIGTERM) is previous


@pytest.mark.skipif(os.name == "nt", reason="POSIX signals")
def test_a_second_sigterm_while_closing_does_not_abandon_the_sinks(
    restore_sigterm: None, sink_thread: bool
) -> None:
    log: list[tuple[Any, ...]] = []
    sinks = [SignalOnCloseSink(log, "a"), RecordingSink(log, "b")]
    source = Source(5, after=2)
    _, summary = run(source, FakePipeline(), sinks, sink_thread=sink_thread)
    assert ("a", "close") in log and ("b", "close") in log  # a's close ran to its end
    assert [s.closes for s in sinks] == [1, 1] and source.closed == 1
    assert summary.interrupted == "SIGTERM"


def test_a_sink_that_fails_to_close_does_not_stop_the_others(
    restore_sigterm: None, sink_thread: bool
) -> None:
    before = signal.getsignal(signal.SIGTERM)
    log: list[tuple[Any, ...]] = []
    sinks = [RecordingSink(log, "a"), FailingCloseSink(log, "b"), RecordingSink(log, "c")]
    source = Source(2)
    runner = Runner(
        source, FakePipeline(), sinks, progress=False, track=False, sink_thread=sink_thread
    )
    with pytest.raises(RuntimeError, match=r"sinks failed to close: FailingCloseSink: disk full"):
        runner.run()
    assert [s.closes for s in sinks] == [1, 1, 1] and source.closed == 1
    assert runner.summary.frames == 2  # the summary is still there to report
    assert signal.getsignal(signal.SIGTERM) is before  # the run's handler is gone


def test_a_frame_the_pipeline_fails_on_is_skipped_with_the_error_type(sink_thread: bool) -> None:
    log: list[tuple[Any, ...]] = []
    sinks = [RecordingSink(log, "a"), RecordingSink(log, "b")]
    source = Source(3)
    _, summary = run(source, FakePipeline(fail={1}), sinks, sink_thread=sink_thread)
    assert writes(log, "a") == [(0, 0), (1, None), (2, 2)]
    assert (summary.frames, summary.skipped) == (2, 1)
    assert "frame 1 skipped: RuntimeError: the network crashed" in summary.diagnostics
    assert [s.closes for s in sinks] == [1, 1] and source.closed == 1


def test_progress_lines_every_ten_frames(capsys: pytest.CaptureFixture[str]) -> None:
    Runner(Source(21), FakePipeline(), [], progress=True, track=False).run()
    err = capsys.readouterr().err.splitlines()
    assert [line.split(",")[0].strip() for line in err] == ["10 frames", "20 frames"]
    assert "30 ms/frame" in err[1]  # median "total" of frames 0..19 is 29.5 -> 30


def test_summary_text_and_dict() -> None:
    s = RunSummary(frames=4, skipped=1, dropped=3, frames_with_picks=2, picks=3, gravity_valid=3)
    s.add_timings({"detect": 10.0, "total": 30.0})
    s.add_timings({"detect": 14.0, "total": 50.0})
    s.wall_s = 2.0
    s.diagnostics = [f"d{i}" for i in range(12)]
    s.interrupted = "SIGTERM"
    lines = s.text().splitlines()
    assert lines[0] == "frames 4 processed, 1 skipped, 3 dropped (stopped: SIGTERM)"
    assert lines[1] == "picks 3 in 2 frames; gravity valid in 3/4 frames"
    assert lines[2] == "ms per stage (p50): detect 12.0, total 40.0"
    assert lines[3] == "2.00 frames/s over 2.0 s"
    assert lines[4:14] == [f"  ! d{i}" for i in range(10)]
    assert lines[14] == "  ! ... and 2 more diagnostics" and len(lines) == 15
    d = s.as_dict()
    assert d["ms_p50"] == {"detect": 12.0, "total": 40.0}
    assert (d["frames"], d["skipped"], d["dropped"], d["interrupted"]) == (4, 1, 3, "SIGTERM")
    assert len(d["diagnostics"]) == 12
    assert RunSummary().text().splitlines() == [
        "frames 0 processed, 0 skipped, 0 dropped",
        "picks 0 in 0 frames; gravity valid in 0/0 frames",
    ]


def test_stage_times_stay_bounded_and_their_median_stays_close() -> None:
    rng = np.random.default_rng(0)
    values = rng.lognormal(np.log(40.0), 0.5, 3 * run_summary.EXACT_SAMPLES)
    times = StageTimes()
    for v in values[: run_summary.EXACT_SAMPLES - 1]:
        times.add(v)
    assert times.median() == float(np.median(values[: run_summary.EXACT_SAMPLES - 1]))  # exact
    for v in values[run_summary.EXACT_SAMPLES - 1 :]:
        times.add(v)
    assert times.exact is None  # folded into the histogram: memory no longer grows
    assert len(times) == len(values) and times.max == values.max()
    assert abs(times.mean() - values.mean()) < 1e-9 * values.mean()
    for q in (0.1, 0.5, 0.9):
        exact = float(np.quantile(values, q))
        assert abs(times.quantile(q) / exact - 1) < run_summary.BIN_REL
    times.add(float("nan"))  # a broken timer does not poison the figures
    assert len(times) == len(values)


def test_diagnostics_are_all_counted_but_only_the_first_ones_kept() -> None:
    s = RunSummary()
    for i in range(run_summary.KEPT_DIAGNOSTICS + 5):
        s.add_diagnostic(f"d{i}")
    assert len(s.diagnostics) == run_summary.KEPT_DIAGNOSTICS and s.diagnostics[0] == "d0"
    assert s.as_dict()["diagnostics_total"] == run_summary.KEPT_DIAGNOSTICS + 5
    assert s.text().splitlines()[-1] == (
        f"  ! ... and {run_summary.KEPT_DIAGNOSTICS + 5 - 10} more diagnostics"
    )


class SignalInWriteSink(RecordingSink):
    """Ctrl-C (or SIGTERM) arrives while this sink is in the middle of writing frame 1."""

    def __init__(self, log: list[tuple[Any, ...]], name: str, sig: int, times: int = 1) -> None:
        super().__init__(log, name)
        self.sig, self.times = sig, times

    def write(self, record: FrameRecord) -> None:
        if record.index == 1:
            for _ in range(self.times):
                os.kill(os.getpid(), self.sig)
            time.sleep(0.01)  # the handler has run by now
        super().write(record)  # reached only if the signal did not raise in here


@pytest.fixture
def ctrl_c_enabled() -> Iterator[None]:
    """Ctrl-C raising KeyboardInterrupt, as in a terminal (CI may start us ignoring it)."""
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, before)


@pytest.mark.skipif(os.name == "nt", reason="POSIX signals")
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_mid_write_stops_at_the_frame_boundary(
    restore_sigterm: None, ctrl_c_enabled: None, sig: int
) -> None:
    # raising inside a sink's write could leave its lock held and hang the close
    before = signal.getsignal(sig)
    log: list[tuple[Any, ...]] = []
    sinks = [SignalInWriteSink(log, "a", sig), RecordingSink(log, "b")]
    _, summary = run(Source(6), FakePipeline(), sinks)
    assert summary.interrupted == signal.Signals(sig).name
    assert writes(log, "a") == writes(log, "b") == [(0, 0), (1, 1)]  # frame 1 whole, no more
    assert [s.closes for s in sinks] == [1, 1]
    assert signal.getsignal(sig) is before  # the run's handler is gone


@pytest.mark.skipif(os.name == "nt", reason="POSIX signals")
def test_an_ignored_sigint_stays_ignored() -> None:
    # started in the background with SIGINT ignored (nohup ... &): the run must not take
    # Ctrl-C over, as Python itself does not
    before = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        log: list[tuple[Any, ...]] = []
        _, summary = run(Source(4), FakePipeline(), [SignalInWriteSink(log, "a", signal.SIGINT)])
        assert summary.interrupted == "" and summary.frames == 4
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, before)


@pytest.mark.skipif(os.name == "nt", reason="POSIX signals")
def test_a_second_ctrl_c_stops_at_once_and_still_closes_the_sinks(ctrl_c_enabled: None) -> None:
    log: list[tuple[Any, ...]] = []
    sinks = [SignalInWriteSink(log, "a", signal.SIGINT, times=2), RecordingSink(log, "b")]
    _, summary = run(Source(6), FakePipeline(), sinks)
    assert summary.interrupted == "SIGINT"
    assert writes(log, "a") == [(0, 0)] and writes(log, "b") == [(0, 0)]  # frame 1 abandoned
    assert [s.closes for s in sinks] == [1, 1]


def test_tracking_and_the_score_against_truth_reach_the_summary() -> None:
    """The stand-in pipeline's four static bricks keep four identities and one first pick;
    scored against truth where every brick is graspable the run scores mAP 1, where none
    is, 0."""
    from dataclasses import replace

    from jenga_stream.streaming.fake_pipeline import FakePipeline as StandIn
    from jenga_stream.streaming.frames import FrameTruth

    pipe = StandIn()
    n = len(pipe.cam_from_obj)

    def run_with(graspable: bool) -> RunSummary:
        truth = FrameTruth(pipe.cam_from_obj, np.full(n, graspable), np.ones(n), np.eye(3)[1])
        frames = [replace(frame(i), truth=truth) for i in range(12)]
        return Runner(FrameList(frames), pipe, [], progress=False).run()

    summary = run_with(True)
    assert summary.tracking is not None and summary.tracking["frames"] == 12
    assert summary.tracking["tracks"] == n
    assert summary.tracking["first_pick_changes"] == 0
    v = summary.selection_vs_truth
    assert v is not None and v["frames"] == 12 and v["map"] == pytest.approx(1.0)
    text = summary.text()
    assert "tracks: 4 identities" in text and "selection vs ground truth over 12 frames" in text
    assert summary.as_dict()["selection_vs_truth"]["map"] == pytest.approx(1.0)
    none = run_with(False).selection_vs_truth
    assert none is not None and none["map"] == 0.0 and none["coverage"] == 1.0
