"""Frames the benches time: images of a rendered split with many visible bricks."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from jenga_stream.dataset.reader import iter_split
from jenga_stream.detector.data import load_rgb


@dataclass(frozen=True)
class Frame:
    rgb: np.ndarray
    camera_matrix: np.ndarray
    up_cam: np.ndarray
    visible_bricks: int


def crowded_frames(split: Path, n: int, lo: int = 30, hi: int = 40) -> list[Frame]:
    """The first ``n`` images of ``split`` whose GT has ``lo``..``hi`` bricks with a visible
    pixel and an IMU reading; SystemExit with the reason if there are none."""
    try:
        truths = list(iter_split(split))  # ground truth only: JSON, no images
    except FileNotFoundError as exc:  # the split was not generated here
        raise SystemExit(f"{exc} (jenga-stream generate)") from None
    out = []
    for truth in truths:
        n_vis = int((truth.visib_fract > 0).sum())
        if lo <= n_vis <= hi and truth.up_cam is not None:
            path = split / f"{truth.scene_id:06d}" / "rgb" / f"{truth.im_id:06d}.jpg"
            out.append(Frame(load_rgb(path), truth.camera_matrix, truth.up_cam, n_vis))
        if len(out) >= n:
            break
    if not out:
        raise SystemExit(f"no frame of {split} has {lo}-{hi} visible bricks")
    return out


def p50_p90(ms: list[float]) -> tuple[float, float]:
    a, b = np.percentile(ms, [50, 90])
    return float(a), float(b)
