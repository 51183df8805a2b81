"""What the pipeline returns for a frame: :class:`FrameResult` (every stage) and its
:class:`Pick` s. Kept apart from ``pipeline.py`` so that the sinks, the tracker and a
sink process can read results without importing the networks (torch)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from jenga_stream.detections import Detections
from jenga_stream.gravity import GravityEstimate
from jenga_stream.pose.poses import Poses
from jenga_stream.selection.select import Selection

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class Pick:
    index: int  # into the frame's detections
    rank: int  # 0 = best
    cam_from_obj: F64  # (4, 4) metres, at its layer's height (FrameResult.pick_pose)
    height_m: float  # along gravity, relative to the camera (NaN without gravity)
    visib_ratio: float
    score: float  # detector confidence
    pose_confidence: float  # PnP inlier ratio
    mode: str  # "full" or "vision_only"
    track_id: int = -1  # identity across frames (streaming.tracker); -1 untracked


@dataclass(frozen=True, kw_only=True)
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

    def __post_init__(self) -> None:
        n = len(self.detections)
        per_candidate = {
            "poses": len(self.poses.cam_from_obj),
            "visible_px": len(self.visible_px),
            "amodal_px": len(self.amodal_px),
            "visib_ratio": len(self.visib_ratio),
            "selection.heights": len(self.selection.heights),
        }
        for name, arr in (
            ("track_ids", self.track_ids),
            ("contradicted_px", self.contradicted_px),
            ("unexplained_px", self.unexplained_px),
        ):
            if arr is not None:
                per_candidate[name] = len(arr)
        wrong = {k: v for k, v in per_candidate.items() if v != n}
        if wrong:
            raise ValueError(f"FrameResult of {n} detections has other lengths: {wrong}")

    def __len__(self) -> int:
        return len(self.detections)

    @property
    def heights(self) -> F64:
        return self.selection.heights

    def pick_pose(self, i: int) -> tuple[F64, float]:
        """Candidate ``i``'s pose as a pick is given it, and its height: the pose on its
        layer (``Selection.pick_poses``: moved along its ray, so the height scales with the
        distance, and lying flat), else the estimated one."""
        s = self.selection
        pose, height = self.poses.cam_from_obj[i], float(s.heights[i])
        if s.pick_poses is None:
            return pose, height
        t, moved = pose[:3, 3], s.pick_poses[i]
        dist = float(np.linalg.norm(t))
        scale = float(np.linalg.norm(moved[:3, 3])) / dist if dist > 0.0 else 1.0
        return moved, height * scale

    @property
    def picks(self) -> tuple[Pick, ...]:
        s, p = self.selection, self.poses
        posed = [self.pick_pose(int(i)) for i in s.picks]
        return tuple(
            Pick(
                index=int(i),
                rank=r,
                cam_from_obj=posed[r][0],
                height_m=posed[r][1],
                visib_ratio=float(self.visib_ratio[i]),
                score=float(self.detections.scores[i]),
                pose_confidence=float(p.confidence[i]),
                mode=s.mode,
                track_id=-1 if self.track_ids is None else int(self.track_ids[i]),
            )
            for r, i in enumerate(s.picks)
        )
