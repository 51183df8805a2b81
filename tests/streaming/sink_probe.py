"""A sink for the sink-process tests, importable by the spawned child (a plain module
next to the tests, not a test file): it writes one JSON line per call to ``path``."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

from jenga_stream.streaming.record import FrameRecord


class ProbeSink:
    def __init__(self, path: Path, fail_at: int | None = None, fail_close: bool = False) -> None:
        if Path(path).is_dir():
            raise IsADirectoryError(f"{path} is a directory")
        self.fh = open(path, "w")  # noqa: SIM115  (closed in close())
        self.fail_at, self.fail_close = fail_at, fail_close

    def _line(self, record: dict[str, Any]) -> None:
        self.fh.write(json.dumps(record) + "\n")
        self.fh.flush()

    def write(self, record: Any) -> None:
        """A FrameRecord, or any plain value standing for a frame (``frame`` in the line)."""
        full = isinstance(record, FrameRecord)
        frame = record.index if full else record
        result = record.result if full else None
        timings = record.timings_ms if full else {}
        if self.fail_at is not None and frame == self.fail_at:
            raise OSError("disk full")
        masks = None if result is None else result.poses.masks.stack()
        self._line(
            {
                "call": "write",
                "frame": frame,
                "pid": os.getpid(),
                "policy": os.sched_getscheduler(0) if hasattr(os, "sched_getscheduler") else None,
                "nice": os.nice(0),
                "timings": dict(timings),
                "masks": None if masks is None else [list(masks.shape), digest(masks)],
                "picks": None if result is None else [int(i) for i in result.selection.picks],
            }
        )

    def diagnostic(self, t_ns: int, level: str, text: str) -> None:
        self._line({"call": "diagnostic", "t_ns": t_ns, "text": text})

    def close(self) -> None:
        self._line({"call": "close"})
        self.fh.close()
        if self.fail_close:
            raise OSError("cannot finalise")


def digest(masks: Any) -> str:
    return hashlib.sha1(masks.tobytes()).hexdigest()


def read(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in Path(path).read_text().splitlines()]
