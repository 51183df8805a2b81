"""The detector network: a small residual backbone, an FPN-lite neck to stride 4, and one
shared CenterNet head (heatmap logit, box size, and the offset from the peak's cell to
the box centre: sub-cell for a centred peak, several cells for a visible anchor).

One 3x3 tower feeds all five output channels: at stride 4 the head runs on the
largest feature map, and three separate towers cost a third of the frame time
for no measured gain (docs/detector.md)."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from jenga_stream.detector.config import ModelConfig


def conv_bn(c_in: int, c_out: int, stride: int = 1, k: int = 3) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, k, stride, k // 2, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    )


class Residual(nn.Module):
    def __init__(self, c: int) -> None:
        super().__init__()
        self.a = conv_bn(c, c)
        self.b = nn.Sequential(nn.Conv2d(c, c, 3, 1, 1, bias=False), nn.BatchNorm2d(c))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(x + self.b(self.a(x)))


class CenterNet(nn.Module):
    """Input (B, 3, H, W) float in [0, 1]; output dict of (B, C, H/stride, W/stride)."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        w = cfg.widths
        self.stem = conv_bn(3, w[0], stride=2)
        stages = []
        for i, n in enumerate(cfg.blocks):
            layers: list[nn.Module] = [conv_bn(w[i], w[i + 1], stride=2)]
            layers += [Residual(w[i + 1]) for _ in range(n)]
            stages.append(nn.Sequential(*layers))
        self.stages = nn.ModuleList(stages)
        self.lateral = nn.ModuleList([nn.Conv2d(c, cfg.neck, 1) for c in w[1:]])
        self.smooth = conv_bn(cfg.neck, cfg.neck)
        out = nn.Conv2d(cfg.head, 5, 1)
        # focal-loss prior: start with p(centre) = 0.01 everywhere (channel 0 is the heatmap)
        with torch.no_grad():
            out.bias[0] = -4.6  # type: ignore[index]
        self.head = nn.Sequential(conv_bn(cfg.neck, cfg.head), out)

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        feats = []
        y = self.stem(x)
        for stage in self.stages:
            y = stage(y)
            feats.append(y)
        top = self.lateral[-1](feats[-1])
        for lat, f in zip(reversed(self.lateral[:-1]), reversed(feats[:-1]), strict=True):
            top = F.interpolate(top, size=f.shape[-2:], mode="nearest") + lat(f)
        y = self.head(self.smooth(top))
        return {"heatmap": y[:, :1], "size": y[:, 1:3], "offset": y[:, 3:5]}


def fuse_batchnorm(model: nn.Module) -> nn.Module:
    """Fold every BatchNorm that directly follows a conv (in a Sequential) into the conv.

    For inference only (eval mode): same outputs up to rounding, fewer kernels.
    """
    from torch.nn.utils.fusion import fuse_conv_bn_eval

    for module in model.modules():
        if not isinstance(module, nn.Sequential):
            continue
        children = list(module)
        for i in range(len(children) - 1):
            conv, bn = children[i], children[i + 1]
            if isinstance(conv, nn.Conv2d) and isinstance(bn, nn.BatchNorm2d):
                module[i] = fuse_conv_bn_eval(conv.eval(), bn.eval())
                module[i + 1] = nn.Identity()
    return model
