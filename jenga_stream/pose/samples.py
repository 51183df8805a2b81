"""Pose training samples from a BOP split: RoI crops and their targets.

For a GT instance: a square RoI around its visible box, jittered (dynamic
zoom-in); the RGB crop at ``input_size``; at the ``output_size`` cell centres
the visible (modal) mask, nearest-pixel from ``mask_visib``, and the code of
the surface point each cell's ray meets first on this brick (hidden or not: the
amodal mask), ray-cast with the symmetry-canonical GT pose
(``symmetry.canonical_pose``), so the four symmetric poses share one target.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from jenga_stream.dataset.bop import load_json, scene_dirs
from jenga_stream.pose.config import PoseModelConfig, PoseTrainConfig
from jenga_stream.pose.decoding import RoI
from jenga_stream.pose.encoding import SurfaceCode
from jenga_stream.pose.raycast import ConvexShape, surface_points
from jenga_stream.pose.symmetry import canonical_pose
from jenga_stream.synth.sensor import at_zoom, degrade

U8 = NDArray[np.uint8]


@dataclass(frozen=True)
class Instance:
    key: tuple[int, int]  # (scene_id, im_id)
    gt_id: int
    rgb_path: Path
    mask_path: Path
    cam_from_obj: NDArray[np.float64]  # metres
    camera_matrix: NDArray[np.float64]
    box: NDArray[np.float64]  # visible box, xyxy continuous pixels
    visib: float


def read_instances(
    split_dir: Path, *, min_visib: float = 0.1, limit: int | None = None
) -> list[Instance]:
    out: list[Instance] = []
    for scene in scene_dirs(split_dir):
        gt, info = load_json(scene / "scene_gt.json"), load_json(scene / "scene_gt_info.json")
        cam = load_json(scene / "scene_camera.json")
        for im in sorted(gt, key=int):
            k = np.array(cam[im]["cam_K"], np.float64).reshape(3, 3)
            for gt_id, (g, i) in enumerate(zip(gt[im], info[im], strict=True)):
                if i["visib_fract"] < min_visib or i["px_count_visib"] == 0:
                    continue
                t = np.eye(4)
                t[:3, :3] = np.array(g["cam_R_m2c"], np.float64).reshape(3, 3)
                t[:3, 3] = np.array(g["cam_t_m2c"], np.float64) / 1000.0
                x, y, w, h = i["bbox_visib"]
                out.append(
                    Instance(
                        (int(scene.name), int(im)),
                        gt_id,
                        scene / "rgb" / f"{int(im):06d}.jpg",
                        scene / "mask_visib" / f"{int(im):06d}_{gt_id:06d}.png",
                        t,
                        k,
                        np.array([x, y, x + w, y + h], np.float64),
                        float(i["visib_fract"]),
                    )
                )
                if limit is not None and len(out) >= limit:
                    return out
    return out


def by_image(instances: list[Instance]) -> dict[tuple[int, int], list[Instance]]:
    """The instances grouped by image (scene_id, im_id), in the order they come."""
    out: dict[tuple[int, int], list[Instance]] = {}
    for inst in instances:
        out.setdefault(inst.key, []).append(inst)
    return out


def crop(rgb: U8, roi: RoI, size: int) -> U8:
    """The RoI resampled to size x size (OpenCV pixel centres on both sides)."""
    a = size / roi.side
    m = np.array([[a, 0.0, (0.5 - roi.x0) * a - 0.5], [0.0, a, (0.5 - roi.y0) * a - 0.5]])
    return cv2.warpAffine(
        rgb, m, (size, size), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT
    )


def cells_from_mask(mask: np.ndarray, roi: RoI, n: int) -> NDArray[np.bool_]:
    """A full-image mask sampled at the RoI's n x n cell centres (nearest pixel)."""
    uv = np.rint(roi.cell_centres(n)).astype(np.int64)
    h, w = mask.shape
    inside = (uv[..., 0] >= 0) & (uv[..., 0] < w) & (uv[..., 1] >= 0) & (uv[..., 1] < h)
    out = np.zeros((n, n), bool)
    out[inside] = mask[uv[..., 1][inside], uv[..., 0][inside]] > 0
    return out


def code_targets(
    code: SurfaceCode,
    shape: ConvexShape,
    symmetries: np.ndarray,
    cam_from_obj: np.ndarray,
    camera_matrix: np.ndarray,
    roi: RoI,
    n: int,
) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """(codes, hit) at the cell centres, from the canonical equivalent of the GT pose."""
    pose = canonical_pose(cam_from_obj, symmetries)
    pts, hit = surface_points(shape, pose, camera_matrix, roi.cell_centres(n).reshape(-1, 2))
    codes = np.zeros(n * n, np.int64)
    if hit.any():
        codes[hit] = code.code_of(pts[hit])
    return codes.reshape(n, n), hit.reshape(n, n)


def jitter_roi(rng: np.random.Generator, box: np.ndarray, cfg: PoseTrainConfig) -> RoI:
    x0, y0, x1, y1 = box
    side = max(x1 - x0, y1 - y0, 2.0) * rng.uniform(*cfg.pad_range)
    cx = (x0 + x1) / 2 + rng.uniform(-cfg.shift, cfg.shift) * side
    cy = (y0 + y1) / 2 + rng.uniform(-cfg.shift, cfg.shift) * side
    return RoI(float(cx - side / 2), float(cy - side / 2), float(side))


def photometric(rng: np.random.Generator, img: U8, cfg: PoseTrainConfig) -> U8:
    j = cfg.colour_jitter
    out = img.astype(np.float32) * rng.uniform(1 - j, 1 + j, 3) + rng.uniform(-30, 30) * j / 0.3
    if rng.random() < cfg.p_blur:
        out = cv2.GaussianBlur(out, (3, 3), 0)
    out += rng.normal(0, rng.uniform(0, cfg.noise_std), out.shape)
    return out.clip(0, 255).astype(np.uint8)


def training_sample(
    rng: np.random.Generator,
    inst: Instance,
    rgb: U8,
    code: SurfaceCode,
    shape: ConvexShape,
    symmetries: np.ndarray,
    model: PoseModelConfig,
    train: PoseTrainConfig,
) -> tuple[U8, NDArray[np.bool_], NDArray[np.int64], NDArray[np.bool_]]:
    """(crop, visible-mask target, code target, amodal mask: the cells whose ray meets the
    brick, where the code target is defined; hidden cells included)."""
    roi = jitter_roi(rng, inst.box, train)
    mask_full = cv2.imread(str(inst.mask_path), cv2.IMREAD_GRAYSCALE)
    if mask_full is None:
        raise FileNotFoundError(f"{inst.mask_path} is missing or unreadable")
    n = model.output_size
    visible = cells_from_mask(mask_full, roi, n)
    codes, hit = code_targets(
        code, shape, symmetries, inst.cam_from_obj, inst.camera_matrix, roi, n
    )
    image = crop(rgb, roi, model.input_size)
    # camera effects at the crop's zoom (no draw when off: the shipped recipe's samples
    # do not change)
    if train.camera.active and rng.random() < train.p_camera:
        image = degrade(image, at_zoom(train.camera, model.input_size / roi.side), rng)
    return photometric(rng, image, train), visible, codes, hit
