"""BOP-format writer (and the small readers the project needs).

Layout (https://github.com/thodan/bop_toolkit/blob/master/docs/bop_datasets_format.md):
    <out>/models/obj_000001.ply, models_info.json        (millimetres)
    <out>/<split>/<scene:06d>/rgb/<im:06d>.jpg
                             depth/<im:06d>.png          (uint16, x depth_scale = mm)
                             mask/<im:06d>_<gt:06d>.png   (amodal, 1-bit PNG, nonzero = in)
                             mask_visib/<im:06d>_<gt:06d>.png (modal)
                             scene_gt.json, scene_gt_info.json, scene_camera.json
                             scene_imu.json   (extra: accelerometer/gyro + extrinsic)
                             scene_gt_coco.json (COCO, see coco.py)
                             scene_spec.json  (extra: the generator's scene description)
Extras never rename or remove a BOP field: ``graspable`` is an added key of
each ``scene_gt_info`` entry, the IMU lives in its own file.
Conversion metres -> millimetres happens here and nowhere else.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import trimesh

from jenga_stream.dataset.groundtruth import ImageGT
from jenga_stream.geometry import invert
from jenga_stream.objects import ObjectModel

OBJ_ID = 1
DEPTH_SCALE_MM = 0.1  # depth png value * 0.1 = mm; 6.5535 m max, farther -> 0 (no data)
JPEG_QUALITY = 95
M_TO_MM = 1000.0


def dump_json(path: Path, data: Any) -> None:
    """Deterministic JSON (fixed key order as built, fixed float repr) written atomically."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=1, sort_keys=False) + "\n")
    tmp.replace(path)


def _mm(values: np.ndarray) -> list[float]:
    return [float(v) for v in np.asarray(values, dtype=np.float64).ravel() * M_TO_MM]


def _flat(values: np.ndarray) -> list[float]:
    return [float(v) for v in np.asarray(values, dtype=np.float64).ravel()]


def models_info(model: ObjectModel) -> dict[str, Any]:
    lo, hi = model.mesh.bounds * M_TO_MM
    syms = []
    for s in model.symmetries:
        if np.allclose(s, np.eye(4)):
            continue
        s_mm = np.array(s, dtype=np.float64)
        s_mm[:3, 3] *= M_TO_MM
        syms.append(_flat(s_mm))
    info: dict[str, Any] = {
        "diameter": model.diameter * M_TO_MM,
        "min_x": float(lo[0]),
        "min_y": float(lo[1]),
        "min_z": float(lo[2]),
        "size_x": float(hi[0] - lo[0]),
        "size_y": float(hi[1] - lo[1]),
        "size_z": float(hi[2] - lo[2]),
    }
    if syms:
        info["symmetries_discrete"] = syms
    return {str(OBJ_ID): info}


def write_models(out: Path, model: ObjectModel) -> None:
    models = out / "models"
    models.mkdir(parents=True, exist_ok=True)
    mesh_mm = model.mesh.copy()
    mesh_mm.apply_scale(M_TO_MM)
    mesh_mm.visual = trimesh.visual.ColorVisuals(
        mesh_mm, vertex_colors=np.tile([170, 85, 55, 255], (len(mesh_mm.vertices), 1))
    )
    ply = mesh_mm.export(file_type="ply", encoding="ascii")
    (models / f"obj_{OBJ_ID:06d}.ply").write_bytes(
        ply if isinstance(ply, bytes) else str(ply).encode()
    )
    dump_json(models / "models_info.json", models_info(model))
    dump_json(models / "model_source.json", {"name": model.name, **model.source})


def _png(path: Path, image: np.ndarray, *, bilevel: bool = False) -> None:
    """PNG, fast zlib level; masks as 1-bit PNGs (6x faster to write, read back as 0/255)."""
    params = [cv2.IMWRITE_PNG_COMPRESSION, 1]
    if bilevel:
        params += [cv2.IMWRITE_PNG_BILEVEL, 1]
    ok, buf = cv2.imencode(".png", image, params)
    if not ok:
        raise OSError(f"could not encode {path}")
    path.write_bytes(buf.tobytes())


class BopSceneWriter:
    """Writes one scene's images as they come, and its JSON files on :meth:`close`."""

    def __init__(self, split_dir: Path, scene_id: int) -> None:
        self.dir = split_dir / f"{scene_id:06d}"
        for sub in ("rgb", "depth", "mask", "mask_visib"):
            (self.dir / sub).mkdir(parents=True, exist_ok=True)
        self.scene_gt: dict[str, list[dict[str, Any]]] = {}
        self.scene_gt_info: dict[str, list[dict[str, Any]]] = {}
        self.scene_camera: dict[str, dict[str, Any]] = {}
        self.scene_imu: dict[str, dict[str, Any]] = {}

    def add(self, gt: ImageGT) -> None:
        key = str(gt.im_id)
        name = f"{gt.im_id:06d}"
        ok, jpg = cv2.imencode(
            ".jpg",
            cv2.cvtColor(gt.rgb, cv2.COLOR_RGB2BGR),
            [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY],
        )
        if not ok:
            raise OSError("could not encode rgb")
        (self.dir / "rgb" / f"{name}.jpg").write_bytes(jpg.tobytes())
        depth = np.round(gt.depth_m.astype(np.float64) * M_TO_MM / DEPTH_SCALE_MM)
        depth[(depth > 65535) | (depth < 0)] = 0
        _png(self.dir / "depth" / f"{name}.png", depth.astype(np.uint16))

        world_from_cam = gt.world_from_cam
        cam_from_world = invert(world_from_cam)
        self.scene_camera[key] = {
            "cam_K": _flat(gt.camera_matrix),
            "depth_scale": DEPTH_SCALE_MM,
            "cam_R_w2c": _flat(cam_from_world[:3, :3]),
            "cam_t_w2c": _mm(cam_from_world[:3, 3]),
        }
        self.scene_imu[key] = {
            "acc": list(gt.imu.acc),
            "gyro": list(gt.imu.gyro),
            "cam_R_i2c": _flat(gt.cam_from_imu[:3, :3]),
            "cam_t_i2c": _mm(gt.cam_from_imu[:3, 3]),
        }
        gts, infos = [], []
        for gt_id, inst in enumerate(gt.instances):
            gts.append(
                {
                    "cam_R_m2c": _flat(inst.cam_from_obj[:3, :3]),
                    "cam_t_m2c": _mm(inst.cam_from_obj[:3, 3]),
                    "obj_id": OBJ_ID,
                }
            )
            infos.append(
                {
                    "bbox_obj": list(inst.bbox_obj),
                    "bbox_visib": list(inst.bbox_visib),
                    "px_count_all": inst.px_count_all,
                    "px_count_valid": int((inst.modal & (gt.depth_m > 0)).sum()),
                    "px_count_visib": inst.px_count_visib,
                    "visib_fract": inst.visib_fract,
                    "graspable": inst.graspable,
                }
            )
            stem = f"{name}_{gt_id:06d}.png"
            _png(self.dir / "mask" / stem, inst.amodal.astype(np.uint8) * 255, bilevel=True)
            _png(self.dir / "mask_visib" / stem, inst.modal.astype(np.uint8) * 255, bilevel=True)
        self.scene_gt[key] = gts
        self.scene_gt_info[key] = infos

    def close(self) -> None:
        """Write the JSON files, scene_gt_info.json last: it marks the scene complete."""
        dump_json(self.dir / "scene_gt.json", self.scene_gt)
        dump_json(self.dir / "scene_camera.json", self.scene_camera)
        dump_json(self.dir / "scene_imu.json", self.scene_imu)
        dump_json(self.dir / "scene_gt_info.json", self.scene_gt_info)


def load_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{path} is missing: is this a BOP scene directory?") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path} is not valid JSON ({exc})") from None


def scene_dirs(split_dir: Path) -> list[Path]:
    """Complete scenes of a split (those whose JSON files were all written)."""
    return sorted(
        p for p in split_dir.iterdir() if p.is_dir() and (p / "scene_gt_info.json").is_file()
    )
