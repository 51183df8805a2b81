"""The shipped detector: load weights (``weights_only=True``), frame in, Detections out."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from jenga_stream.detections import Detections
from jenga_stream.detector.config import DetectorConfig
from jenga_stream.detector.data import resize_for_network
from jenga_stream.detector.model import CenterNet, fuse_batchnorm
from jenga_stream.detector.postprocess import decode
from jenga_stream.weights_io import file_id, load_weights

WEIGHTS = Path(__file__).resolve().parent.parent / "weights" / "detector.pt"


def to_tensor(net_rgb: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(net_rgb).permute(2, 0, 1).float().div_(255.0)


class Detector:
    """``Detector()(rgb)`` -> boxes in the image's pixels. ``bf16=True`` (default) is the
    fast variant on these CPUs; ``bf16=False`` the plain eager fp32 model."""

    def __init__(
        self,
        weights: Path | None = None,
        *,
        bf16: bool = True,
        score_threshold: float | None = None,
    ) -> None:
        path = WEIGHTS if weights is None else Path(weights)
        blob = load_weights(path, "detector")
        self.config = DetectorConfig.from_dict(blob["config"])
        self.meta: dict[str, Any] = dict(blob.get("meta", {}))
        self.weights_id = file_id(path)
        model = CenterNet(self.config.model)
        model.load_state_dict(blob["state_dict"])
        self.model = model.eval()
        self.bf16 = bf16
        if bf16:
            # the fast variant: BN folded into the convs, bf16 weights cast once (autocast
            # would re-cast them every frame), NHWC for the AMX kernels
            self.model = fuse_batchnorm(self.model).to(  # type: ignore[call-overload]
                dtype=torch.bfloat16, memory_format=torch.channels_last
            )
        self.score_threshold = (
            float(self.meta.get("score_threshold", 0.3))
            if score_threshold is None
            else score_threshold
        )

    @torch.inference_mode()
    def raw(self, rgb: np.ndarray, *, min_score: float = 0.05) -> Detections:
        """Every decoded peak above ``min_score`` (for AP evaluation)."""
        net, sx, sy = resize_for_network(rgb, self.config.input_size)
        x = to_tensor(net)[None]
        if self.bf16:
            out = self.model(x.to(torch.bfloat16).contiguous(memory_format=torch.channels_last))
        else:
            out = self.model(x)
        o = {k: v[0].float().numpy() for k, v in out.items()}
        return decode(
            o["heatmap"],
            o["size"],
            o["offset"],
            stride=self.config.model.stride,
            scale_x=sx,
            scale_y=sy,
            min_score=min_score,
        )

    def __call__(self, rgb: np.ndarray) -> Detections:
        """Detections at the operating threshold."""
        return self.raw(rgb, min_score=self.score_threshold)
