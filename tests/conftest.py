"""Shared fixtures: tiny datasets and models built in code (nothing downloaded)."""

from __future__ import annotations

from pathlib import Path

import pytest

from jenga_stream.cli import main
from jenga_stream.objects import ObjectModel, cuboid_model


@pytest.fixture(scope="session")
def brick() -> ObjectModel:
    return cuboid_model()


def generate_cli(out: Path, *extra: str, images: int = 6, views: int = 3, seed: int = 5) -> Path:
    args = [
        "generate",
        "--out",
        str(out),
        "--split",
        "test",
        "--images",
        str(images),
        "--seed",
        str(seed),
        "--views-per-scene",
        str(views),
        "--no-progress",
        *extra,
    ]
    assert main(args) == 0
    return out


@pytest.fixture(scope="session")
def small_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 6-image test split (2 scenes x 3 views), generated through the CLI."""
    out = tmp_path_factory.mktemp("bop")
    return generate_cli(out, "--preview", str(out / "preview.png"))
