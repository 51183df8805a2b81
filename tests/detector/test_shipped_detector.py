"""The shipped detector finds the bricks of freshly rendered images; an untrained one cannot."""

from pathlib import Path

import numpy as np
import pytest
import torch

from jenga_stream.detector.data import load_rgb, read_split
from jenga_stream.detector.evaluate import graspable_recall
from jenga_stream.detector.infer import WEIGHTS, Detector
from jenga_stream.detector.postprocess import iou_matrix
from jenga_stream.weights_io import load_weights


def visible_recall(det: Detector, split_dir: Path, min_visib: float = 0.5) -> float:
    hit = total = 0
    for item in read_split(split_dir):
        d = det(load_rgb(item.path))
        gt = item.boxes[item.visib >= min_visib]
        total += len(gt)
        if len(d) and len(gt):
            hit += int((iou_matrix(gt, d.xyxy).max(axis=1) >= 0.5).sum())
    return hit / total


def test_weights_ship_with_config_and_training_record() -> None:
    blob = load_weights(WEIGHTS, "detector")  # weights_only=True inside
    assert WEIGHTS.stat().st_size < 8_000_000
    meta = blob["meta"]
    assert meta["train_data"]["split"] == "train" and meta["train_data"]["images"] >= 1000
    assert meta["val_data"]["split"] == "val"
    assert "model" in blob["config"] and "train" in blob["config"]


def test_shipped_weights_find_the_bricks(small_dataset: Path) -> None:
    split = small_dataset / "test"
    trained = visible_recall(Detector(), split)
    assert trained >= 0.9
    untrained = Detector(bf16=False)  # the eager module: the fast variant's graph is frozen
    torch.manual_seed(0)
    for p in untrained.model.parameters():
        torch.nn.init.normal_(p, 0.0, 0.02)
    assert visible_recall(untrained, split) < 0.3 < trained
    # graspable bricks specifically, at the operating threshold
    det = Detector()
    m = t = 0
    for item in read_split(split):
        a, b = graspable_recall(det(load_rgb(item.path)), item, det.score_threshold, 0.1)
        m, t = m + a, t + b
    assert t > 0 and m / t >= 0.8  # smoke floor; the acceptance figure is measured on 1000 images


def test_fp32_and_bf16_agree(small_dataset: Path) -> None:
    item = read_split(small_dataset / "test", limit=1)[0]
    rgb = load_rgb(item.path)
    a, b = Detector(bf16=False)(rgb), Detector(bf16=True)(rgb)
    assert abs(len(a) - len(b)) <= 2
    iou = iou_matrix(a.xyxy, b.xyxy)
    assert np.median(iou.max(axis=1)) > 0.9


def test_corrupt_weights_are_refused(tmp_path: Path) -> None:
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="not a jenga-stream weights file"):
        Detector(bad)
