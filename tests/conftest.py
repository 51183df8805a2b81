"""Shared fixtures: tiny datasets and models built in code (nothing downloaded)."""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable
from pathlib import Path

import pytest

# Under pytest-xdist (make test) each worker takes its share of the cores for torch, ONNX
# Runtime and OpenVINO (jenga_stream.runtime reads OMP_NUM_THREADS), set before they are
# imported: W workers each on every core would run W x cores threads.
_WORKERS = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
if _WORKERS > 1 and "OMP_NUM_THREADS" not in os.environ:
    _CORES = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    os.environ["OMP_NUM_THREADS"] = str(max(1, (_CORES or 1) // _WORKERS))

from jenga_stream.cli import main
from jenga_stream.detector.config import DetectorConfig
from jenga_stream.objects import ObjectModel, cuboid_model
from jenga_stream.pose.encoding import SurfaceCode


@pytest.fixture(scope="session", autouse=True)
def onnx_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The ONNX graphs the onnxruntime backend exports at first use go to a fresh cache
    (runtime/onnx_export.py), not the user's: every run exports them anew, as a fresh
    machine would."""
    path = tmp_path_factory.mktemp("onnx-cache")
    os.environ["JENGA_STREAM_CACHE"] = str(path)
    return path


@pytest.fixture(scope="session")
def brick() -> ObjectModel:
    return cuboid_model()


@pytest.fixture(scope="session")
def shipped_settings_code(brick) -> SurfaceCode:
    """The canonical surface code at the shipped pose net's settings (17 bits, 2 samples a
    code, the NF brick): about 20 s, so built once."""
    return SurfaceCode.build(brick.sample_surface(2 * 2**17), 17)


def generate_cli(out: Path, *extra: str, images: int, views: int | None, seed: int = 5) -> Path:
    """Run ``jenga-stream generate`` in-process; ``views=None`` keeps the default per scene."""
    args = ["generate", "--out", str(out), "--split", "test"]
    args += ["--images", str(images), "--seed", str(seed), "--no-progress", *extra]
    if views is not None:
        args += ["--views-per-scene", str(views)]
    assert main(args) == 0
    return out


@pytest.fixture(scope="session")
def small_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Exactly the issue's acceptance command: --split test --images 20 --seed 5 (2 x 10 views)."""
    out = tmp_path_factory.mktemp("bop")
    return generate_cli(out, "--preview", str(out / "preview.png"), images=20, views=None)


# a tiny detector training setup: the 20-image fixture split as train and val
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


# Modules that hold the suite's longest tests (10-45 s each, measured with --durations on
# the 2-core machines), run first: under ``--dist worksteal`` a worker that runs out of
# tests takes them from the end of the other's queue, so the queues should end with short
# tests. Whole modules move, so module-scoped fixtures are still built once.
LONG_FIRST = (
    "tests/faults/test_kill_and_signals.py",
    "tests/detector/test_ema.py",
    "tests/pose/test_pose_train.py",
    "tests/test_dataset.py",
    "tests/pose/test_pose_geometry.py",
    "tests/test_camera_training.py",
    "tests/detector/test_inference_size.py",
)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    rank = {path: i for i, path in enumerate(LONG_FIRST)}

    def key(item: pytest.Item) -> int:
        path = item.nodeid.split("::", 1)[0]
        return rank.get(path, len(LONG_FIRST))

    items.sort(key=key)  # stable: the order within a module, and of the rest, is kept
