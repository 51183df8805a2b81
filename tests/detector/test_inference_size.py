"""The size frames are resized to at run time (``InferenceConfig``), chosen after training."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from jenga_stream.detector.config import DetectorConfig, InferenceConfig
from jenga_stream.detector.data import load_rgb, read_split, resize_for_network
from jenga_stream.detector.infer import Detector
from jenga_stream.detector.postprocess import iou_matrix
from jenga_stream.weights_io import file_id, load_weights


def test_the_size_defaults_to_the_training_input_and_is_checked() -> None:
    cfg = DetectorConfig()
    assert cfg.input_size == (cfg.model.input_width, cfg.model.input_height)
    wider = dataclasses.replace(cfg, infer=InferenceConfig(576, 448))
    assert wider.input_size == (576, 448)
    assert InferenceConfig.parse("576x448") == wider.infer
    assert DetectorConfig.from_dict(wider.to_dict()) == wider
    older = cfg.to_dict()
    del older["infer"]  # weights from before session 11
    assert DetectorConfig.from_dict(older).input_size == (512, 384)
    assert DetectorConfig.from_dict(older).infer.resize == "area"
    assert cfg.infer.resize == "linear"
    session11 = wider.to_dict()
    del session11["infer"]["resize"]  # weights of session 11: measured with "area"
    assert DetectorConfig.from_dict(session11).infer == InferenceConfig(576, 448, "area")
    with pytest.raises(ValueError, match="resize"):
        InferenceConfig(576, 448, "cubic")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="both"):
        InferenceConfig(576, None)
    with pytest.raises(ValueError, match="multiples of 32"):
        InferenceConfig(576, 440)


def test_resizing_reports_the_scale_back_to_image_pixels() -> None:
    rgb = np.random.default_rng(0).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    for resize in ("linear", "area"):
        net, sx, sy = resize_for_network(rgb, (576, 448), resize)
        assert net.shape == (448, 576, 3)
        assert (sx, sy) == pytest.approx((640 / 576, 480 / 448))
    linear, area = (resize_for_network(rgb, (576, 448), r)[0] for r in ("linear", "area"))
    assert not np.array_equal(linear, area)  # the option reaches OpenCV


def test_the_network_finds_the_same_boxes_at_both_sizes(small_dataset: Path) -> None:
    """Boxes come back in image pixels whatever the input size: the shipped size and the
    training size agree on the bricks of a rendered image."""
    shipped = Detector()
    assert shipped.config.input_size == (576, 448)  # docs/detector.md, session 11
    trained_size = Detector()
    trained_size.config = dataclasses.replace(trained_size.config, infer=InferenceConfig())
    for item in read_split(small_dataset / "test", limit=3):
        rgb = load_rgb(item.path)
        a, b = shipped(rgb), trained_size(rgb)
        gt = item.boxes[item.visib >= 0.5]
        for d in (a, b):
            assert (iou_matrix(gt, d.xyxy).max(axis=1) >= 0.5).mean() >= 0.9
        assert np.median(iou_matrix(a.xyxy, b.xyxy).max(axis=1)) > 0.85


def test_the_cli_checks_the_size(tmp_path: Path, capsys) -> None:
    from jenga_stream.cli import main

    out = tmp_path / "d.pt"
    args = ["train", "detector", "--data", str(tmp_path), "--out", str(out)]
    for bad in ("576", "576x440", "ax448"):
        assert main([*args, "--input-size", bad]) == 2
        assert "--input-size" in capsys.readouterr().err
    assert not out.exists()


def test_a_finished_run_takes_a_new_size_and_rechooses_the_threshold_there(
    tiny_detector_data: Path, tiny_train_config, tmp_path: Path
) -> None:
    from jenga_stream.detector.train import train_detector

    out = tmp_path / "run" / "d.pt"
    cfg = tiny_train_config(1)
    train_detector(tiny_detector_data, out, cfg, progress=False, loader_workers=0)
    before = load_weights(out, "detector")
    wider = dataclasses.replace(cfg, infer=InferenceConfig(576, 448))
    train_detector(tiny_detector_data, out, wider, progress=False, loader_workers=0)
    after = load_weights(out, "detector")
    assert DetectorConfig.from_dict(after["config"]).input_size == (576, 448)
    assert after["meta"]["epoch"] == before["meta"]["epoch"] == 1  # no epoch was added
    for k, v in before["state_dict"].items():
        assert torch.equal(after["state_dict"][k], v)
    assert "lower_bound_by_threshold" in after["meta"]["operating_threshold"]
    # a fine-tune from it records where it started, with that run's schedule and data
    tuned = tmp_path / "tuned.pt"
    train_detector(tiny_detector_data, tuned, cfg, progress=False, init=out, loader_workers=0)
    rec = load_weights(tuned, "detector")["meta"]["init"]
    assert rec["id"] == file_id(out) and rec["epoch"] == 1
    assert rec["train_data"] == after["meta"]["train_data"] and rec["train"]["epochs"] == 1
    # another training config is still refused
    other = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, lr=1e-3))
    with pytest.raises(ValueError, match="another config"):
        train_detector(tiny_detector_data, out, other, progress=False, loader_workers=0)
