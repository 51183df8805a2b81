"""Run the pipeline over a BOP split and write the predictions file of the evaluation.

Every candidate with a pose becomes a row (BOP results columns) with the
extras the strategies replay the selection from: ``visib_ratio``,
``height_mm``, ``pose_conf``, ``n_inliers``, ``amodal_px``, ``visible_px``,
``contradicted_px`` (silhouette pixels on a farther brick's visible mask),
``unexplained_px`` (mask pixels outside the silhouette) and the gravity
estimate used, ``up_x, up_y, up_z`` (the dataset's accelerometer reading at
the image, through ``cam_R_i2c``).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from jenga_stream.dataset.reader import ImageTruth, iter_split
from jenga_stream.detector.data import load_rgb
from jenga_stream.evaluation.predictions import Candidates, write_predictions
from jenga_stream.gravity import GravityEstimate
from jenga_stream.pipeline import Pipeline
from jenga_stream.results import FrameResult

COLUMNS = (
    "visib_ratio",
    "height_mm",
    "pose_conf",
    "n_inliers",
    "amodal_px",
    "visible_px",
    "contradicted_px",
    "unexplained_px",
    "up_x",
    "up_y",
    "up_z",
)


def _column(values: np.ndarray | None, keep: np.ndarray) -> np.ndarray:
    return np.full(len(keep), np.nan) if values is None else values[keep]


def candidates(result: FrameResult) -> Candidates:
    """The frame's hypotheses with a pose, as evaluation candidates."""
    p = result.poses
    keep = np.flatnonzero(p.ok & np.isfinite(result.visib_ratio))
    up = np.full(3, np.nan)
    if result.gravity is not None and result.gravity.usable_up is not None:
        up = result.gravity.usable_up
    n = len(keep)
    attrs = {
        "visib_ratio": result.visib_ratio[keep],
        "height_mm": result.heights[keep] * 1000.0,
        "pose_conf": p.confidence[keep].astype(np.float64),
        "n_inliers": p.n_inliers[keep].astype(np.float64),
        "amodal_px": result.amodal_px[keep],
        "visible_px": result.visible_px[keep],
        "contradicted_px": _column(result.contradicted_px, keep),
        "unexplained_px": _column(result.unexplained_px, keep),
        "up_x": np.full(n, up[0]),
        "up_y": np.full(n, up[1]),
        "up_z": np.full(n, up[2]),
    }
    return Candidates(
        p.cam_from_obj[keep, :3, :3].copy(),
        p.cam_from_obj[keep, :3, 3].copy(),
        result.detections.scores[keep].astype(np.float64),
        attrs,
    )


def predict_split(
    split_dir: Path,
    out: Path,
    pipeline: Pipeline,
    *,
    limit: int | None = None,
    progress: bool = True,
) -> dict[str, float]:
    """Write ``out`` (CSV); returns counts and the median ms per frame."""
    truths = list(iter_split(split_dir))[:limit]
    totals: list[float] = []

    def rows() -> Iterator[tuple[tuple[int, int], Candidates, float]]:
        for i, truth in enumerate(truths):
            yield truth.key, candidates(run_image(pipeline, split_dir, truth, totals)), totals[-1]
            if progress and (i + 1) % 50 == 0:
                print(
                    f"  {i + 1}/{len(truths)} images, {np.median(totals) * 1000:.0f} ms/frame",
                    file=sys.stderr,
                    flush=True,
                )

    n_rows = write_predictions(out, rows(), columns=COLUMNS)
    return {
        "images": len(truths),
        "rows": n_rows,
        "ms_per_frame_p50": float(np.median(totals) * 1000) if totals else float("nan"),
    }


def run_image(
    pipeline: Pipeline, split_dir: Path, truth: ImageTruth, seconds: list[float]
) -> FrameResult:
    rgb = load_rgb(split_dir / f"{truth.scene_id:06d}" / "rgb" / f"{truth.im_id:06d}.jpg")
    gravity = None if truth.up_cam is None else GravityEstimate.from_up(truth.up_cam)
    t0 = time.perf_counter()
    result = pipeline(rgb, truth.camera_matrix, gravity)
    seconds.append(time.perf_counter() - t0)
    return result
