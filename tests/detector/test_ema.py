"""The weights' moving average (detector/ema.py) and how training validates and ships it."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from jenga_stream.detector.config import DetectorConfig, TrainConfig
from jenga_stream.detector.ema import WeightAverage, ema_decay
from jenga_stream.weights_io import load_weights


def _net() -> torch.nn.Module:
    return torch.nn.Sequential(torch.nn.Conv2d(1, 2, 1), torch.nn.BatchNorm2d(2))


def test_the_decay_ramps_up_to_its_limit() -> None:
    assert ema_decay(0.999, 1) == pytest.approx(2 / 11)
    assert ema_decay(0.999, 100) == pytest.approx(101 / 110)
    assert ema_decay(0.999, 100_000) == 0.999


def test_an_update_mixes_old_average_and_new_weights_by_the_decay() -> None:
    torch.manual_seed(0)
    net = _net()
    avg = WeightAverage(net, 0.5)
    w0 = {k: v.clone() for k, v in net.state_dict().items()}
    with torch.no_grad():
        for p in net.parameters():
            p.add_(1.0)
        net[1].running_mean.fill_(3.0)
        net[1].num_batches_tracked.fill_(7)
    avg.update(net, step=1000)  # the ramp is past 0.5: d = 0.5
    got = avg.state_dict()
    for k, w in net.state_dict().items():
        if w.dtype.is_floating_point:
            torch.testing.assert_close(got[k], 0.5 * w0[k] + 0.5 * w)
        else:
            assert torch.equal(got[k], w)  # the batch counter is copied
    assert not any(p.requires_grad for p in avg.module.parameters())


def test_the_average_is_a_copy_that_moves_only_on_update() -> None:
    net = _net()
    avg = WeightAverage(net, 0.9)
    before = avg.state_dict()["0.weight"].clone()
    with torch.no_grad():
        net[0].weight.add_(5.0)
    assert torch.equal(avg.state_dict()["0.weight"], before)
    with pytest.raises(ValueError, match="decay"):
        WeightAverage(net, 1.0)


def test_older_weights_read_as_trained_without_an_average() -> None:
    d = DetectorConfig().to_dict()
    del d["train"]["ema_decay"]
    assert DetectorConfig.from_dict(d).train.ema_decay == 0.0
    assert DetectorConfig.from_dict(DetectorConfig().to_dict()) == DetectorConfig()
    with pytest.raises(ValueError, match="ema_decay"):
        TrainConfig(ema_decay=1.0)


def test_the_cli_refuses_a_decay_outside_0_1(tmp_path: Path, capsys) -> None:
    from jenga_stream.cli import main

    out = tmp_path / "d.pt"
    args = ["train", "detector", "--data", str(tmp_path), "--out", str(out)]
    assert main([*args, "--ema-decay", "1.5"]) == 2
    assert "--ema-decay must be in [0, 1)" in capsys.readouterr().err
    assert not out.exists()


# loader_workers=0: a worker forked from the test process (which has rendered a dataset)
# can deadlock
def test_training_validates_ships_and_resumes_the_average(
    tiny_detector_data: Path, tiny_train_config, tmp_path: Path
) -> None:
    from jenga_stream.detector.train import train_detector

    data = tiny_detector_data

    def _cfg(epochs: int) -> DetectorConfig:
        return tiny_train_config(epochs, ema_decay=0.6)

    # one epoch, then the same run resumed for the second: the average must come back
    # from the checkpoint, not restart from the resumed weights
    split = tmp_path / "split" / "d.pt"
    train_detector(data, split, _cfg(1), progress=False, loader_workers=0)
    first = torch.load(split.with_suffix(".pt.ckpt"), weights_only=True)
    assert set(first["ema"]) == set(first["model"])
    moved = [k for k, v in first["model"].items() if v.dtype.is_floating_point]
    assert any(not torch.equal(first["ema"][k], first["model"][k]) for k in moved)
    # the weights file (its only epoch) holds the average, not the raw weights
    shipped = load_weights(split, "detector")["state_dict"]
    for k in moved:
        torch.testing.assert_close(shipped[k], first["ema"][k])
    assert any(not torch.equal(shipped[k], first["model"][k]) for k in moved)
    # resume for the second epoch from a checkpoint whose average is marked (+100 on one
    # tensor): the mark must carry on, decayed (steps 6-10 keep 0.44-0.55 each, so about
    # 3 is left); an average restarted from the resumed weights would not have it
    key = "stem.0.weight"
    first["config"] = _cfg(2).to_dict()
    first["ema"][key] = first["model"][key] + 100.0
    torch.save(first, split.with_suffix(".pt.ckpt"))
    train_detector(data, split, _cfg(2), progress=False, loader_workers=0)
    resumed = torch.load(split.with_suffix(".pt.ckpt"), weights_only=True)
    assert resumed["epoch"] == 2
    mark = (resumed["ema"][key] - resumed["model"][key]).mean().item()
    assert 1.0 < mark < 10.0
