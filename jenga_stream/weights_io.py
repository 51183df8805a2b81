"""Weights files: state dict + config + metadata (+ named tensors), one format for every network.

Written atomically (temp file, then rename) with a human-readable ``.json``
beside; read with ``torch.load(..., weights_only=True)``: no code can run.
Every output names its weights by :func:`file_id` (stem + content hash).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import torch
from torch import nn

from jenga_stream.dataset.reader import generation_record


def file_id(path: Path) -> str:
    """Short content hash identifying a weights file in every output."""
    return f"{path.stem}-{hashlib.sha256(path.read_bytes()).hexdigest()[:12]}"


def save_weights(
    out: Path,
    model: nn.Module,
    config: dict[str, Any],
    meta: dict[str, Any],
    **tensors: torch.Tensor,
) -> None:
    state = {k: v.detach().clone().contiguous() for k, v in model.state_dict().items()}
    tmp = out.with_suffix(out.suffix + ".tmp")
    torch.save({"state_dict": state, "config": config, "meta": meta, **tensors}, tmp)
    tmp.replace(out)
    out.with_suffix(".json").write_text(json.dumps({"config": config, **meta}, indent=1) + "\n")


def load_weights(path: Path, what: str, *, required: tuple[str, ...] = ()) -> dict[str, Any]:
    """The weights blob, or a clear error for a missing, corrupt or foreign file."""
    if not path.is_file():
        raise FileNotFoundError(f"{what} weights {path} do not exist")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # truncated/corrupt, or a pickle that would run code
        raise ValueError(f"{path} is not a jenga-stream weights file ({exc})") from None
    keys = {"state_dict", "config", *required}
    if not isinstance(blob, dict) or not keys <= set(blob):
        raise ValueError(f"{path} is not a jenga-stream {what} weights file (needs {sorted(keys)})")
    return blob


def init_record(path: Path, blob: dict[str, Any]) -> dict[str, Any]:
    """What a fine-tune started from, for its weights' meta: the init file's id, its
    training schedule and data, and (nested) what *it* started from, so a chain of
    fine-tunes reads back to the run that started from random weights."""
    meta = dict(blob.get("meta", {}))
    record: dict[str, Any] = {"file": str(path), "id": file_id(path), "epoch": meta.get("epoch")}
    train = dict(blob.get("config", {})).get("train")
    if isinstance(train, dict):
        record["train"] = {k: train[k] for k in ("epochs", "lr") if k in train}
    for key in ("train_data", "val_data", "init"):
        if key in meta:
            record[key] = meta[key]
    return record


def split_record(split_dir: Path, n_used: int) -> dict[str, Any]:
    """Which data a network was trained on: the split's generation record + how much was used."""
    record: dict[str, Any] = {"dir": str(split_dir), "used": n_used}
    g = generation_record(split_dir)
    if g is not None:
        record.update(
            split=g.get("split"),
            seed=g.get("seed"),
            images=g.get("images"),
            jenga_stream_version=g.get("jenga_stream_version"),
        )
    return record


def tuples(d: dict[str, Any]) -> dict[str, Any]:
    """JSON lists back to the tuples of a frozen config dataclass."""
    return {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
