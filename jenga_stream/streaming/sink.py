"""What the runner writes to and reads from: the protocols of a sink, a source and a
pipeline (recorders/ has the Rerun and MCAP sinks; streaming/sink_thread.py and
streaming/sink_process.py run a list of sinks off the frame loop)."""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from typing import Protocol

import numpy as np

from jenga_stream.gravity import GravityEstimate
from jenga_stream.objects import ObjectModel
from jenga_stream.results import FrameResult
from jenga_stream.streaming.frames import CameraFrame
from jenga_stream.streaming.record import FrameRecord

#: (t_ns, level, text): a source's or the runner's note; level "info", "warning", "error"
Diagnostic = tuple[int, str, str]


class Sink(Protocol):
    def write(self, record: FrameRecord) -> None:
        """One frame (``record.result`` is None when the pipeline skipped it)."""
        ...

    def diagnostic(self, t_ns: int, level: str, text: str) -> None: ...

    def close(self) -> None:
        """Finalise the output; called once, on every exit path."""
        ...


class SinkWorker:
    """Sinks written off the frame loop (a thread or a child process): the runner reports
    their own time per frame, known after :meth:`close`."""

    busy_s: float = 0.0  # time spent in the sinks' write/diagnostic calls
    cpu_s: float | None = None  # CPU time of a separate process, None for a thread


class Source(Protocol):
    """Frames in stream order, and what went wrong reading them."""

    def __iter__(self) -> Iterator[CameraFrame]: ...

    @property
    def dropped(self) -> int:
        """Frames skipped to keep up (a live source); 0 for a log."""
        ...

    def take_diagnostics(self) -> list[Diagnostic]:
        """Notes queued since the last call (skipped or damaged input), oldest first."""
        ...

    def close(self) -> None: ...


class FramePipeline(Protocol):
    """The per-frame pipeline as the runner uses it (``jenga_stream.pipeline.Pipeline``)."""

    @property
    def model(self) -> ObjectModel:
        """The object, for scoring picks against a source's ground truth."""
        ...

    def __call__(
        self, rgb: np.ndarray, camera_matrix: np.ndarray, gravity: GravityEstimate
    ) -> FrameResult: ...


class FrameList:
    """Frames already in hand (a list or a generator) as a :class:`Source`."""

    def __init__(self, frames: Iterable[CameraFrame]) -> None:
        self._frames = frames

    def __iter__(self) -> Iterator[CameraFrame]:
        return iter(self._frames)

    @property
    def dropped(self) -> int:
        return 0

    def take_diagnostics(self) -> list[Diagnostic]:
        return []

    def close(self) -> None:
        """Nothing to release."""
