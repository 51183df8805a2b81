"""What the runner writes to: the protocol every sink follows (recorders/ has the Rerun
and MCAP ones; streaming/sink_thread.py runs a list of them on a worker thread)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Protocol

from jenga_stream.gravity import GravityEstimate
from jenga_stream.results import FrameResult
from jenga_stream.streaming.frames import CameraFrame


class Sink(Protocol):
    def write(
        self,
        frame: CameraFrame,
        result: FrameResult | None,
        gravity: GravityEstimate | None,
        timings_ms: Mapping[str, float],
    ) -> None:
        """One frame: its result, or None when the pipeline skipped it."""
        ...

    def diagnostic(self, t_ns: int, level: str, text: str) -> None: ...

    def close(self) -> None:
        """Finalise the output; called once, on every exit path."""
        ...
