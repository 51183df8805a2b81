"""Detector samples from a BOP split: images in RAM, boxes, and augmentation.

Boxes are the visible boxes (``bbox_visib``) as xyxy in continuous pixel
coordinates (a box over pixel columns x..x+w-1 spans [x, x + w)). Bricks with
``visib_fract < min_visib`` are ignore regions, not negatives.
Augmentation (domain gap to real cameras): scale and crop/pad, horizontal
flip, brightness/contrast/saturation/hue jitter, blur, sensor noise; optionally the
generator's camera effects (``TrainConfig.camera``, synth/sensor.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from jenga_stream.dataset.bop import load_json, scene_dirs
from jenga_stream.detector.anchors import load_scene_anchors
from jenga_stream.detector.config import ModelConfig, TrainConfig
from jenga_stream.synth.sensor import degrade

U8 = NDArray[np.uint8]


@dataclass(frozen=True)
class ImageBoxes:
    key: tuple[int, int]  # (scene_id, im_id)
    path: Path
    boxes: NDArray[np.float32]  # (N, 4) xyxy, visible boxes of visible bricks
    visib: NDArray[np.float32]  # (N,)
    graspable: NDArray[np.bool_]  # (N,)
    # (N, 2) heatmap anchor points in image pixels, NaN: the box centre (detector/anchors.py)
    anchors: NDArray[np.float32] | None = None


def read_split(
    split_dir: Path, *, limit: int | None = None, anchors: bool = False
) -> list[ImageBoxes]:
    """The images of a split with their visible boxes; ``anchors``: with the cached
    anchor points too (:func:`jenga_stream.detector.anchors.ensure_anchor_cache`)."""
    out = []
    for scene in scene_dirs(split_dir):
        info = load_json(scene / "scene_gt_info.json")
        cached = load_scene_anchors(scene) if anchors else {}
        for im in sorted(info, key=int):
            shown = [k for k, i in enumerate(info[im]) if i["px_count_visib"] > 0]
            items = [info[im][k] for k in shown]
            xywh = np.array([i["bbox_visib"] for i in items], np.float32).reshape(-1, 4)
            boxes = np.concatenate([xywh[:, :2], xywh[:, :2] + xywh[:, 2:]], axis=1)
            points = None
            if anchors:
                row = cached[im]
                points = np.array(
                    [row[k] if row[k] is not None else (np.nan, np.nan) for k in shown],
                    np.float32,
                ).reshape(-1, 2)
            out.append(
                ImageBoxes(
                    (int(scene.name), int(im)),
                    scene / "rgb" / f"{int(im):06d}.jpg",
                    boxes,
                    np.array([i["visib_fract"] for i in items], np.float32),
                    np.array([bool(i.get("graspable", False)) for i in items], bool),
                    points,
                )
            )
            if limit is not None and len(out) >= limit:
                return out
    return out


def load_rgb(path: Path) -> U8:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise FileNotFoundError(f"{path} is missing or not an image")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


_INTERPOLATION = {"linear": cv2.INTER_LINEAR, "area": cv2.INTER_AREA}


def resize_for_network(
    rgb: U8, size: tuple[int, int], resize: str = "linear"
) -> tuple[U8, float, float]:
    """The network input (aspect squashed to ``size``, width x height; ``resize``: "linear"
    or "area", InferenceConfig.resize) and image px per input px."""
    h, w = rgb.shape[:2]
    net = cv2.resize(rgb, size, interpolation=_INTERPOLATION[resize])
    return net, w / size[0], h / size[1]


def augment(
    rng: np.random.Generator, rgb: U8, item: ImageBoxes, model: ModelConfig, train: TrainConfig
) -> tuple[U8, np.ndarray, np.ndarray, np.ndarray]:
    """One augmented training crop; returns (image, boxes, ignore boxes, anchors) in crop
    pixels. Anchors (one per box; NaN: the box centre) move with the image; one that ends
    outside its cropped box falls back to the centre.

    The frame is scaled by (inference input / frame width) x a random factor, so bricks
    appear at the sizes the network meets at run time, then cropped or padded."""
    h, w = rgb.shape[:2]
    base = model.input_width / w
    k = base * rng.uniform(*train.scale_range)
    out_w, out_h = train.crop_width, train.crop_height
    # translation: crop a random window when zoomed in, place randomly when zoomed out
    tx = rng.uniform(min(0.0, out_w - k * w), max(0.0, out_w - k * w))
    ty = rng.uniform(min(0.0, out_h - k * h), max(0.0, out_h - k * h))
    flip = rng.random() < train.p_flip
    a = np.array([[k, 0, tx], [0, k, ty]])
    if flip:
        a = np.array([[-1.0, 0, out_w], [0, 1, 0]]) @ np.vstack([a, [0, 0, 1]])
    border = tuple(int(v) for v in rng.integers(0, 256, 3))
    # camera effects on the whole frame, at its own pixel scale (no draw when off, so the
    # shipped recipe's samples do not change)
    if train.camera.active and rng.random() < train.p_camera:
        rgb = degrade(rgb, train.camera, rng)
    img = cv2.warpAffine(rgb, a, (out_w, out_h), flags=cv2.INTER_LINEAR, borderValue=border)
    boxes = item.boxes.astype(np.float64)
    xs = boxes[:, [0, 2]] * a[0, 0] + a[0, 2]
    ys = boxes[:, [1, 3]] * a[1, 1] + a[1, 2]
    moved = np.stack([xs.min(1), ys.min(1), xs.max(1), ys.max(1)], axis=1)
    clipped = moved.copy()
    clipped[:, [0, 2]] = clipped[:, [0, 2]].clip(0, out_w)
    clipped[:, [1, 3]] = clipped[:, [1, 3]].clip(0, out_h)
    area = (moved[:, 2:] - moved[:, :2]).prod(1)
    kept = (clipped[:, 2:] - clipped[:, :2]).clip(0).prod(1)
    frac = np.where(area > 0, kept / np.maximum(area, 1e-9), 0)
    good = (item.visib >= train.min_visib) & (frac >= 0.5)
    ignore = ~good & (kept > 0)
    points = np.full((len(boxes), 2), np.nan)
    if item.anchors is not None:
        p = item.anchors.astype(np.float64)
        points = np.stack([p[:, 0] * a[0, 0] + a[0, 2], p[:, 1] * a[1, 1] + a[1, 2]], axis=1)
        inside = (
            (points[:, 0] > clipped[:, 0])
            & (points[:, 0] < clipped[:, 2])
            & (points[:, 1] > clipped[:, 1])
            & (points[:, 1] < clipped[:, 3])
        )
        points[~inside] = np.nan  # NaN stays NaN: the comparisons are False
    img = _photometric(rng, img, train)
    return (
        img,
        clipped[good].astype(np.float32),
        clipped[ignore].astype(np.float32),
        points[good].astype(np.float32),
    )


def _photometric(rng: np.random.Generator, img: U8, train: TrainConfig) -> U8:
    j = train.colour_jitter
    hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV).astype(np.float32)
    hsv[..., 0] = (hsv[..., 0] + rng.uniform(-8, 8) * j / 0.3) % 180
    hsv[..., 1] *= rng.uniform(1 - j, 1 + j)
    out = cv2.cvtColor(hsv.clip(0, 255).astype(np.uint8), cv2.COLOR_HSV2RGB).astype(np.float32)
    out = (out - 128) * rng.uniform(1 - j, 1 + j) + 128 + rng.uniform(-40, 40) * j / 0.3
    if rng.random() < train.p_blur:
        ksize = int(rng.choice([3, 5]))
        out = cv2.GaussianBlur(out, (ksize, ksize), 0)
    out += rng.normal(0, rng.uniform(0, train.noise_std), out.shape)
    return out.clip(0, 255).astype(np.uint8)
