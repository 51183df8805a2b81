"""The shipped detector: load weights (``weights_only=True``), frame in, Detections out."""

from __future__ import annotations

import copy
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch

from jenga_stream.detections import Detections
from jenga_stream.detector.config import DetectorConfig
from jenga_stream.detector.data import resize_for_network
from jenga_stream.detector.model import CenterNet, fuse_batchnorm
from jenga_stream.detector.postprocess import decode
from jenga_stream.runtime.choice import Runtime, choose
from jenga_stream.runtime.engines import GRAPH_BACKENDS, Engine, TorchEngine, graph_engine
from jenga_stream.weights_io import file_id, load_weights

WEIGHTS = Path(__file__).resolve().parent.parent / "weights" / "detector.pt"


def to_tensor(net_rgb: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(net_rgb).permute(2, 0, 1).float().div_(255.0)


def fast_variant(
    model: CenterNet, size: tuple[int, int], *, freeze: bool = True
) -> torch.nn.Module:
    """The eval ``model`` for bf16 frames of raw uint8 values (0..255, exact in bf16), NHWC:
    BN folded into the convs, the 1/255 input scale folded into the stem, weights cast to
    bf16 once (autocast would re-cast them every frame), and the graph frozen with oneDNN's
    conv+add+ReLU fusion. At 576x448 on the 2-core AMX machine the freeze takes the network
    from 15.0 to 13.5 ms (docs/detector.md).

    torch.jit is deprecated in favour of torch.compile, which costs 20-50 s a shape here
    (PLATFORM.md); the freeze costs under a second. If it fails (a torch without it), the
    folded eager module is returned: same outputs, 10% slower."""
    fused = fuse_batchnorm(copy.deepcopy(model))  # ``model`` itself stays as it was
    stem = fused.stem[0]  # type: ignore[index]
    assert isinstance(stem, torch.nn.Conv2d)
    with torch.no_grad():
        stem.weight.mul_(1.0 / 255.0)
    fused = fused.to(dtype=torch.bfloat16, memory_format=torch.channels_last)  # type: ignore[call-overload]
    if not freeze:
        return fused
    example = torch.zeros((1, 3, size[1], size[0]), dtype=torch.bfloat16)
    example = example.contiguous(memory_format=torch.channels_last)
    try:
        with warnings.catch_warnings(), torch.inference_mode():
            warnings.simplefilter("ignore", DeprecationWarning)
            graph = torch.jit.freeze(torch.jit.trace(fused, example, strict=False).eval())
            return torch.jit.optimize_for_inference(graph)
    except (RuntimeError, AttributeError) as exc:  # pragma: no cover - depends on torch
        warnings.warn(f"detector graph freeze unavailable ({exc}); running eager", stacklevel=2)
        return fused


OUTPUTS = ("heatmap", "size", "offset")


class Detector:
    """``Detector()(rgb)`` -> boxes in the image's pixels, on the ``runtime``'s backend and
    precision (default: ``runtime.choose()``, the choice for this CPU): torch bf16 is the
    fast variant (``fast_variant``; ``freeze=False``: without the frozen graph), torch
    fp32 the plain eager model, onnxruntime the exported graph (runtime/engines.py)."""

    def __init__(
        self,
        weights: Path | None = None,
        *,
        runtime: Runtime | None = None,
        freeze: bool = True,
        score_threshold: float | None = None,
    ) -> None:
        path = WEIGHTS if weights is None else Path(weights)
        blob = load_weights(path, "detector")
        self.config = DetectorConfig.from_dict(blob["config"])
        self.meta: dict[str, Any] = dict(blob.get("meta", {}))
        self.weights_id = file_id(path)
        model = CenterNet(self.config.model)
        model.load_state_dict(blob["state_dict"])
        self.model = model.eval()  # the network as trained: fp32, BN unfolded
        self.runtime = choose() if runtime is None else runtime
        self.engine = self._engine(model, freeze)
        self.score_threshold = (
            float(self.meta.get("score_threshold", 0.3))
            if score_threshold is None
            else score_threshold
        )

    def _engine(self, model: CenterNet, freeze: bool) -> Engine:
        w, h = self.config.input_size
        rt = self.runtime
        if rt.backend in GRAPH_BACKENDS:
            return graph_engine(model, self.weights_id, rt, height=h, width=w, outputs=OUTPUTS)
        if rt.precision == "bf16":
            fast = fast_variant(model, (w, h), freeze=freeze)

            def bf16(frames: np.ndarray) -> list[np.ndarray]:
                # raw 0..255 values (exact in bf16): the fast variant's stem scales them
                x = torch.from_numpy(frames).permute(0, 3, 1, 2).to(torch.bfloat16)
                out = fast(x)
                return [out[k].float().numpy() for k in OUTPUTS]

            return TorchEngine(bf16, "torch bf16 (BN and 1/255 folded, frozen graph)", fast)

        def fp32(frames: np.ndarray) -> list[np.ndarray]:
            x = torch.from_numpy(frames).permute(0, 3, 1, 2).float().div_(255.0)
            out = model(x)
            return [out[k].numpy() for k in OUTPUTS]

        return TorchEngine(fp32, "torch fp32 (eager)", model)

    def raw(self, rgb: np.ndarray, *, min_score: float = 0.05) -> Detections:
        """The decoded boxes at or above ``min_score``, at most ``MAX_DETECTIONS`` after the
        NMS (postprocess.decode; the AP evaluation's floor is 0.05)."""
        net, sx, sy = resize_for_network(rgb, self.config.input_size, self.config.infer.resize)
        heatmap, size, offset = (o[0] for o in self.engine(net[None]))
        return decode(
            heatmap,
            size,
            offset,
            stride=self.config.model.stride,
            scale_x=sx,
            scale_y=sy,
            min_score=min_score,
        )

    def __call__(self, rgb: np.ndarray) -> Detections:
        """Detections at the operating threshold."""
        return self.raw(rgb, min_score=self.score_threshold)
