"""The runner: frame by frame — IMU into the gravity filter, the pipeline, the sinks.

Sinks get every frame as one :class:`~jenga_stream.streaming.record.FrameRecord` (its
result is None when the frame was skipped) and the diagnostics; they are closed on every
exit path — end of stream, Ctrl-C, SIGTERM, an exception — so their files are always
finalised. Live sources
drop frames themselves (they render the newest due frame) and report the
count as ``dropped``. After the pipeline, the pick tracker
(:mod:`jenga_stream.streaming.tracker`) gives every candidate an identity across
frames and keeps the first pick from flickering; frames with ground truth are scored
(:mod:`jenga_stream.streaming.selection_score`) into the run summary.
"""

from __future__ import annotations

import signal
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType

from jenga_stream.evaluation.errors import error_model_of
from jenga_stream.gravity import GravityFilter
from jenga_stream.results import FrameResult
from jenga_stream.streaming.frames import CameraFrame
from jenga_stream.streaming.record import FrameRecord
from jenga_stream.streaming.run_summary import RunSummary
from jenga_stream.streaming.selection_score import SelectionScore
from jenga_stream.streaming.sink import FramePipeline, Sink, SinkWorker, Source
from jenga_stream.streaming.sink_thread import SinkCloseError, SinkThread
from jenga_stream.streaming.tracker import PickTracker


class Stop(BaseException):
    """Raised by a second SIGTERM during a run to end it at once. A BaseException, like
    KeyboardInterrupt: the ``except Exception`` that skips a failing frame (or a bad
    message in a source) must not swallow it."""


class _StopRequests:
    """SIGINT/SIGTERM handler for the frame loop: the first signal is only noted, and the
    loop stops at the next frame boundary; a second one stops at once (raises).

    Raising from the first signal could land anywhere — between a lock's acquire and the
    ``with`` block in a sink, inside the Rerun SDK — and leave a lock held that closing
    the sinks then waits on forever."""

    def __init__(self) -> None:
        self.signum: int | None = None

    def __call__(self, signum: int, _frame: FrameType | None) -> None:
        if self.signum is not None:  # asked twice: stop now
            if signum == signal.SIGINT:
                raise KeyboardInterrupt
            raise Stop(signal.Signals(signum).name)
        self.signum = signum


@contextmanager
def _signals_held() -> Iterator[list[int]]:
    """SIGINT and SIGTERM are only noted (in the list yielded) while the block runs
    (main thread only; elsewhere the caller owns signals)."""
    got: list[int] = []
    if sys.platform == "win32" or threading.current_thread() is not threading.main_thread():
        yield got
        return
    old = {
        sig: signal.signal(sig, lambda signum, _f: got.append(signum))
        for sig in (signal.SIGINT, signal.SIGTERM)
    }
    try:
        yield got
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


class Runner:
    def __init__(
        self,
        source: Source,
        pipeline: FramePipeline,
        sinks: list[Sink],
        gravity: GravityFilter | None = None,
        *,
        progress: bool = True,
        track: bool = True,
        sink_thread: bool = False,
    ) -> None:
        self.source, self.pipeline = source, pipeline
        # with ``sink_thread`` the sinks are written from a worker thread
        # (streaming/sink_thread.py): "sinks" in the timings is then the time the frame
        # loop waited for them, not their own time
        self._thread = SinkThread(sinks) if sink_thread and sinks else None
        self.sinks: list[Sink] = [self._thread] if self._thread is not None else list(sinks)
        self.gravity = gravity or GravityFilter()
        self.progress = progress
        self.tracker = PickTracker() if track else None
        self.score: SelectionScore | None = None  # made at the first frame with truth
        self.summary = RunSummary()
        self._last_t: int | None = None  # the previous frame's stamp
        self._gravity_ok: bool | None = None  # for diagnostics when validity changes

    def _diagnose(self, t_ns: int, level: str, text: str) -> None:
        self.summary.add_diagnostic(text)
        for s in self.sinks:
            s.diagnostic(t_ns, level, text)

    def step(self, frame: CameraFrame) -> FrameResult | None:
        """One frame through gravity, pipeline and sinks."""
        t0 = time.perf_counter()
        imu = frame.imu
        if self._last_t is not None and frame.t_ns < self._last_t:  # the clock went back:
            self.gravity = GravityFilter(self.gravity.cfg)  # its samples would all be "old"
            note = "gravity filter reset"
            if self.tracker is not None:  # a new log or a restarted camera: new identities
                self.tracker.reset()
                note += ", pick tracks restarted"
            self._diagnose(frame.t_ns, "warning", f"frame {frame.index}: {note}")
        self._last_t = frame.t_ns
        self.gravity.update(imu.t_ns, imu.acc, imu.gyro)
        g = self.gravity.estimate(frame.t_ns, frame.cam_from_imu)
        t_gravity = 1000 * (time.perf_counter() - t0)
        for note in frame.notes:
            self._diagnose(frame.t_ns, "warning", f"frame {frame.index}: {note}")
        if g.valid != self._gravity_ok:
            if not g.valid:
                self._diagnose(
                    frame.t_ns,
                    "warning",
                    f"frame {frame.index}: gravity unavailable ({g.reason}): "
                    "height filters off, picks are vision-only",
                )
            elif self._gravity_ok is not None:
                self._diagnose(frame.t_ns, "info", f"frame {frame.index}: gravity valid again")
            self._gravity_ok = g.valid
        result: FrameResult | None = None
        try:
            result = self.pipeline(frame.rgb, frame.camera_matrix, g)
        except Exception as exc:  # a frame the pipeline refuses or fails on: skip it, say why
            self.summary.skipped += 1
            why = str(exc) if isinstance(exc, ValueError) else f"{type(exc).__name__}: {exc}"
            self._diagnose(frame.t_ns, "error", f"frame {frame.index} skipped: {why}")
        if result is not None:
            if self.tracker is not None:
                result = self.tracker(result)
            if frame.truth is not None:
                self._score(result, frame)
            self.summary.frames += 1
            self.summary.gravity_valid += int(g.valid)
            n = len(result.selection.picks)
            self.summary.picks += n
            self.summary.frames_with_picks += int(n > 0)
        stages = {} if result is None else result.timings_ms
        record = FrameRecord(frame, g, result, {"gravity": t_gravity, **stages})
        t1 = time.perf_counter()
        for s in self.sinks:
            s.write(record)
        self.summary.add_timings({**record.timings_ms, "sinks": 1000 * (time.perf_counter() - t1)})
        return result

    def run(self, max_frames: int | None = None) -> RunSummary:
        previous: dict[int, object] = {}
        requests = _StopRequests()
        if sys.platform != "win32" and threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):  # elsewhere the caller owns signals
                if signal.getsignal(sig) is not signal.SIG_IGN:  # started ignoring it (nohup &)
                    previous[sig] = signal.signal(sig, requests)
        start = time.perf_counter()
        try:
            for frame in self.source:
                if requests.signum is not None:
                    break
                self._source_diagnostics()  # skipped input before this frame, in time order
                self.step(frame)
                if requests.signum is not None:
                    break
                done = self.summary.frames + self.summary.skipped
                if self.progress and done % 10 == 0:
                    print(
                        f"  {done} frames, {self.summary.picks} picks, "
                        f"{self.summary.stage_p50('total', 0.0):.0f} ms/frame",
                        file=sys.stderr,
                        flush=True,
                    )
                if max_frames is not None and done >= max_frames:
                    break
        except KeyboardInterrupt:
            self.summary.interrupted = "SIGINT"
        except Stop as exc:
            self.summary.interrupted = str(exc)
        finally:
            if requests.signum is not None and not self.summary.interrupted:
                self.summary.interrupted = signal.Signals(requests.signum).name
            self.summary.wall_s = time.perf_counter() - start
            self.summary.dropped = int(self.source.dropped)
            if self.tracker is not None:
                self.summary.tracking = self.tracker.stats.as_dict()
            if self.score is not None:
                self.summary.selection_vs_truth = self.score.as_dict()
            try:
                with _signals_held() as got:  # a second Ctrl-C must not leave a file unfinalised
                    try:
                        self._source_diagnostics()
                        self._imu_diagnostics()
                    finally:
                        self._close()
                if got and not self.summary.interrupted:
                    self.summary.interrupted = signal.Signals(got[0]).name
                # a worker thread's or sink process's own time: every frame is written now
                worker = next((s for s in self.sinks if isinstance(s, SinkWorker)), None)
                if worker is not None:
                    n = max(self.summary.frames + self.summary.skipped, 1)
                    self.summary.sink_worker_ms = 1000 * worker.busy_s / n
                    if worker.cpu_s is not None:  # a sink process: its CPU, apart from waits
                        self.summary.sink_cpu_ms = 1000 * worker.cpu_s / n
            finally:  # also when a sink failed to close: leave no handler of ours behind
                for number, handler in previous.items():
                    signal.signal(number, handler)  # type: ignore[arg-type]
        return self.summary

    def _score(self, result: FrameResult, frame: CameraFrame) -> None:
        assert frame.truth is not None
        if self.score is None:
            self.score = SelectionScore(error_model_of(self.pipeline.model))
        try:
            self.score.update(result, frame.truth)
        except ValueError as exc:  # truth that does not fit (shapes): say so, keep running
            self._diagnose(frame.t_ns, "warning", f"frame {frame.index} not scored: {exc}")

    def _source_diagnostics(self) -> None:
        """What the source queued (skipped frames, damaged input) to the sinks."""
        for t_ns, level, text in self.source.take_diagnostics():
            self._diagnose(t_ns, level, text)

    def _imu_diagnostics(self) -> None:
        faults = self.gravity.faults
        if faults and self._last_t is not None:
            text = ", ".join(f"{why} {n}" for why, n in sorted(faults.items()))
            self._diagnose(self._last_t, "warning", f"IMU samples rejected by gravity: {text}")

    def _close(self) -> None:
        errors = []
        for s in self.sinks:
            try:
                s.close()
            except SinkCloseError as exc:  # the threaded sinks: each is named already
                errors.extend(exc.failures)
            except Exception as exc:  # finalise every sink even if one fails
                errors.append(f"{type(s).__name__}: {exc}")
        self.source.close()
        if errors:
            raise RuntimeError("sinks failed to close: " + "; ".join(errors))
