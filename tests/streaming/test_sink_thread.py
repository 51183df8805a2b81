"""The threaded sinks: order kept, a sink's error raised in the caller, every sink closed."""

import threading
import time
from typing import Any

import pytest

from jenga_stream.streaming.sink_thread import SinkThread


class Recorder:
    def __init__(self, fail_at: int | None = None, fail_close: bool = False) -> None:
        self.calls: list[tuple[Any, ...]] = []
        self.closed = False
        self.fail_at, self.fail_close = fail_at, fail_close
        self.threads: set[str] = set()

    def write(self, record: Any) -> None:
        self.threads.add(threading.current_thread().name)
        time.sleep(0.002)  # slower than the caller: the queue fills and write() waits
        if self.fail_at is not None and record == self.fail_at:
            raise OSError("disk full")
        self.calls.append(("write", record))

    def diagnostic(self, t_ns: int, level: str, text: str) -> None:
        self.calls.append(("diagnostic", t_ns, text))

    def close(self) -> None:
        self.closed = True
        if self.fail_close:
            raise OSError("cannot finalise")


def test_every_write_and_diagnostic_arrives_in_order_off_the_caller_s_thread() -> None:
    a, b = Recorder(), Recorder()
    sinks = SinkThread([a, b], depth=2)
    expected = []
    for i in range(20):
        sinks.write(i)  # type: ignore[arg-type]
        expected.append(("write", i))
        if i % 5 == 0:
            sinks.diagnostic(i, "info", f"note {i}")
            expected.append(("diagnostic", i, f"note {i}"))
    sinks.close()  # waits for everything queued
    assert a.calls == expected and b.calls == expected
    assert a.closed and b.closed
    assert a.threads == {"sinks"}
    with pytest.raises(RuntimeError, match="closed"):
        sinks.write(99)  # type: ignore[arg-type]


def test_a_failing_sink_is_reported_to_the_caller_and_every_sink_still_closes() -> None:
    bad, good = Recorder(fail_at=3), Recorder()
    sinks = SinkThread([bad, good], depth=1)
    with pytest.raises(OSError, match="disk full"):
        for i in range(50):
            sinks.write(i)  # type: ignore[arg-type]
    sinks.close()
    assert bad.closed and good.closed
    # nothing after the failure is passed on; what came before is all there
    assert [c[1] for c in good.calls] == [0, 1, 2]


def test_close_reports_every_sink_that_fails_to_finalise() -> None:
    a, b, c = Recorder(fail_close=True), Recorder(), Recorder(fail_close=True)
    sinks = SinkThread([a, b, c])
    sinks.write(0)  # type: ignore[arg-type]
    with pytest.raises(RuntimeError, match="Recorder: cannot finalise; Recorder: cannot"):
        sinks.close()
    assert a.closed and b.closed and c.closed
    assert b.calls == [("write", 0)]
