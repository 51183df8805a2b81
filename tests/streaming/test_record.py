"""FrameRecord: one frozen record per frame, its timings read-only and its own copy."""

import dataclasses
import pickle

import numpy as np
import pytest

from jenga_stream.gravity import GravityEstimate
from jenga_stream.streaming.frames import CameraFrame, ImuSamples
from jenga_stream.streaming.record import FrameRecord


def record(timings: dict[str, float]) -> FrameRecord:
    frame = CameraFrame(
        3, 1_000, np.zeros((4, 6, 3), np.uint8), np.eye(3), np.eye(4), ImuSamples.empty()
    )
    return FrameRecord(frame, GravityEstimate.from_up(np.array([0.0, -1.0, 0.0])), None, timings)


def test_the_record_is_frozen_and_its_timings_are_a_read_only_copy() -> None:
    timings = {"gravity": 0.3, "detect": 20.0}
    rec = record(timings)
    timings["sinks"] = 1.0  # the caller's dict changes after the hand-off: the record does not
    assert dict(rec.timings_ms) == {"gravity": 0.3, "detect": 20.0}
    with pytest.raises(TypeError):
        rec.timings_ms["detect"] = 0.0  # type: ignore[index]
    with pytest.raises(dataclasses.FrozenInstanceError):
        rec.result = None  # type: ignore[misc]
    assert (rec.index, rec.t_ns, rec.skipped) == (3, 1_000, True)


def test_the_record_pickles_whole_for_the_sink_process() -> None:
    rec = record({"gravity": 0.3})
    back = pickle.loads(pickle.dumps(rec, protocol=5))
    assert back.timings_ms == {"gravity": 0.3} and back.index == 3
    np.testing.assert_array_equal(back.gravity.up_cam, rec.gravity.up_cam)
    with pytest.raises(TypeError):
        back.timings_ms["gravity"] = 1.0  # type: ignore[index]
