"""Pose training: the amodal targets and losses, starting an amodal net from a visible-only
one, and a short fine-tune end to end (init recorded, the estimator reads hidden codes)."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

import jenga_stream.pose.train as pose_train
from jenga_stream.detections import Detections
from jenga_stream.detector.data import load_rgb
from jenga_stream.pose.config import PoseConfig, PoseModelConfig
from jenga_stream.pose.decoding import RoI
from jenga_stream.pose.encoding import SurfaceCode
from jenga_stream.pose.infer import WEIGHTS, PoseEstimator
from jenga_stream.pose.model import RoiUNet
from jenga_stream.pose.samples import crop, read_instances
from jenga_stream.pose.train import code_weights, load_expanding_head, losses, train_pose
from jenga_stream.runtime.choice import choose
from jenga_stream.weights_io import file_id, load_weights


def test_code_weights_cover_hidden_cells_only_for_an_amodal_net() -> None:
    visible = np.array([[1, 1, 0, 0]], bool)
    hit = np.array([[1, 0, 1, 0]], bool)  # cell 1: mask without a ray hit (edge); 2: hidden
    plain = code_weights(visible, hit, PoseConfig())
    assert plain.tolist() == [[1.0, 0.0, 0.0, 0.0]]
    cfg = PoseConfig(replace(PoseModelConfig(), amodal=True))
    cfg = replace(cfg, train=replace(cfg.train, hidden_code_weight=0.25))
    assert code_weights(visible, hit, cfg).tolist() == [[1.0, 0.0, 0.25, 0.0]]


def test_amodal_mask_loss_joins_the_mask_loss() -> None:
    bits = torch.zeros(1, 2, 4, 4)
    visible, amodal = torch.zeros(1, 1, 4, 4), torch.ones(1, 1, 4, 4)
    logits = torch.full((1, 4, 4, 4), -5.0)  # visible right, bits right, amodal wrong
    valid = torch.ones(1, 1, 4, 4)
    w = torch.ones(2)
    plain, _, _ = losses(logits, visible, bits, valid, w)
    with_amodal, bit_loss, err = losses(logits, visible, bits, valid, w, amodal)
    assert plain < 0.01 < 4.0 < with_amodal  # BCE of logit -5 against 1 is ~5
    assert err.tolist() == [0.0, 0.0] and bit_loss < 0.01
    logits[:, -1] = 5.0  # amodal right now; the code slice must not see that channel
    mask_loss, bit_loss, err = losses(logits, visible, bits, valid, w, amodal)
    assert mask_loss < 0.02 and bit_loss < 0.01 and err.tolist() == [0.0, 0.0]


def test_an_amodal_net_starts_as_the_visible_one_with_its_mask_copied() -> None:
    small = PoseModelConfig(widths=(8, 8, 8, 8, 8), bits=4)
    old = RoiUNet(small).eval()
    torch.manual_seed(1)
    for p in old.parameters():  # not the default init: every channel distinct
        p.data.normal_()
    new = RoiUNet(replace(small, amodal=True)).eval()
    load_expanding_head(new, old.state_dict())
    x = torch.rand(2, 3, 128, 128)
    with torch.no_grad():
        a, b = old(x), new(x)
    assert b.shape[1] == a.shape[1] + 1 == small.bits + 2
    torch.testing.assert_close(b[:, :-1], a)
    torch.testing.assert_close(b[:, -1], a[:, 0])
    with pytest.raises(RuntimeError):  # anything else still has to match
        load_expanding_head(RoiUNet(replace(small, amodal=True, bits=5)), old.state_dict())
    with pytest.raises(RuntimeError):
        load_expanding_head(
            RoiUNet(replace(small, amodal=True, widths=(8, 8, 8, 8, 16))), old.state_dict()
        )


def test_fine_tune_an_amodal_net_from_the_shipped_weights(
    tiny_detector_data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # the two trainings that get past their checks build the same surface code (7 s at
    # 17 bits): built once, for real, and handed to both
    built: dict[tuple, SurfaceCode] = {}
    real_build = pose_train.build_code

    def build_once(source, bits, per_code, seed=0):
        key = (repr(source), bits, per_code, seed)
        if key not in built:
            built[key] = real_build(source, bits, per_code, seed)
        return built[key]

    monkeypatch.setattr(pose_train, "build_code", build_once)
    base = PoseConfig.from_dict(load_weights(WEIGHTS, "pose")["config"])
    cfg = PoseConfig(
        replace(base.model, amodal=True),
        replace(
            base.train,
            epochs=1,
            samples_per_epoch=16,
            batch_size=8,
            warmup_steps=1,
            val_instances=8,
            lr=1e-4,
        ),
    )
    out = tmp_path / "pose.pt"
    train_pose(tiny_detector_data, out, cfg, progress=False, init=WEIGHTS, loader_workers=0)
    blob = load_weights(out, "pose", required=("code_centres",))
    assert blob["meta"]["init"]["id"] == file_id(WEIGHTS)
    val = blob["meta"]["val"]
    # the shipped net's codes survive two small steps; the amodal mask starts as the
    # visible one, which lies inside it
    assert val["bit_accuracy_top8"] > 0.8 and 0.5 < val["amodal_iou"] <= 1.0
    assert "hidden_bit_accuracy_top8" in val
    # the estimator reads the last channel as the code region, and codes under it
    est = PoseEstimator(out, decode_threads=1, runtime=choose("torch", "fp32"))
    assert est.config.model.amodal
    inst = read_instances(tiny_detector_data / "val", min_visib=0.1, limit=40)[-1]
    rgb = load_rgb(inst.rgb_path)
    rois = [RoI.around(inst.box)]
    with torch.no_grad():  # widen the amodal mask well past the visible one
        est.model.head[-1].bias[-1] += 4.0
    visible, bits, region = est.logits(rgb, rois)
    assert (region > 0.5).sum() > (visible > 0.5).sum() + 20
    x = torch.from_numpy(crop(rgb, rois[0], 128)).permute(2, 0, 1)[None].float() / 255
    with torch.no_grad():
        raw = est.model(x)
    np.testing.assert_allclose(region, torch.sigmoid(raw[:, -1]).numpy(), atol=1e-5)
    # equal to float32 rounding, which grows with the logit (a wrong channel is off by O(1));
    # under ONEDNN_MAX_CPU_ISA=AVX2 one logit of 3.1 differed by 1.1e-5
    want = raw[0, 1:-1].permute(1, 2, 0).numpy()
    np.testing.assert_allclose(bits[0], want, rtol=1e-5, atol=1e-5)
    got = est(rgb, inst.camera_matrix, Detections(inst.box[None].astype(np.float32), np.ones(1)))
    np.testing.assert_array_equal(got.codes[0] >= 0, region[0] > 0.5)
    est.read_hidden = False
    plain = est.logits(rgb, rois)
    assert plain[2] is plain[0]  # codes under the visible mask only
    # an amodal net starts another amodal run as it is, but not a visible-only one
    again = tmp_path / "again.pt"
    train_pose(tiny_detector_data, again, cfg, progress=False, init=out, loader_workers=0)
    chain = load_weights(again, "pose")["meta"]["init"]
    assert chain["id"] == file_id(out) and chain["init"]["id"] == file_id(WEIGHTS)
    assert chain["train"] == {"epochs": 1, "lr": 1e-4}
    with pytest.raises(ValueError, match="is an amodal net"):
        train_pose(
            tiny_detector_data,
            tmp_path / "plain.pt",
            PoseConfig(base.model, cfg.train),
            progress=False,
            init=out,
            loader_workers=0,
        )
    # another network cannot start it
    with pytest.raises(ValueError, match="another network config"):
        train_pose(
            tiny_detector_data,
            tmp_path / "other.pt",
            PoseConfig(replace(base.model, bits=16), cfg.train),
            progress=False,
            init=WEIGHTS,
            loader_workers=0,
        )


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--hidden-code-weight", "0.3"], "--hidden-code-weight needs --amodal"),
        (["--amodal", "--hidden-code-weight", "-1"], "must not be negative"),
        (["--lr", "0"], "--lr must be positive"),
        (["--init", "missing.pt"], "missing.pt do not exist"),
    ],
)
def test_bad_pose_training_arguments_name_the_problem(
    tiny_detector_data: Path, tmp_path: Path, capsys, args, message
) -> None:
    from jenga_stream.cli import main

    out = tmp_path / "pose.pt"
    code = main(["train", "pose", "--data", str(tiny_detector_data), "--out", str(out), *args])
    assert code == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_older_configs_read_with_defaults_and_foreign_ones_are_refused() -> None:
    d = PoseConfig().to_dict()
    del d["model"]["amodal"], d["train"]["hidden_code_weight"]  # as files before session 14
    assert PoseConfig.from_dict(d) == PoseConfig()
    d["model"]["depth"] = 3
    with pytest.raises(ValueError, match="not a pose network config"):
        PoseConfig.from_dict(d)
