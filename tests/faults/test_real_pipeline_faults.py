"""The shipped networks behind the same faults: a damaged recording (a corrupt frame, a
cut tail) of frames with nothing to detect still gives every good frame a result, and
no traceback. Skipped where the weights are not shipped."""

from __future__ import annotations

from pathlib import Path

import pytest
from fault_kit import (
    FaultRecorder,
    Msg,
    chunks,
    fault_log_fixture,  # noqa: F401 (the fault_log fixture)
    make_stream,
    replay,
    stamps_in,
    write_ros2,
)

from jenga_stream.detector.infer import WEIGHTS as DETECTOR_WEIGHTS
from jenga_stream.pose.infer import WEIGHTS as POSE_WEIGHTS

pytestmark = [
    pytest.mark.faults,
    pytest.mark.skipif(
        not (DETECTOR_WEIGHTS.is_file() and POSE_WEIGHTS.is_file()),
        reason="the shipped detector/pose weights are not there",
    ),
]


def test_the_real_pipeline_survives_a_damaged_recording_of_empty_frames(
    tmp_path: Path,
    capfd: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    fault_log: FaultRecorder,
) -> None:
    from jenga_stream.pipeline import Pipeline

    s = make_stream(12)

    def hook(i: int, msg: Msg, log: int) -> list[tuple[Msg, int]] | None:
        return [({**msg, "data": msg["data"][:100]}, log)] if i == 3 else None

    src = write_ros2(tmp_path / "in.mcap", s, image=hook)
    idx = chunks(src)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(src.read_bytes()[: idx[-2].chunk_start_offset + 50])
    good = set().union(*(stamps_in(src, c, s) for c in idx[:-2])) - {s.stamps[3]}
    res = replay(tmp_path, cut, capfd, monkeypatch, pipeline=Pipeline())
    fault_log.check(res, good)
    assert "skipped_corrupt_image 1" in res.out and "warning: truncated" in res.err
    assert all(res.results[t]["picks"] == [] for t in good)  # nothing there to pick
    assert res.summary["skipped"] == 0  # an empty frame is a result, not a failure
