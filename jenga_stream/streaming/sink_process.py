"""The sinks in a child process, so that their Python work does not hold the GIL the
pipeline needs.

Why: on these 2-core machines the pipeline leaves about half a core idle, which the
sinks' ~10 ms of CPU a frame would fit into; but on a worker thread
(``sink_thread.py``) most of that time is Python (building Rerun archetypes,
Foxglove messages, JSON) and holds the GIL, which stalls the pipeline's own Python
(PnP loops, rasters, the selection) for as long. A child process has its own
interpreter: only the transfer (a pickle of the frame's record, ~1.5 MB with its image)
is paid in the pipeline's process. At its default priority (:data:`PRIORITIES`, "idle")
the child also keeps off the CPU the pipeline's threads want.

The sinks are built in the child from :class:`SinkSpec` (a class and its arguments),
so nothing that owns a file or a socket crosses the process boundary. Order is
kept (one queue); the queue is short (``depth`` frames), so a slow sink makes
``write`` wait and nothing is dropped. A sink that cannot start fails the
constructor (:class:`SinkFailure`, before any frame); a later failure is reported
back and raised in the caller at the next ``write``, ``diagnostic`` or ``close``.
After one, the child passes no more frames to the sinks, and ``close`` still closes
every one of them (their files are finalised with what they had). The visible masks
travel as their RoI windows only (a full (N, H, W) stack would be ~12 MB a frame).

The child is started with "spawn" (the parent runs torch and OpenCV thread pools,
which do not survive a fork), so, as for any spawned process, a script that makes a
:class:`SinkProcess` needs the ``if __name__ == "__main__":`` guard.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import queue
import signal
import time
import traceback
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from jenga_stream.streaming.record import FrameRecord
from jenga_stream.streaming.sink import Sink, SinkWorker
from jenga_stream.streaming.sink_thread import SinkCloseError

_STOP = "stop"


class SinkFailure(RuntimeError):
    """A sink failed in the sink process; the message names the sink and the error."""


@dataclass(frozen=True)
class SinkSpec:
    """How to build one sink in the child: ``factory(*args, **kwargs)``; ``factory``
    must be importable (a class or a module-level function)."""

    factory: Any
    args: tuple[Any, ...] = ()
    kwargs: Mapping[str, Any] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return str(getattr(self.factory, "__name__", self.factory))


#: How the child yields the CPU to the pipeline (its threads inherit it: the SDKs'
#: writer and compression threads too).
#: - "idle": Linux SCHED_IDLE, it runs only on CPU time nothing else wants. On a
#:   2-core box the pipeline leaves ~0.6 core idle a frame, ~6x what the sinks use.
#: - "nice": niceness +10 (where SCHED_IDLE does not exist, "idle" falls back to it).
#: - "normal": as the parent.
#: Measured with bench/stream.py in one interleaved run: docs/streaming.md. Either
#: lowered priority starves on a machine that other work saturates; then the queue is
#: full and the pipeline waits for the sinks (nothing is dropped).
PRIORITIES = ("idle", "nice", "normal")


def _lower_priority(priority: str) -> None:
    if priority == "idle" and hasattr(os, "sched_setscheduler"):
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
            return
    if priority in ("idle", "nice"):
        with contextlib.suppress(OSError):
            os.nice(10)


def _child(specs: Sequence[SinkSpec], inbox: Any, outbox: Any, priority: str) -> None:
    """Build the sinks, write what arrives, close them; report failures and busy time.

    Ctrl-C and SIGTERM reach the whole process group: the child ignores them, and the
    parent's runner stops and closes the sinks in order. If the parent dies without
    closing, the child notices (its parent changes), closes the sinks (the files are
    finalised with what they had) and exits."""
    for number in (signal.SIGINT, signal.SIGTERM):
        signal.signal(number, signal.SIG_IGN)
    parent = os.getppid()
    _lower_priority(priority)
    sinks: list[Sink] = []
    failed = False
    busy = 0.0
    try:
        for spec in specs:
            sinks.append(spec.factory(*spec.args, **dict(spec.kwargs)))
    except BaseException as exc:
        failed = True
        outbox.put(("error", f"{spec.name} could not start: {type(exc).__name__}: {exc}"))
    outbox.put(("ready", None))
    cpu0 = time.process_time()
    while True:
        try:
            item = inbox.get(timeout=1.0)
        except queue.Empty:
            if os.getppid() != parent:  # orphaned: finalise and go
                break
            continue
        if item == _STOP:
            break
        if failed:
            continue  # a sink failed: the rest of the stream is not passed on
        kind, args = item
        t0 = time.perf_counter()
        sink = None
        try:
            for sink in sinks:
                getattr(sink, kind)(*args)
        except BaseException as exc:
            failed = True
            name = type(sink).__name__ if sink is not None else "sink"
            detail = traceback.format_exception_only(type(exc), exc)[-1].strip()
            outbox.put(("error", f"{name}: {detail}"))
        busy += time.perf_counter() - t0
    errors = []
    for s in sinks:
        try:
            s.close()
        except Exception as exc:  # finalise every sink even if one fails
            errors.append(f"{type(s).__name__}: {exc}")
    outbox.put(("closed", (errors, busy, time.process_time() - cpu0)))
    # the sinks are closed and their files final: skip the interpreter's teardown (the
    # SDKs' exit hooks cost ~1 s), once the message above is through the pipe
    outbox.close()
    outbox.join_thread()
    os._exit(0)


class SinkProcess(SinkWorker):
    """One sink made of the sinks ``specs`` build, written from a child process."""

    def __init__(
        self,
        specs: Sequence[SinkSpec],
        *,
        depth: int = 2,
        priority: str = "idle",
        start_timeout_s: float = 120.0,
    ) -> None:
        """``priority``: one of :data:`PRIORITIES`, how the child leaves the CPU to the
        pipeline's threads."""
        if priority not in PRIORITIES:
            raise ValueError(f"priority must be one of {PRIORITIES}, not {priority!r}")
        # spawn, not fork: the parent runs torch and OpenCV thread pools
        ctx = mp.get_context("spawn")
        self._inbox: Any = ctx.Queue(maxsize=max(1, depth))
        self._outbox: Any = ctx.Queue()
        self._closed = False
        self._errors: list[str] = []  # reported by the child, raised at the next call
        self.busy_s = 0.0  # the child's time in the sinks (known after close)
        self.cpu_s: float | None = 0.0  # the child's CPU time after it started (after close)
        self._process = ctx.Process(
            target=_child,
            args=(list(specs), self._inbox, self._outbox, priority),
            name="sinks",
            daemon=True,
        )
        self._process.start()
        self._wait_for("ready", start_timeout_s)
        if self._errors:  # a sink could not start: say so now, before any frame is run
            message, self._errors = "; ".join(self._errors), []
            self.close()
            raise SinkFailure(message)

    def _wait_for(self, kind: str, timeout_s: float) -> Any:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                got, payload = self._outbox.get(timeout=0.5)
            except queue.Empty:
                if not self._process.is_alive():
                    raise SinkFailure(
                        f"the sink process exited (code {self._process.exitcode}) before "
                        f"'{kind}' (a script that starts one needs the "
                        '`if __name__ == "__main__":` guard)'
                    ) from None
                if time.monotonic() > deadline:
                    raise SinkFailure(
                        f"the sink process did not answer in {timeout_s:.0f} s"
                    ) from None
                continue
            if got == kind:
                return payload
            self._errors.append(payload)  # an error: raised by the caller's next call

    def _raise_pending(self) -> None:
        while True:
            try:
                got, payload = self._outbox.get_nowait()
            except queue.Empty:
                break
            if got == "error":
                self._errors.append(payload)
        if self._errors:
            message, self._errors = "; ".join(self._errors), []
            raise SinkFailure(message)

    def _put(self, item: Any) -> None:
        if self._closed:
            raise RuntimeError("the sinks are closed")
        self._raise_pending()
        if not self._process.is_alive():
            raise SinkFailure(f"the sink process died (exit code {self._process.exitcode})")
        self._inbox.put(item)

    def write(self, record: FrameRecord) -> None:
        self._put(("write", (record,)))

    def diagnostic(self, t_ns: int, level: str, text: str) -> None:
        self._put(("diagnostic", (t_ns, level, text)))

    def close(self, timeout_s: float = 600.0) -> None:
        """Wait for the queued frames, then close every sink (each, even if one fails)."""
        if self._closed:
            return
        self._closed = True
        errors: list[str] = []
        if self._process.is_alive():
            self._inbox.put(_STOP)
            errors, self.busy_s, self.cpu_s = self._wait_for("closed", timeout_s)
        self._process.join(timeout=30)
        if self._process.is_alive():
            self._process.kill()
        self._raise_pending()
        if errors:
            raise SinkCloseError(errors)
