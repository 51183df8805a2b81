"""Shared fixtures: tiny datasets and models built in code (nothing downloaded)."""

from __future__ import annotations

from pathlib import Path

import pytest

from jenga_stream.cli import main
from jenga_stream.objects import ObjectModel, cuboid_model


@pytest.fixture(scope="session")
def brick() -> ObjectModel:
    return cuboid_model()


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
