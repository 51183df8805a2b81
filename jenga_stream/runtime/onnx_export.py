"""The networks as ONNX graphs for ONNX Runtime, exported from the shipped .pt weights.

The graph takes what the pipeline has, raw uint8 frames (B, H, W, 3) (the detector's
resized frame, or the pose stage's stacked RoI crops), and gives float32 outputs (B, C,
h, w): the layout change and the cast are in the graph, BatchNorm is folded into the
convs and the 1/255 input scale into the first conv (exact: the convs pad with zeros).

Exported at first use into a cache keyed by the weights file's content hash
(``cached_graph``), or ahead of time by ``jenga-stream export``. Nothing is downloaded.
"""

from __future__ import annotations

import copy
import os
import warnings
from collections.abc import Sequence
from pathlib import Path

import torch
from torch import nn

from jenga_stream.detector.model import fuse_batchnorm

#: bump when the exported graph changes for the same weights (it is in the cache key)
EXPORT_VERSION = 2
OPSET = 17


def cache_dir() -> Path:
    """``$JENGA_STREAM_CACHE``, else ``$XDG_CACHE_HOME/jenga-stream``, else
    ``~/.cache/jenga-stream``."""
    env = os.environ.get("JENGA_STREAM_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "jenga-stream"


#: the precision label of an int8 graph with 7-bit weights, for CPUs without VNNI
#: (runtime/quantize.py); ``int8`` names the 8-bit-weight graph
INT8_7BIT = "int8w7"


def graph_name(weights_id: str, precision: str) -> str:
    """``<weights stem>-<content hash>.<precision>.v<export version>.onnx``."""
    return f"{weights_id}.{precision}.v{EXPORT_VERSION}.onnx"


class Uint8Frames(nn.Module):
    """(B, H, W, 3) uint8 -> the network's outputs as a tuple, in ``outputs`` order (a
    network that returns a dict) or its single tensor."""

    def __init__(self, net: nn.Module, outputs: Sequence[str] | None) -> None:
        super().__init__()
        self.net = net
        self.outputs = tuple(outputs or ())

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        y = self.net(x.permute(0, 3, 1, 2).float())
        if isinstance(y, dict):
            return tuple(y[k] for k in self.outputs)
        return (y,)


def for_export(model: nn.Module) -> nn.Module:
    """A copy of the eval ``model`` with BN folded and 1/255 folded into its first conv."""
    fused = fuse_batchnorm(copy.deepcopy(model).eval())
    first = next(m for m in fused.modules() if isinstance(m, nn.Conv2d))
    if first.in_channels != 3:
        raise ValueError("the network's first conv does not take the RGB input")
    with torch.no_grad():
        first.weight.mul_(1.0 / 255.0)
    return fused


def export(
    model: nn.Module,
    out: Path,
    *,
    height: int,
    width: int,
    outputs: Sequence[str] | None = None,
) -> Path:
    """Write ``model`` (an eval torch module taking (B, 3, H, W) floats in [0, 1]) as an
    ONNX graph taking uint8 frames of any batch and size (``height`` x ``width``: the
    example it is traced at); atomic (a partial file is never left at ``out``)."""
    net = Uint8Frames(for_export(model), outputs).eval()
    names = list(outputs) if outputs else ["logits"]
    example = torch.zeros((1, height, width, 3), dtype=torch.uint8)
    axes = {
        "frames": {0: "batch", 1: "height", 2: "width"},
        **{n: {0: "batch", 2: "rows", 3: "cols"} for n in names},
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    try:
        with warnings.catch_warnings(), torch.no_grad():
            warnings.simplefilter("ignore")  # the exporter's deprecation and tracer notes
            torch.onnx.export(
                net,
                (example,),
                str(tmp),
                input_names=["frames"],
                output_names=names,
                dynamic_axes=axes,
                opset_version=OPSET,
                dynamo=False,
            )
        tmp.replace(out)
    finally:
        tmp.unlink(missing_ok=True)
    return out
