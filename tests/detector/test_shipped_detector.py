"""The shipped detector finds the bricks of freshly rendered images; an untrained one cannot."""

from pathlib import Path

import numpy as np
import pytest
import torch

from jenga_stream.detector.data import load_rgb, read_split
from jenga_stream.detector.evaluate import graspable_recall
from jenga_stream.detector.infer import WEIGHTS, Detector
from jenga_stream.detector.postprocess import iou_matrix
from jenga_stream.runtime.choice import choose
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
    untrained = Detector(runtime=choose("torch", "fp32"))  # the eager module itself runs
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


@pytest.mark.parametrize(("backend", "precision"), [("torch", "bf16"), ("onnxruntime", "fp32")])
def test_every_backend_finds_what_torch_fp32_finds(
    small_dataset: Path, backend: str, precision: str
) -> None:
    item = read_split(small_dataset / "test", limit=1)[0]
    rgb = load_rgb(item.path)
    a = Detector(runtime=choose("torch", "fp32"))(rgb)
    b = Detector(runtime=choose(backend, precision))(rgb)
    assert len(a) >= 5 and abs(len(a) - len(b)) <= 2
    iou = iou_matrix(a.xyxy, b.xyxy)
    assert np.median(iou.max(axis=1)) > 0.9


def test_corrupt_weights_are_refused(tmp_path: Path) -> None:
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="not a jenga-stream weights file"):
        Detector(bad)
