"""Static int8 graphs (ONNX QDQ, weights per channel) calibrated on training crops.

Activation ranges come from real inputs the networks see: the detector's resized frames
and the pose stage's RoI crops around the bricks of a training split (``Calibration``).
Each network's graph has 8-bit weights. Without VNNI the u8 x s8 kernels sum pairs of
products in 16 bits, which can saturate; ONNX Runtime's guidance for such CPUs is 7-bit
weights (``reduce_range``), so a network listed in ``SEVEN_BIT`` gets a second graph with
them, which ONNX Runtime runs there (choice.py::Runtime.seven_bit_weights). OpenVINO
runs the 8-bit graphs on every CPU (measured with its kernels capped to AVX2,
docs/runtime.md).
Whether int8 pays is measured (bench/backends.py, docs/runtime.md): it becomes a CPU
kind's default only if it keeps the accuracy within 0.005 of fp32 on val.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from jenga_stream.detector.data import load_rgb, resize_for_network
from jenga_stream.pose.decoding import RoI
from jenga_stream.pose.samples import crop

#: per network: a 7-bit-weight graph too, for ONNX Runtime on CPUs without VNNI (the pose
#: network; 7 bits cost it fidelity: its bit logits 0.117 RMS off fp32 against 0.083 with
#: 8, and ours top-1 on val +0.0054 from fp32 against +0.0008; docs/runtime.md), and the
#: output conv kept in fp32 (``keep_head``)
SEVEN_BIT = {"detector": False, "pose": True}
KEEP_HEAD = {"detector": True, "pose": True}


@dataclass(frozen=True)
class Calibration:
    """Inputs to calibrate on: ``detector`` frames (1, H, W, 3) and ``pose`` crop batches
    (B, S, S, 3), uint8."""

    detector: list[np.ndarray]
    pose: list[np.ndarray]


def calibration_inputs(
    split_dir: Path,
    *,
    detector_size: tuple[int, int],
    resize: str,
    crop_size: int,
    images: int = 48,
    crops_per_batch: int = 32,
    min_visib: float = 0.1,
) -> Calibration:
    """The first ``images`` images of a BOP split: each resized for the detector, and
    crops around the visible boxes of its bricks at least ``min_visib`` visible (what the
    pose stage is trained on), in batches."""
    from jenga_stream.pose.samples import by_image, read_instances

    groups = list(by_image(read_instances(split_dir, min_visib=min_visib)).values())[:images]
    frames, crops = [], []
    for insts in groups:
        rgb = load_rgb(insts[0].rgb_path)
        net, _, _ = resize_for_network(rgb, detector_size, resize)
        frames.append(net[None])
        crops += [crop(rgb, RoI.around(i.box), crop_size) for i in insts]
    if not frames:
        raise ValueError(f"{split_dir} has no images with bricks to calibrate on")
    batches = [
        np.stack(crops[i : i + crops_per_batch]) for i in range(0, len(crops), crops_per_batch)
    ]
    return Calibration(frames, batches)


class _Reader:
    """onnxruntime's CalibrationDataReader protocol over a list of inputs."""

    def __init__(self, name: str, inputs: list[np.ndarray]) -> None:
        self._it: Iterator[np.ndarray] = iter(inputs)
        self.name = name

    def get_next(self) -> dict[str, np.ndarray] | None:
        x = next(self._it, None)
        return None if x is None else {self.name: x}


def output_convs(graph: Path) -> list[str]:
    """The convs that write the network's outputs (its last one): kept in fp32, where a
    quantisation step would move heatmap peaks, box sizes and code logits directly."""
    import onnx

    convs = [n.name for n in onnx.load(str(graph)).graph.node if n.op_type == "Conv"]
    return convs[-1:]


def quantize(
    fp32: Path, out: Path, inputs: list[np.ndarray], *, reduce_range: bool, keep_head: bool
) -> Path:
    """``fp32`` (an exported graph) as a static int8 QDQ graph at ``out`` (atomic);
    ``keep_head``: the output conv stays fp32 (``output_convs``)."""
    from onnxruntime.quantization import (
        CalibrationMethod,
        QuantFormat,
        QuantType,
        quantize_static,
    )

    tmp = out.with_name(f".{out.name}.tmp")
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the quantiser's notes on pre-processing
            quantize_static(
                str(fp32),
                str(tmp),
                _Reader("frames", inputs),
                quant_format=QuantFormat.QDQ,
                per_channel=True,
                reduce_range=reduce_range,
                activation_type=QuantType.QUInt8,
                weight_type=QuantType.QInt8,
                calibrate_method=CalibrationMethod.MinMax,
                nodes_to_exclude=output_convs(fp32) if keep_head else None,
            )
        tmp.replace(out)
    finally:
        tmp.unlink(missing_ok=True)
    return out
