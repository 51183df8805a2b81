"""The detector's box loss: GIoU on centre-size boxes, and how the training loss uses it."""

from __future__ import annotations

import dataclasses
import itertools

import pytest
import torch

from jenga_stream.detector.config import DetectorConfig, TrainConfig
from jenga_stream.detector.losses import centre_size_to_xyxy, giou, giou_loss


def _boxes(*rows: tuple[float, float, float, float]) -> torch.Tensor:
    return torch.tensor(rows, dtype=torch.float64)


def test_giou_is_one_for_equal_boxes_and_the_iou_for_nested_ones() -> None:
    a = _boxes((0, 0, 4, 2), (1, 1, 3, 3))
    assert torch.allclose(giou(a, a), torch.ones(2, dtype=torch.float64))
    # a box inside another: the hull is the outer box, so GIoU = IoU = area ratio
    outer, inner = _boxes((0, 0, 4, 4)), _boxes((1, 1, 3, 3))
    assert giou(inner, outer).item() == pytest.approx(4 / 16, abs=1e-6)


def test_giou_keeps_falling_as_disjoint_boxes_move_apart() -> None:
    target = _boxes((0, 0, 2, 2))
    values = [giou(_boxes((2 + gap, 0, 4 + gap, 2)), target).item() for gap in (0, 1, 3, 10)]
    assert values[0] == pytest.approx(0.0, abs=1e-6)  # touching: IoU 0, hull = union
    assert all(b < a for a, b in itertools.pairwise(values))
    assert values[-1] > -1.0


def test_giou_is_scale_invariant_unlike_an_l1_error() -> None:
    # the same relative error on a small and a 6x larger box: same GIoU, 6x the L1
    off, size = torch.tensor([[0.5, 0.0]]), torch.tensor([[5.0, 3.0]])
    small = giou_loss(off, size, torch.zeros(1, 2), size)
    large = giou_loss(6 * off, 6 * size, torch.zeros(1, 2), 6 * size)
    assert small.item() == pytest.approx(large.item(), rel=1e-5)
    assert small.item() > 0


def test_a_negative_predicted_size_gives_a_finite_loss_and_gradient() -> None:
    size = torch.tensor([[-2.0, 3.0]], requires_grad=True)
    off = torch.tensor([[0.3, -0.2]], requires_grad=True)
    loss = giou_loss(off, size, torch.zeros(1, 2), torch.tensor([[4.0, 3.0]]))
    loss.backward()
    assert torch.isfinite(loss)
    assert off.grad is not None and torch.isfinite(off.grad).all()
    assert centre_size_to_xyxy(off, size)[0, 2].item() == pytest.approx(0.3)  # zero width


def test_descending_the_giou_loss_moves_a_box_onto_its_target() -> None:
    off = torch.tensor([[3.0, -2.0]], requires_grad=True)
    size = torch.tensor([[2.0, 6.0]], requires_grad=True)
    target_off, target_size = torch.tensor([[0.0, 0.0]]), torch.tensor([[4.0, 4.0]])
    opt = torch.optim.SGD([off, size], lr=0.5)
    first = None
    for _ in range(300):
        opt.zero_grad()
        loss = giou_loss(off, size, target_off, target_size)
        first = loss.item() if first is None else first
        loss.backward()
        opt.step()
    assert first is not None and first > 0.5
    assert loss.item() < 0.02
    assert torch.allclose(off.detach(), target_off, atol=0.3)


def test_older_weights_read_as_trained_without_giou() -> None:
    d = DetectorConfig().to_dict()
    del d["train"]["giou_weight"]
    assert DetectorConfig.from_dict(d).train.giou_weight == 0.0
    assert DetectorConfig.from_dict(DetectorConfig().to_dict()) == DetectorConfig()
    with pytest.raises(ValueError, match="giou_weight"):
        TrainConfig(giou_weight=-1.0)


def test_the_training_loss_adds_the_giou_term_only_when_weighted() -> None:
    from jenga_stream.detector.train import _loss

    torch.manual_seed(0)
    out = {
        "heatmap": torch.randn(1, 1, 6, 8),
        "size": torch.rand(1, 2, 6, 8) * 4,
        "offset": torch.randn(1, 2, 6, 8),
    }
    heat = torch.zeros(1, 1, 6, 8)
    heat[0, 0, 2, 3] = 1.0
    batch = {
        "heat": heat,
        "weight": torch.ones(1, 1, 6, 8),
        "reg": torch.tensor([[0, 2 * 8 + 3, 3.0, 2.0, 0.4, -0.3]]),
    }
    base = DetectorConfig()
    without = dataclasses.replace(base, train=dataclasses.replace(base.train, giou_weight=0.0))
    total0, parts0 = _loss(out, batch, without)
    total5, parts5 = _loss(out, batch, base)
    assert "giou" not in parts0
    assert parts5["giou"] > 0
    assert total5.item() == pytest.approx(
        total0.item() + base.train.giou_weight * parts5["giou"], rel=1e-5
    )


def test_a_negative_giou_weight_is_refused_by_the_cli(tmp_path, capsys) -> None:
    from jenga_stream.cli import main

    out = tmp_path / "d.pt"
    args = ["train", "detector", "--data", str(tmp_path), "--out", str(out)]
    assert main([*args, "--giou-weight", "-0.5"]) == 2
    assert "--giou-weight must be >= 0" in capsys.readouterr().err
    assert not out.exists()
