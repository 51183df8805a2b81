"""The sinks on a worker thread, so that their work overlaps the next frame's pipeline.

Why: the pipeline leaves a core idle for much of a frame (decoding, the filters and
the tracker run on one thread), and the sinks' encoding and compression would
otherwise add their whole time to every frame. The queue is short (``depth``
frames): when the sinks are slower than the pipeline, ``write`` waits, so memory
stays bounded and nothing is dropped.

Order is kept: writes and diagnostics go through one queue to the sinks in the
order they were made. A sink's exception is raised again in the caller's thread at
the next ``write``, ``diagnostic`` or ``close``; after one, the worker passes no more
frames to the sinks, but ``close`` still closes every one of them (their files are
finalised with what they had).
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Sequence
from typing import Any

from jenga_stream.streaming.record import FrameRecord
from jenga_stream.streaming.sink import Sink, SinkWorker

_STOP = object()


class SinkCloseError(RuntimeError):
    """Some sinks failed to close; ``failures``: "SinkType: message" for each."""

    def __init__(self, failures: list[str]) -> None:
        super().__init__("sinks failed to close: " + "; ".join(failures))
        self.failures = failures


class SinkThread(SinkWorker):
    """One sink made of ``sinks``, written from a worker thread."""

    def __init__(self, sinks: Sequence[Sink], *, depth: int = 2) -> None:
        self.sinks = list(sinks)
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=max(1, depth))
        self._error: BaseException | None = None  # to raise in the caller, once
        self._failed = False  # sticky: after a failure nothing more goes to the sinks
        self._closed = False
        self.busy_s = 0.0  # the worker's time in the sinks (for the timings)
        self._worker = threading.Thread(target=self._work, name="sinks", daemon=True)
        self._worker.start()

    def _work(self) -> None:
        while True:
            item = self._queue.get()
            if item is _STOP:
                return
            if self._failed:
                continue  # a sink failed: the rest of the stream is not passed on
            t0 = time.perf_counter()
            try:
                kind, args = item
                for s in self.sinks:
                    getattr(s, kind)(*args)
            except BaseException as exc:  # raised again in the caller's thread
                self._failed = True
                self._error = exc
            self.busy_s += time.perf_counter() - t0

    def _raise_pending(self) -> None:
        if self._error is not None:
            exc, self._error = self._error, None
            raise exc

    def _put(self, item: tuple[str, tuple[Any, ...]]) -> None:
        if self._closed:
            raise RuntimeError("the sinks are closed")
        self._raise_pending()
        self._queue.put(item)

    def write(self, record: FrameRecord) -> None:
        self._put(("write", (record,)))

    def diagnostic(self, t_ns: int, level: str, text: str) -> None:
        self._put(("diagnostic", (t_ns, level, text)))

    def close(self) -> None:
        """Wait for the queued frames, then close every sink (each, even if one fails)."""
        if self._closed:
            return
        self._closed = True
        self._queue.put(_STOP)
        self._worker.join()
        errors = []
        for s in self.sinks:
            try:
                s.close()
            except Exception as exc:  # finalise every sink even if one fails
                errors.append(f"{type(s).__name__}: {exc}")
        self._raise_pending()
        if errors:
            raise SinkCloseError(errors)
