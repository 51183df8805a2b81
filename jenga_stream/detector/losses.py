"""The detector's training losses (torch): heatmap focal loss and box GIoU.

Boxes in the regression are centre-size, in output-grid units, relative to the
peak's cell: centre = cell + offset, extent = size. The L1 terms on size and
offset weigh a one-cell error the same on a 5-cell sliver of an occluded brick
and on a 30-cell free brick; IoU, which the benchmark's AP counts, does not. The
GIoU term scores the box the decoder will output, at the scale of that box.
"""

from __future__ import annotations

import torch


def focal_loss(logit: torch.Tensor, target: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """CenterNet's penalty-reduced focal loss, normalised by the number of centres."""
    p = torch.sigmoid(logit).clamp(1e-4, 1 - 1e-4)
    pos = target.eq(1).float()
    pos_loss = torch.log(p) * (1 - p) ** 2 * pos
    neg_loss = torch.log(1 - p) * p**2 * (1 - target) ** 4 * (1 - pos) * weight
    return -(pos_loss.sum() + neg_loss.sum()) / pos.sum().clamp(min=1.0)


def centre_size_to_xyxy(offset: torch.Tensor, size: torch.Tensor) -> torch.Tensor:
    """(N, 2) centre offsets and (N, 2) sizes -> (N, 4) xyxy. A negative predicted size
    (the head is linear) is taken as a degenerate box of zero extent."""
    half = size.clamp(min=0.0) / 2
    return torch.cat([offset - half, offset + half], dim=1)


def giou(pred: torch.Tensor, target: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """Generalised IoU (Rezatofighi et al. 2019) of matching rows of two (N, 4) xyxy
    boxes, in [-1, 1]: the IoU minus the share of the enclosing box that neither covers.
    Unlike the IoU it still has a gradient when the boxes do not overlap."""
    lt = torch.maximum(pred[:, :2], target[:, :2])
    rb = torch.minimum(pred[:, 2:], target[:, 2:])
    inter = (rb - lt).clamp(min=0).prod(dim=1)
    area_p = (pred[:, 2:] - pred[:, :2]).clamp(min=0).prod(dim=1)
    area_t = (target[:, 2:] - target[:, :2]).clamp(min=0).prod(dim=1)
    union = area_p + area_t - inter
    hull = torch.maximum(pred[:, 2:], target[:, 2:]) - torch.minimum(pred[:, :2], target[:, :2])
    hull_area = hull.clamp(min=0).prod(dim=1)
    iou = inter / (union + eps)
    return iou - (hull_area - union) / (hull_area + eps)


def giou_loss(
    offset: torch.Tensor, size: torch.Tensor, offset_t: torch.Tensor, size_t: torch.Tensor
) -> torch.Tensor:
    """Sum over boxes of 1 - GIoU, boxes given as (offset, size) pairs (N, 2) each."""
    return (
        1.0 - giou(centre_size_to_xyxy(offset, size), centre_size_to_xyxy(offset_t, size_t))
    ).sum()
