"""What the sinks get for each frame: :class:`FrameRecord`, one typed, frozen record.

The runner builds it once, after the pipeline, the tracker and the gravity filter have
had the frame, and hands the same record to every sink (directly, through the worker
thread, or pickled to the sink process). Nothing changes it after: the timings are a
read-only mapping of the stages timed before the hand-off (the sinks' own time is the
run summary's, not the record's).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

from jenga_stream.gravity import GravityEstimate
from jenga_stream.results import FrameResult
from jenga_stream.streaming.frames import CameraFrame


@dataclass(frozen=True)
class FrameRecord:
    frame: CameraFrame  # the input: image, K, IMU samples, stamps, truth when known
    gravity: GravityEstimate  # the filter's estimate at the frame's stamp
    result: FrameResult | None  # None: the pipeline skipped the frame
    #: ms per stage: the runner's (gravity) and the pipeline's (detect, pose_network, ...)
    timings_ms: Mapping[str, float]

    def __post_init__(self) -> None:
        object.__setattr__(self, "timings_ms", MappingProxyType(dict(self.timings_ms)))

    def __reduce__(self) -> tuple[Any, ...]:  # a mappingproxy does not pickle
        return (FrameRecord, (self.frame, self.gravity, self.result, dict(self.timings_ms)))

    @property
    def t_ns(self) -> int:
        """The frame's capture stamp (ns)."""
        return self.frame.t_ns

    @property
    def index(self) -> int:
        """The frame's place in its source's stream (counts dropped frames)."""
        return self.frame.index

    @property
    def skipped(self) -> bool:
        return self.result is None
