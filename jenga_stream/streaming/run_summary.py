"""What a run did: frame counts, picks, gravity validity, stage timings, diagnostics.

Bounded whatever the run's length (a replay of a day-long log must not grow memory):
stage timings are kept exactly for the first :data:`EXACT_SAMPLES` frames of each
stage, then folded into a log-binned histogram whose median is within
:data:`BIN_REL` of the exact one; the first :data:`KEPT_DIAGNOSTICS` diagnostic texts are
kept (all are counted, and every one went to the sinks as it happened).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

EXACT_SAMPLES = 10_000
KEPT_DIAGNOSTICS = 1_000
BIN_REL = 0.005  # histogram bins are 0.5% wide: p50 within 0.25% of the exact value
_LO_MS, _HI_MS = 1e-3, 1e6  # bins span 1 us .. 1000 s; values outside land in the end bins
_N_BINS = math.ceil(math.log(_HI_MS / _LO_MS) / math.log1p(BIN_REL))


class StageTimes:
    """Milliseconds of one stage over a run: count, mean, max and quantiles, bounded memory."""

    def __init__(self) -> None:
        self.exact: list[float] | None = []  # None once folded into the histogram
        self._hist: np.ndarray | None = None
        self.count = 0
        self.total = 0.0
        self.max = -math.inf

    def add(self, ms: float) -> None:
        ms = float(ms)
        if not math.isfinite(ms):
            return
        self.count += 1
        self.total += ms
        self.max = max(self.max, ms)
        if self.exact is not None:
            self.exact.append(ms)
            if len(self.exact) >= EXACT_SAMPLES:
                self._hist = np.zeros(_N_BINS, np.int64)
                np.add.at(self._hist, _bins(np.asarray(self.exact)), 1)
                self.exact = None
        else:
            assert self._hist is not None
            self._hist[_bins(np.asarray([ms]))[0]] += 1

    def __len__(self) -> int:
        return self.count

    def mean(self) -> float:
        return self.total / self.count if self.count else math.nan

    def quantile(self, q: float) -> float:
        """Exact while the samples are kept (numpy's linear interpolation), then the
        geometric centre of the bin holding the q-th sample."""
        if not self.count:
            return math.nan
        if self.exact is not None:
            return float(np.quantile(self.exact, q))
        assert self._hist is not None
        at = int(np.searchsorted(np.cumsum(self._hist), q * (self.count - 1) + 1))
        return float(_LO_MS * (1 + BIN_REL) ** (min(at, _N_BINS - 1) + 0.5))

    def median(self) -> float:
        return self.quantile(0.5)


def _bins(ms: np.ndarray) -> np.ndarray:
    b = np.floor(np.log(np.maximum(ms, _LO_MS) / _LO_MS) / math.log1p(BIN_REL))
    return np.clip(b, 0, _N_BINS - 1).astype(np.int64)


@dataclass
class RunSummary:
    frames: int = 0  # frames processed by the pipeline
    skipped: int = 0  # frames the pipeline could not process (counted, logged)
    dropped: int = 0  # frames a live source skipped to keep up
    frames_with_picks: int = 0
    picks: int = 0
    gravity_valid: int = 0
    stage_ms: dict[str, StageTimes] = field(default_factory=dict)
    diagnostics: list[str] = field(default_factory=list)  # the first KEPT_DIAGNOSTICS
    diagnostics_total: int = 0
    interrupted: str = ""
    wall_s: float = 0.0
    tracking: dict[str, int] | None = None  # streaming.tracker.TrackStats
    selection_vs_truth: dict[str, float | int] | None = None  # streaming.selection_score
    # sinks on a worker thread or in a child process (streaming/sink_thread.py,
    # sink_process.py): their own ms per frame, mean
    # (the "sinks" stage is then the time the frame loop waited for them)
    sink_worker_ms: float | None = None
    #: a sink process's CPU a frame (its wall time above includes waiting for the CPU
    #: at its lowered priority)
    sink_cpu_ms: float | None = None
    #: what ran the networks (runtime.choice.Runtime.to_dict): backend, precision, CPU
    runtime: dict[str, Any] | None = None

    def add_timings(self, timings: Mapping[str, float]) -> None:
        for k, v in timings.items():
            self.stage_ms.setdefault(k, StageTimes()).add(v)

    def add_diagnostic(self, text: str) -> None:
        self.diagnostics_total += 1
        if len(self.diagnostics) < KEPT_DIAGNOSTICS:
            self.diagnostics.append(text)

    def stage_p50(self, stage: str, default: float = math.nan) -> float:
        times = self.stage_ms.get(stage)
        return times.median() if times is not None and len(times) else default

    def text(self) -> str:
        lines = [] if self.runtime is None else [_runtime_line(self.runtime)]
        lines += [
            f"frames {self.frames} processed, {self.skipped} skipped, {self.dropped} dropped"
            + (f" (stopped: {self.interrupted})" if self.interrupted else ""),
            f"picks {self.picks} in {self.frames_with_picks} frames; gravity valid in "
            f"{self.gravity_valid}/{self.frames} frames",
        ]
        if self.stage_ms:
            stages = ", ".join(f"{k} {v.median():.1f}" for k, v in self.stage_ms.items() if len(v))
            lines.append(f"ms per stage (p50): {stages}")
        if self.sink_worker_ms is not None:
            cpu = "" if self.sink_cpu_ms is None else f", {self.sink_cpu_ms:.1f} ms of it CPU"
            lines.append(
                f"sinks off the loop: {self.sink_worker_ms:.1f} ms a frame of their own{cpu} "
                f"(the frame loop waited {self.stage_p50('sinks', 0.0):.1f} ms, p50)"
            )
        if self.frames and self.wall_s:
            lines.append(f"{self.frames / self.wall_s:.2f} frames/s over {self.wall_s:.1f} s")
        if self.tracking and self.tracking.get("frames"):
            t = self.tracking
            below = t.get("kept_below_cut", 0)
            why = f", {below} of them just below the visibility cut" if below else ""
            lines.append(
                f"tracks: {t['tracks']} identities; the first pick changed identity in "
                f"{t['first_pick_changes']} of {t['first_pick_frames']} consecutive frame "
                f"pairs (kept {t['kept']} times against a near-tie{why})"
            )
        v = self.selection_vs_truth
        if v and v.get("frames"):
            lines.append(
                f"selection vs ground truth over {v['frames']} frames: mAP {v['map']:.3f} "
                f"(AP_ADD-S {v['ap_adds']:.3f}, AP_MSSD {v['ap_mssd']:.3f}), top-1 success "
                f"{v['top1_success']:.3f}, coverage {v['coverage']:.3f}"
            )
        for d in self.diagnostics[:10]:
            lines.append(f"  ! {d}")
        n = max(self.diagnostics_total, len(self.diagnostics))
        if n > 10:
            lines.append(f"  ! ... and {n - 10} more diagnostics")
        return "\n".join(lines)

    def as_dict(self) -> dict[str, Any]:
        return {
            "frames": self.frames,
            "skipped": self.skipped,
            "dropped": self.dropped,
            "frames_with_picks": self.frames_with_picks,
            "picks": self.picks,
            "gravity_valid": self.gravity_valid,
            "ms_p50": {k: v.median() for k, v in self.stage_ms.items() if len(v)},
            "ms_p90": {k: v.quantile(0.9) for k, v in self.stage_ms.items() if len(v)},
            "ms_max": {k: v.max for k, v in self.stage_ms.items() if len(v)},
            "diagnostics": list(self.diagnostics),
            "diagnostics_total": max(self.diagnostics_total, len(self.diagnostics)),
            "interrupted": self.interrupted,
            "tracking": self.tracking,
            "selection_vs_truth": self.selection_vs_truth,
            "sink_worker_ms": self.sink_worker_ms,
            "sink_cpu_ms": self.sink_cpu_ms,
            "runtime": self.runtime,
        }


def _runtime_line(rt: dict[str, Any]) -> str:
    cpu = rt.get("cpu", {})
    flags = " ".join(cpu.get("flags", ()))
    return (
        f"networks on {rt.get('backend')} {rt.get('precision')}, {rt.get('threads')} threads; "
        f"CPU {cpu.get('model')} ({flags})"
    )
