"""RoI crop / cell / paste conventions, training targets, and the hierarchical weights."""

from pathlib import Path

import numpy as np
import pytest
import torch

from jenga_stream.pose.config import PoseModelConfig, PoseTrainConfig
from jenga_stream.pose.decoding import RoI
from jenga_stream.pose.encoding import SurfaceCode
from jenga_stream.pose.infer import paste_mask
from jenga_stream.pose.raycast import ConvexShape
from jenga_stream.pose.samples import (
    cells_from_mask,
    code_targets,
    crop,
    read_instances,
    training_sample,
)
from jenga_stream.pose.train import hierarchical_weights, losses


def test_crop_and_cells_share_the_half_pixel_convention() -> None:
    # an image whose value is its own column index: a crop pixel and a code cell at the same
    # place must read the same column
    img = np.tile(np.arange(640, dtype=np.float32), (480, 1))
    roi = RoI(100.0, 50.0, 128.0)
    c = crop(np.repeat(img[..., None], 3, axis=2), roi, 128)
    # crop pixel j (stride 1 over side 128) sits on image column 100 + j
    assert np.allclose(c[10, :, 0], 100 + np.arange(128), atol=1e-3)
    cells = roi.cell_centres(64)
    assert np.allclose(
        cells[0, :, 0], 100 + 2 * np.arange(64) + 0.5
    )  # between crop pixels 2j, 2j+1


def test_cells_then_paste_round_trips_a_mask() -> None:
    mask = np.zeros((480, 640), bool)
    mask[100:180, 200:330] = True
    roi = RoI.around(np.array([200, 100, 330, 180], np.float64))
    back = paste_mask(cells_from_mask(mask, roi, 64).astype(np.float32), roi, 640, 480)
    assert (back & mask).sum() / (back | mask).sum() > 0.95


def test_training_targets_on_a_rendered_image(small_dataset: Path, brick) -> None:
    inst = read_instances(small_dataset / "test", min_visib=0.9, limit=1)[0]
    code = SurfaceCode.build(brick.sample_surface(2 * 2**10), 10)
    shape = ConvexShape.from_mesh(brick.mesh)
    syms = np.stack(brick.symmetries)
    from jenga_stream.detector.data import load_rgb

    rgb = load_rgb(inst.rgb_path)
    rng = np.random.default_rng(0)
    img, visible, codes, hit_cells = training_sample(
        rng, inst, rgb, code, shape, syms, PoseModelConfig(), PoseTrainConfig()
    )
    valid = visible & hit_cells
    assert img.shape == (128, 128, 3) and visible.shape == codes.shape == (64, 64)
    # a fully visible brick: the visible cells are (almost) exactly the ray-cast hits
    roi_codes, hit = code_targets(
        code, shape, syms, inst.cam_from_obj, inst.camera_matrix, RoI.around(inst.box), 64
    )
    assert valid.sum() > 0.9 * visible.sum() > 100
    # the four symmetric poses give the same code image
    for s in syms:
        other, hit2 = code_targets(
            code, shape, syms, inst.cam_from_obj @ s, inst.camera_matrix, RoI.around(inst.box), 64
        )
        assert np.array_equal(hit, hit2) and np.array_equal(other[hit], roi_codes[hit])


def test_hierarchical_weights_favour_bits_being_learnt() -> None:
    w = hierarchical_weights(torch.tensor([0.0, 0.1, 0.25, 0.4, 0.5]), 0.5)
    # exp(0.5 * min(e, 0.5 - e)): 0 and 0.5 lowest, 0.25 highest
    assert torch.allclose(w, torch.exp(0.5 * torch.tensor([0.0, 0.1, 0.25, 0.1, 0.0])))


def test_bit_loss_and_error_rate() -> None:
    bits = torch.zeros(1, 2, 4, 4)
    bits[:, 1] = 1
    logits = torch.zeros(1, 3, 4, 4)
    logits[:, 1], logits[:, 2] = -10.0, -10.0  # bit 0 right everywhere, bit 1 wrong everywhere
    valid = torch.ones(1, 1, 4, 4)
    _, _, err = losses(logits, torch.ones(1, 1, 4, 4), bits, valid, torch.ones(2))
    assert err.tolist() == pytest.approx([0.0, 1.0])
