"""The per-frame pipeline (SPEC section 6): detect -> pose -> visibility -> height -> select.

``Pipeline()(rgb, K, gravity)`` returns a :class:`FrameResult` holding every
stage, so that sinks (Rerun, MCAP) and reviewers can see why each brick was or
was not picked. Without a usable gravity estimate the height-based filters
report themselves unavailable and the picks are vision-only (``mode``).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from jenga_stream.detections import Detections
from jenga_stream.detector.infer import Detector
from jenga_stream.gravity import GravityEstimate
from jenga_stream.objects import ObjectModel
from jenga_stream.pose.infer import PoseEstimator, Poses
from jenga_stream.selection.filters import ObjectBox
from jenga_stream.selection.select import Selection, SelectionConfig, select
from jenga_stream.selection.silhouette import (
    amodal_counts,
    mask_areas,
    mask_disagreement,
    silhouette_rows,
    visibility_ratios,
)

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class Pick:
    index: int  # into the frame's detections
    rank: int  # 0 = best
    cam_from_obj: F64  # (4, 4) metres
    height_m: float  # along gravity, relative to the camera (NaN without gravity)
    visib_ratio: float
    score: float  # detector confidence
    pose_confidence: float  # PnP inlier ratio
    mode: str  # "full" or "vision_only"
    track_id: int = -1  # identity across frames (streaming.tracker); -1 untracked


@dataclass(frozen=True)
class FrameResult:
    image_size: tuple[int, int]  # (width, height)
    camera_matrix: F64
    detections: Detections
    poses: Poses
    visible_px: F64  # (N,) predicted visible-mask pixels
    amodal_px: F64  # (N,) amodal silhouette pixels at the estimated pose (NaN: none)
    visib_ratio: F64  # (N,)
    selection: Selection
    gravity: GravityEstimate | None
    timings_ms: Mapping[str, float] = field(default_factory=dict)
    #: (N,) identity of each candidate across frames, -1 for none; set by the streaming
    #: runner's tracker (jenga_stream.streaming.tracker), None for a single frame
    track_ids: NDArray[np.int64] | None = None
    #: (N,) pixels of disagreement between each pose and the predicted masks
    #: (selection.silhouette.mask_disagreement): its silhouette on a farther brick's
    #: visible mask, its own mask outside its silhouette; NaN without a pose, None where
    #: not computed
    contradicted_px: F64 | None = None
    unexplained_px: F64 | None = None

    def __len__(self) -> int:
        return len(self.detections)

    @property
    def heights(self) -> F64:
        return self.selection.heights

    @property
    def picks(self) -> tuple[Pick, ...]:
        s, p = self.selection, self.poses
        return tuple(
            Pick(
                index=int(i),
                rank=r,
                cam_from_obj=p.cam_from_obj[i],
                height_m=float(s.heights[i]),
                visib_ratio=float(self.visib_ratio[i]),
                score=float(self.detections.scores[i]),
                pose_confidence=float(p.confidence[i]),
                mode=s.mode,
                track_id=-1 if self.track_ids is None else int(self.track_ids[i]),
            )
            for r, i in enumerate(s.picks)
        )


class Pipeline:
    """The networks are loaded once; each call processes one frame."""

    def __init__(
        self,
        detector: Detector | None = None,
        pose: PoseEstimator | None = None,
        *,
        model: ObjectModel | None = None,
        selection: SelectionConfig | None = None,
    ) -> None:
        self.detector = detector or Detector()
        self.pose = pose or PoseEstimator()
        self.model = self.pose.object_model if model is None else model
        self.box = ObjectBox.from_vertices(self.model.vertices)
        self.selection = selection or SelectionConfig()

    @property
    def versions(self) -> dict[str, str]:
        return {"detector": self.detector.weights_id, "pose": self.pose.weights_id}

    def __call__(
        self,
        rgb: np.ndarray,
        camera_matrix: np.ndarray,
        gravity: GravityEstimate | None = None,
        *,
        selection: SelectionConfig | None = None,
    ) -> FrameResult:
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"pipeline wants an (H, W, 3) uint8 RGB image, got {rgb.shape}")
        k = np.asarray(camera_matrix, dtype=np.float64).reshape(3, 3)
        h, w = rgb.shape[:2]
        t0 = time.perf_counter()
        det = self.detector(rgb)
        t1 = time.perf_counter()
        poses = self.pose(rgb, k, det)
        t2 = time.perf_counter()
        windows = [r.window(w, h) for r in poses.rois]  # each mask is zero outside its RoI
        visible = mask_areas(poses.masks, windows)
        rows = silhouette_rows(self.model, poses.cam_from_obj, k, w, h)  # one raster, two uses
        amodal = amodal_counts(self.model, poses.cam_from_obj, k, w, h, rows=rows)
        ratio = visibility_ratios(visible, amodal)
        contradicted, unexplained = mask_disagreement(
            self.model,
            poses.cam_from_obj,
            poses.masks,
            k,
            use=poses.ok & np.isfinite(ratio),
            windows=windows,
            rows=rows,
            areas=visible,
        )
        t3 = time.perf_counter()
        cfg = selection or self.selection
        with np.errstate(divide="ignore", invalid="ignore"):
            shares = (contradicted / amodal, unexplained / visible)
        sel = select_poses(poses, ratio, gravity, self.box, cfg, *shares)
        t4 = time.perf_counter()
        timings = {
            "detect": 1000 * (t1 - t0),
            "pose_network": poses.timings_ms["network"],
            "pnp_and_masks": poses.timings_ms["pnp_and_masks"],
            "visibility": 1000 * (t3 - t2),
            "select": 1000 * (t4 - t3),
            "total": 1000 * (t4 - t0),
        }
        return FrameResult(
            (w, h),
            k,
            det,
            poses,
            visible,
            amodal,
            ratio,
            sel,
            gravity,
            timings,
            contradicted_px=contradicted,
            unexplained_px=unexplained,
        )


def select_poses(
    poses: Poses,
    ratio: np.ndarray,
    gravity: GravityEstimate | None,
    box: ObjectBox,
    config: SelectionConfig,
    contradicted: np.ndarray | None = None,
    unexplained: np.ndarray | None = None,
) -> Selection:
    """Stage 3 on a frame's poses: candidates are the successful poses with a finite
    visibility ratio, enough PnP inliers and (when given) neither ``contradicted`` (the
    share of each silhouette on a farther brick's mask) nor ``unexplained`` (the share
    of each mask outside its silhouette) beyond the config's limits; heights need a
    usable gravity estimate (else vision-only)."""
    return select(
        poses.cam_from_obj[:, :3, :3],
        poses.cam_from_obj[:, :3, 3],
        ratio,
        None if gravity is None else gravity.usable_up,
        box,
        config,
        valid=poses.ok & np.isfinite(ratio),
        confidence=poses.confidence,
        n_inliers=poses.n_inliers,
        contradicted=contradicted,
        unexplained=unexplained,
    )
