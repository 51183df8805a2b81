"""The per-frame pipeline (SPEC section 6): detect -> pose -> visibility -> height -> select.

``Pipeline()(rgb, K, gravity)`` returns a :class:`FrameResult` holding every
stage, so that sinks (Rerun, MCAP) and reviewers can see why each brick was or
was not picked. Without a usable gravity estimate the height-based filters
report themselves unavailable and the picks are vision-only (``mode``).
"""

from __future__ import annotations

import time

import numpy as np
from numpy.typing import NDArray

from jenga_stream.detector.infer import Detector
from jenga_stream.gravity import GravityEstimate
from jenga_stream.objects import ObjectModel
from jenga_stream.pose.infer import PoseEstimator
from jenga_stream.pose.poses import Poses
from jenga_stream.results import FrameResult, Pick
from jenga_stream.runtime.choice import Runtime
from jenga_stream.selection.filters import ObjectBox
from jenga_stream.selection.select import Selection, SelectionConfig, select
from jenga_stream.selection.silhouette import (
    amodal_counts,
    mask_disagreement,
    silhouette_rows,
    visibility_ratios,
)

F64 = NDArray[np.float64]

__all__ = ["FrameResult", "Pick", "Pipeline", "select_poses"]  # the result types live in results.py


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
        self.pose = pose or PoseEstimator(runtime=self.detector.runtime)
        self.model = self.pose.object_model if model is None else model
        self.box = ObjectBox.from_vertices(self.model.vertices)
        self.selection = selection or SelectionConfig()

    def close(self) -> None:
        """Stop the pose stage's decoding threads (the pipeline still works after)."""
        self.pose.close()

    def __enter__(self) -> Pipeline:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def runtime(self) -> Runtime:
        """What runs the networks (the detector's and the pose stage's are one choice)."""
        return self.detector.runtime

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
        visible = poses.masks.areas()
        rows = silhouette_rows(self.model, poses.cam_from_obj, k, w, h)  # one raster, two uses
        amodal = amodal_counts(self.model, poses.cam_from_obj, k, w, h, rows=rows)
        ratio = visibility_ratios(visible, amodal)
        contradicted, unexplained = mask_disagreement(
            self.model,
            poses.cam_from_obj,
            poses.masks,
            k,
            use=poses.ok & np.isfinite(ratio),
            rows=rows,
            areas=visible,
        )
        t3 = time.perf_counter()
        cfg = selection or self.selection
        with np.errstate(divide="ignore", invalid="ignore"):
            shares = (contradicted / amodal, unexplained / visible)
        sel = select_poses(poses, ratio, gravity, self.box, cfg, *shares, scores=det.scores)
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
            image_size=(w, h),
            camera_matrix=k,
            detections=det,
            poses=poses,
            visible_px=visible,
            amodal_px=amodal,
            visib_ratio=ratio,
            selection=sel,
            gravity=gravity,
            timings_ms=timings,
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
    scores: np.ndarray | None = None,
) -> Selection:
    """Stage 3 on a frame's poses: candidates are the successful poses with a finite
    visibility ratio, enough PnP inliers and (when given) neither ``contradicted`` (the
    share of each silhouette on a farther brick's mask) nor ``unexplained`` (the share
    of each mask outside its silhouette) beyond the config's limits; heights need a
    usable gravity estimate (else vision-only). ``scores``: the detector's, one per pose
    (what ``tier_key="detector"`` ranks the top tier by)."""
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
        scores=scores,
    )
