"""Weights files: the record of what a fine-tune started from."""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from jenga_stream.weights_io import file_id, init_record, load_weights, save_weights


def _save(path: Path, seed: int, meta: dict) -> Path:
    torch.manual_seed(seed)
    save_weights(path, nn.Linear(3, 2), {"train": {"epochs": seed, "lr": 0.1 * seed}}, meta)
    return path


def test_a_chain_of_fine_tunes_reads_back_to_its_first_run(tmp_path: Path) -> None:
    data = {"dir": "data/x/train", "used": 40, "seed": 0}
    first = _save(tmp_path / "first.pt", 1, {"epoch": 30, "train_data": data})
    second = _save(
        tmp_path / "second.pt",
        2,
        {"epoch": 8, "init": init_record(first, load_weights(first, "x"))},
    )
    rec = init_record(second, load_weights(second, "x"))
    assert rec["id"] == file_id(second) and rec["epoch"] == 8
    assert rec["train"] == {"epochs": 2, "lr": 0.2}
    inner = rec["init"]
    assert inner["id"] == file_id(first) and inner["train_data"] == data
    assert inner["train"] == {"epochs": 1, "lr": 0.1} and "init" not in inner


def test_weights_without_a_meta_give_their_id_alone(tmp_path: Path) -> None:
    path = tmp_path / "bare.pt"
    torch.save({"state_dict": nn.Linear(2, 2).state_dict(), "config": {}}, path)
    rec = init_record(path, load_weights(path, "x"))
    assert rec == {"file": str(path), "id": file_id(path), "epoch": None}
