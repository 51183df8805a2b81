"""Read the ground truth of a BOP split back (millimetres -> metres here)."""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from jenga_stream.dataset.bop import load_json, scene_dirs
from jenga_stream.imu import up_in_camera

F64 = NDArray[np.float64]

#: the record ``jenga-stream generate`` writes beside a split's scenes: its settings
GENERATION_RECORD = "generation_config.json"
MM_TO_M = 1e-3


@dataclass(frozen=True)
class ImageTruth:
    """Ground truth of one image, every brick, camera frame, metres."""

    scene_id: int
    im_id: int
    camera_matrix: F64  # (3, 3)
    rotations: F64  # (N, 3, 3) cam_R_m2c
    translations: F64  # (N, 3) cam_t_m2c in metres
    graspable: NDArray[np.bool_]  # (N,)
    visib_fract: F64  # (N,)
    up_cam: F64 | None  # unit up-vector in the camera frame from the IMU, if recorded

    @property
    def key(self) -> tuple[int, int]:
        return (self.scene_id, self.im_id)


def _image_truth(
    scene_id: int, im: str, gt: list, info: list, cam: dict, imu: dict | None
) -> ImageTruth:
    n = len(gt)
    rot = np.array([g["cam_R_m2c"] for g in gt], dtype=np.float64).reshape(n, 3, 3)
    trans = np.array([g["cam_t_m2c"] for g in gt], dtype=np.float64).reshape(n, 3) * MM_TO_M
    up = None
    if imu is not None and im in imu:
        rec = imu[im]
        cam_from_imu = np.eye(4)
        cam_from_imu[:3, :3] = np.array(rec["cam_R_i2c"], dtype=np.float64).reshape(3, 3)
        up = up_in_camera(rec["acc"], cam_from_imu)
    return ImageTruth(
        scene_id=scene_id,
        im_id=int(im),
        camera_matrix=np.array(cam["cam_K"], dtype=np.float64).reshape(3, 3),
        rotations=rot,
        translations=trans,
        graspable=np.array([bool(i.get("graspable", False)) for i in info], dtype=bool),
        visib_fract=np.array([float(i["visib_fract"]) for i in info], dtype=np.float64),
        up_cam=up,
    )


def iter_split(split_dir: Path) -> Iterator[ImageTruth]:
    """Every image of every complete scene of a split, in (scene, image) order."""
    if not split_dir.is_dir():
        raise FileNotFoundError(f"{split_dir} does not exist")
    scenes = scene_dirs(split_dir)
    if not scenes:
        raise FileNotFoundError(f"{split_dir} holds no complete BOP scene")
    for scene in scenes:
        gt = load_json(scene / "scene_gt.json")
        info = load_json(scene / "scene_gt_info.json")
        cam = load_json(scene / "scene_camera.json")
        imu = load_json(scene / "scene_imu.json") if (scene / "scene_imu.json").is_file() else None
        for im in sorted(gt, key=int):
            if im not in info or im not in cam:
                raise ValueError(
                    f"{scene}: image {im} is in scene_gt.json but not in all BOP files"
                )
            yield _image_truth(int(scene.name), im, gt[im], info[im], cam[im], imu)


def generation_record(split_dir: Path) -> Any:
    """What a split records it was generated with (the parsed ``GENERATION_RECORD``), or
    None when it has none; ValueError naming the file when it is not readable JSON."""
    path = Path(split_dir) / GENERATION_RECORD
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: not readable as JSON ({exc})") from None
