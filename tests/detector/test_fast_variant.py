"""The shipped fast variant (BN and the 1/255 input scale folded, bf16, NHWC, frozen graph)
computes what the plain fp32 network computes, at any input size."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from jenga_stream.detector.config import ModelConfig
from jenga_stream.detector.infer import Detector, fast_variant, to_tensor
from jenga_stream.detector.model import CenterNet
from jenga_stream.runtime.choice import choose


def _trained_like() -> CenterNet:
    """A small network with non-trivial BatchNorm statistics, in eval mode."""
    torch.manual_seed(0)
    net = CenterNet(ModelConfig(widths=(8, 16, 16, 24, 32), neck=16, head=16))
    for m in net.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.2, 0.2)
            m.running_var.uniform_(0.5, 2.0)
            m.weight.data.uniform_(0.5, 1.5)
            m.bias.data.uniform_(-0.1, 0.1)
    return net.eval()


@pytest.mark.parametrize("freeze", [True, False])
@pytest.mark.parametrize("size", [(256, 192), (320, 224)])
def test_the_fast_variant_matches_fp32(freeze: bool, size: tuple[int, int]) -> None:
    net = _trained_like()
    rgb = np.random.default_rng(1).integers(0, 256, (size[1], size[0], 3), dtype=np.uint8)
    with torch.inference_mode():
        ref = net(to_tensor(rgb)[None])
        # built at one size; frames at another must come out right too (bench --also-size)
        fast = fast_variant(_trained_like(), (256, 192), freeze=freeze)
        raw = torch.from_numpy(rgb)[None].permute(0, 3, 1, 2).to(torch.bfloat16)
        out = fast(raw)
    assert isinstance(fast, torch.jit.ScriptModule) == freeze
    for k in ("heatmap", "size", "offset"):
        a, b = ref[k].float(), out[k].float()
        assert a.shape == b.shape
        scale = a.abs().max().item()
        assert (a - b).abs().max().item() < 0.05 * scale + 0.02, k  # bf16 rounding only


def test_the_fast_variant_leaves_the_given_network_as_it_was() -> None:
    net = _trained_like()
    before = {k: v.clone() for k, v in net.state_dict().items()}
    fast_variant(net, (256, 192))
    after = net.state_dict()
    assert before.keys() == after.keys()  # no BatchNorm folded away
    for k, v in before.items():
        assert torch.equal(after[k], v), k  # the stem is not rescaled


def test_the_bf16_detector_runs_the_frozen_graph() -> None:
    bf16 = choose("torch", "bf16")
    assert isinstance(Detector(runtime=bf16).engine.module, torch.jit.ScriptModule)
    assert not isinstance(
        Detector(runtime=bf16, freeze=False).engine.module, torch.jit.ScriptModule
    )
    assert Detector().config.infer.resize == "linear"  # docs/detector.md, session 12
