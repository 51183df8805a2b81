"""Per-image ground truth from a rendered view: poses, masks, visibility, IMU.

Masks (all at pixel centres, OpenCV convention):
    - amodal: the numpy raster of the posed model (``render.raster``), on an
      extended canvas so ``px_count_all`` includes the part outside the image
      (BOP toolkit definition);
    - modal: amodal AND (label pass == this brick). Hence modal is a subset of
      amodal by construction, and every modal pixel's depth is this brick's.
``visib_fract = px_count_visib / px_count_all``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from jenga_stream.geometry import invert
from jenga_stream.graspability import graspability
from jenga_stream.objects import ObjectModel
from jenga_stream.render.raster import silhouette
from jenga_stream.render.renderer import RenderedView
from jenga_stream.scene import ImuReading, SceneSpec, ViewSpec, as_matrix


@dataclass(frozen=True)
class InstanceGT:
    cam_from_obj: NDArray[np.float64]  # 4x4, metres
    amodal: NDArray[np.bool_]  # (H, W), in-image part
    modal: NDArray[np.bool_]  # (H, W)
    px_count_all: int
    px_count_visib: int
    bbox_obj: tuple[int, int, int, int]  # x, y, w, h (amodal, may leave the image)
    bbox_visib: tuple[int, int, int, int]  # (-1,)*4 when not visible
    graspable: bool

    @property
    def visib_fract(self) -> float:
        return self.px_count_visib / self.px_count_all if self.px_count_all else 0.0


@dataclass(frozen=True)
class ImageGT:
    scene_id: int
    im_id: int
    camera_matrix: NDArray[np.float64]
    world_from_cam: NDArray[np.float64]
    cam_from_imu: NDArray[np.float64]
    imu: ImuReading
    rgb: NDArray[np.uint8]
    depth_m: NDArray[np.float32]
    instances: tuple[InstanceGT, ...]


def mask_bbox(mask: np.ndarray) -> tuple[int, int, int, int]:
    rows = np.flatnonzero(mask.any(axis=1))
    if rows.size == 0:
        return (-1, -1, -1, -1)
    cols = np.flatnonzero(mask.any(axis=0))
    return (int(cols[0]), int(rows[0]), int(cols[-1] - cols[0] + 1), int(rows[-1] - rows[0] + 1))


def scene_graspable(spec: SceneSpec, model: ObjectModel) -> np.ndarray:
    poses = np.stack([as_matrix(b.world_from_obj) for b in spec.bricks])
    return graspability(poses, model.bbox_corners).graspable


def image_gt(
    spec: SceneSpec,
    view: ViewSpec,
    rendered: RenderedView,
    model: ObjectModel,
    graspable: np.ndarray,
) -> ImageGT:
    k = spec.intrinsics
    cam_matrix = k.matrix
    world_from_cam = as_matrix(view.world_from_cam)
    cam_from_world = invert(world_from_cam)
    faces = None if model.is_convex else np.asarray(model.mesh.faces)
    instances = []
    for i, brick in enumerate(spec.bricks):
        cam_from_obj = cam_from_world @ as_matrix(brick.world_from_obj)
        sil = silhouette(
            model.vertices,
            faces,
            cam_from_obj,
            cam_matrix,
            k.width,
            k.height,
            convex=model.is_convex,
        )
        amodal = sil.in_image(k.width, k.height)
        modal = amodal & (rendered.labels == i + 1)
        instances.append(
            InstanceGT(
                cam_from_obj=cam_from_obj,
                amodal=amodal,
                modal=modal,
                px_count_all=sil.count,
                px_count_visib=int(modal.sum()),
                bbox_obj=sil.bbox(),
                bbox_visib=mask_bbox(modal),
                graspable=bool(graspable[i]),
            )
        )
    return ImageGT(
        scene_id=spec.scene_id,
        im_id=view.im_id,
        camera_matrix=cam_matrix,
        world_from_cam=world_from_cam,
        cam_from_imu=as_matrix(spec.cam_from_imu),
        imu=view.imu,
        rgb=rendered.rgb,
        depth_m=rendered.depth_m,
        instances=tuple(instances),
    )
