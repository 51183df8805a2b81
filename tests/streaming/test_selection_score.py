"""Streaming evaluation: the run's picks scored against the frames' ground truth."""

from __future__ import annotations

import numpy as np
import pytest

from jenga_stream.detections import Detections
from jenga_stream.evaluation.errors import error_model_of
from jenga_stream.geometry import make_transform
from jenga_stream.gravity import GravityEstimate
from jenga_stream.objects import cuboid_model
from jenga_stream.pipeline import FrameResult, select_poses
from jenga_stream.pose.poses import Poses
from jenga_stream.selection.filters import ObjectBox
from jenga_stream.selection.select import SelectionConfig
from jenga_stream.streaming.frames import FrameTruth
from jenga_stream.streaming.selection_score import SelectionScore

MODEL = cuboid_model()
BOX = ObjectBox.from_vertices(MODEL.vertices)
K = np.array([[615.0, 0, 320], [0, 615.0, 240], [0, 0, 1]])
UP = np.array([0.0, -1.0, 0.0])  # camera y points down


def bricks() -> np.ndarray:
    """Three bricks side by side 1 m in front of the camera; the middle one highest."""
    return np.stack(
        [make_transform(np.eye(3), [x, -0.05 if x == 0 else 0.0, 1.0]) for x in (-0.3, 0, 0.3)]
    )


def result_with(est: np.ndarray, picks_something: bool = True) -> FrameResult:
    n = len(est)
    ratios = np.full(n, 0.95 if picks_something else 0.1)
    poses = Poses(
        est, np.ones(n, bool), np.full(n, 380), np.full(n, 0.95), np.zeros((n, 2, 2), bool),
        np.zeros((n, 2, 2), np.int32), (), {},
    )  # fmt: skip
    g = GravityEstimate.from_up(UP)
    sel = select_poses(poses, ratios, g, BOX, SelectionConfig(steps=("vision",), k=1))
    det = Detections(np.zeros((n, 4), np.float32), np.full(n, 0.9, np.float32))
    return FrameResult(
        image_size=(640, 480),
        camera_matrix=K,
        detections=det,
        poses=poses,
        visible_px=np.ones(n),
        amodal_px=np.ones(n),
        visib_ratio=ratios,
        selection=sel,
        gravity=g,
    )


def truth(graspable: list[bool]) -> FrameTruth:
    return FrameTruth(bricks(), np.array(graspable), np.ones(3), UP)


def test_exact_picks_of_graspable_bricks_score_one_and_wrong_ones_zero() -> None:
    score = SelectionScore(error_model_of(MODEL))
    r = result_with(bricks())
    assert r.selection.picks.tolist() == [1]  # the highest
    for _ in range(3):
        score.update(r, truth([False, True, False]))
    d = score.as_dict()
    assert d["frames"] == 3 and d["map"] == pytest.approx(1.0) and d["top1_success"] == 1.0
    # the same pick when only the outer bricks are graspable: every pick a false positive
    wrong = SelectionScore(error_model_of(MODEL))
    wrong.update(r, truth([True, False, True]))
    assert wrong.as_dict()["map"] == 0.0 and wrong.as_dict()["top1_success"] == 0.0


def test_pose_error_lowers_the_precision_by_threshold_and_no_pick_costs_coverage() -> None:
    score = SelectionScore(error_model_of(MODEL))
    off = bricks()
    off[1, 0, 3] += 0.03  # MSSD 3 cm = 0.11 of the diameter: a TP from 0.15 d on (8 of 10)
    score.update(result_with(off), truth([False, True, False]))
    score.update(result_with(bricks(), picks_something=False), truth([False, True, False]))
    d = score.as_dict()
    assert d["ap_mssd"] == pytest.approx(0.8)
    assert d["ap_adds"] >= d["ap_mssd"]  # ADD-S <= MSSD: the shift slides along a face
    assert d["coverage"] == 0.5 and d["picks"] == 1 and d["frames"] == 2
