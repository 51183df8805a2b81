"""A tiny detector training setup: the 20-image fixture split as train and val."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

import pytest

from jenga_stream.detector.config import DetectorConfig


@pytest.fixture
def tiny_detector_data(small_dataset: Path, tmp_path: Path) -> Path:
    """train and val both link the fixture split (with centre anchors nothing is written
    into it)."""
    root = tmp_path / "data"
    root.mkdir()
    for name in ("train", "val"):
        (root / name).symlink_to(small_dataset / "test")
    (root / "models").symlink_to(small_dataset / "models")
    return root


@pytest.fixture
def tiny_train_config() -> Callable[..., DetectorConfig]:
    """Seconds per epoch: batches of 4, 4 val images, centre anchors."""

    def make(epochs: int, **train: object) -> DetectorConfig:
        base = DetectorConfig()
        changes: dict[str, object] = {
            "epochs": epochs,
            "batch_size": 4,
            "val_images": 4,
            "anchor": "centre",
            "warmup_steps": 2,
            **train,
        }
        return dataclasses.replace(base, train=dataclasses.replace(base.train, **changes))

    return make
