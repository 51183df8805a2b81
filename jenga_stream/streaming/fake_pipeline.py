"""A stand-in for :class:`~jenga_stream.pipeline.Pipeline` that needs no trained weights.

For fault-injection tests, soak runs and kill trials, where the networks are absent or
would only cost time. Same call, ``(rgb, K, gravity) -> FrameResult``, and the attributes
the CLI reads (``box``, ``pose.config.model.bits``, ``versions``, ``selection``,
``detector.config``/``pose.config``). It "detects" a fixed stack of four bricks (three
on the floor, one on top) seen from a fixed camera, projected with the frame's K; the real
:func:`~jenga_stream.selection.select.select` chooses among them with the frame's gravity,
so without a usable estimate the picks are vision-only (``mode``, ``unavailable``) exactly
as the pipeline's would be. It refuses what the pipeline refuses (anything but an
(H, W, 3) uint8 image: ValueError). ``delay_s`` stands in for inference time.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from jenga_stream.detections import Detections
from jenga_stream.detector.config import DetectorConfig
from jenga_stream.geometry import invert, look_at, make_transform, project, rot_z
from jenga_stream.gravity import GravityEstimate
from jenga_stream.objects import cuboid_model
from jenga_stream.pipeline import FrameResult, select_poses
from jenga_stream.pose.config import PoseConfig
from jenga_stream.pose.decoding import RoI
from jenga_stream.pose.masks import RoiMasks
from jenga_stream.pose.poses import Poses
from jenga_stream.selection.filters import ObjectBox
from jenga_stream.selection.select import SelectionConfig

#: world (z up) positions of the bricks' centres, metres; the last one lies on the middle
BRICKS_WORLD = ((-0.25, 0.0, 0.0355), (0.0, 0.0, 0.0355), (0.25, 0.0, 0.0355), (0.0, 0.0, 0.108))

_EPS = SelectionConfig().eps_vis
#: only the first brick is occluded, whatever the default eps_vis: it sits well below the
#: threshold, the others at or just above it (the last one on top)
VISIBILITY = (0.7 * _EPS, _EPS + 0.3 * (1 - _EPS), _EPS + 0.2 * (1 - _EPS), _EPS + 0.5 * (1 - _EPS))
WORLD_FROM_CAM = look_at([0.3, -0.9, 0.8], [0.0, 0.0, 0.05])


@dataclass
class _Named:
    config: Any
    weights_id: str = "fake"


@dataclass
class FakePipeline:
    delay_s: float = 0.0
    selection: SelectionConfig = field(default_factory=SelectionConfig)
    calls: int = 0
    runtime: None = None  # no network runs

    def __post_init__(self) -> None:
        self.model = cuboid_model()
        self.box = ObjectBox.from_vertices(self.model.vertices)
        self.detector = _Named(DetectorConfig(), "fake-detector")
        self.pose = _Named(PoseConfig(), "fake-pose")
        cam_from_world = invert(WORLD_FROM_CAM)
        self.cam_from_obj = np.stack(
            [cam_from_world @ make_transform(rot_z(0.1), t) for t in BRICKS_WORLD]
        )

    def close(self) -> None:
        """As Pipeline.close: this pipeline starts no threads."""

    @property
    def versions(self) -> dict[str, str]:
        return {"detector": self.detector.weights_id, "pose": self.pose.weights_id}

    def __call__(
        self, rgb: np.ndarray, camera_matrix: np.ndarray, gravity: GravityEstimate | None = None
    ) -> FrameResult:
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"pipeline wants an (H, W, 3) uint8 RGB image, got {rgb.shape}")
        t0 = time.perf_counter()
        if self.delay_s > 0:
            time.sleep(self.delay_s)
        self.calls += 1
        k = np.asarray(camera_matrix, dtype=np.float64).reshape(3, 3)
        h, w = rgb.shape[:2]
        n = len(self.cam_from_obj)
        half = self.box.extents / 2
        corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * half
        xyxy = np.zeros((n, 4), np.float32)
        masks = np.zeros((n, h, w), bool)
        for i, pose in enumerate(self.cam_from_obj):
            uv = project(k, corners @ pose[:3, :3].T + pose[:3, 3]) + 0.5
            lo = np.clip(uv.min(axis=0), 0, [w, h])
            hi = np.clip(uv.max(axis=0), 0, [w, h])
            xyxy[i] = (*lo, *hi)
            x0, y0, x1, y1 = (int(v) for v in xyxy[i])
            masks[i, y0:y1, x0:x1] = True
        rois = tuple(RoI.around(b) for b in xyxy)
        codes = np.full((n, 64, 64), -1, np.int32)
        codes[:, 16:48, 16:48] = np.arange(n)[:, None, None] * 30000 + 5
        ratio = np.array(VISIBILITY, dtype=np.float64)
        conf = np.full(n, 0.9)
        poses = Poses(
            cam_from_obj=self.cam_from_obj.copy(),
            ok=np.ones(n, bool),
            n_inliers=np.full(n, 360),  # of 400 correspondences: the confidence 0.9 above
            confidence=conf,
            masks=RoiMasks.from_full(masks, [r.window(w, h) for r in rois]),
            codes=codes,
            rois=rois,
            timings_ms={"network": 0.0, "pnp_and_masks": 0.0},
        )
        scores = np.full(n, 0.9, np.float32)
        sel = select_poses(poses, ratio, gravity, self.box, self.selection, scores=scores)
        visible = masks.reshape(n, -1).sum(axis=1).astype(np.float64)
        total = 1000 * (time.perf_counter() - t0)
        return FrameResult(
            image_size=(w, h),
            camera_matrix=k,
            detections=Detections(xyxy, scores),
            poses=poses,
            visible_px=visible,
            amodal_px=visible / ratio,
            visib_ratio=ratio,
            selection=sel,
            gravity=gravity,
            timings_ms={"detect": total, "total": total},
        )
