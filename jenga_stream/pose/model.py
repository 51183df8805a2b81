"""The RoI network: a small U-Net, crop (B, 3, S, S) -> (B, C, S/2, S/2) logits
(channel 0: visible mask, channels 1..bits: code bits, most significant first, and for
an amodal net a last channel, the amodal mask; ``PoseModelConfig.channels``)."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from jenga_stream.detector.model import Residual, conv_bn
from jenga_stream.pose.config import PoseModelConfig


class RoiUNet(nn.Module):
    def __init__(self, cfg: PoseModelConfig) -> None:
        super().__init__()
        w = cfg.widths
        self.down = nn.ModuleList()
        c_in = 3
        for c in w:
            self.down.append(nn.Sequential(conv_bn(c_in, c, stride=2), Residual(c)))
            c_in = c
        # decode back to stride 2 (= output_size for input_size / 2)
        self.up = nn.ModuleList(
            [conv_bn(w[i + 1] + w[i], w[i]) for i in reversed(range(len(w) - 1))]
        )
        self.head = nn.Sequential(conv_bn(w[0], w[0]), nn.Conv2d(w[0], cfg.channels, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        skips = []
        for block in self.down:
            x = block(x)
            skips.append(x)
        y = skips[-1]
        for up, skip in zip(self.up, reversed(skips[:-1]), strict=True):
            y = F.interpolate(y, size=skip.shape[-2:], mode="nearest")
            y = up(torch.cat([y, skip], dim=1))
        return self.head(y)
