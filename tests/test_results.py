"""FrameResult: built by keyword, every per-candidate array as long as the detections."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from jenga_stream.streaming.fake_pipeline import FakePipeline


def _result():
    pipe = FakePipeline()
    k = np.array([[615.0, 0, 320], [0, 615.0, 240], [0, 0, 1]])
    return pipe(np.zeros((480, 640, 3), np.uint8), k)


def test_arrays_of_another_length_are_refused_by_name() -> None:
    r = _result()
    assert len(r) > 1
    with pytest.raises(ValueError, match="visib_ratio"):
        dataclasses.replace(r, visib_ratio=r.visib_ratio[:-1])
    with pytest.raises(ValueError, match="track_ids"):
        dataclasses.replace(r, track_ids=np.zeros(len(r) + 1, np.int64))
    assert len(dataclasses.replace(r, track_ids=np.zeros(len(r), np.int64))) == len(r)


def test_fields_are_keyword_only() -> None:
    r = _result()
    fields = [getattr(r, f.name) for f in dataclasses.fields(r)]
    with pytest.raises(TypeError):
        type(r)(*fields)
