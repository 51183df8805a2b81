"""The whole pipeline with the shipped weights on freshly rendered frames."""

from pathlib import Path

import numpy as np
import pytest

from jenga_stream.dataset.reader import iter_split
from jenga_stream.detector.data import load_rgb
from jenga_stream.evaluation import errors
from jenga_stream.gravity import GravityEstimate
from jenga_stream.pipeline import Pipeline


@pytest.fixture(scope="module")
def pipeline() -> Pipeline:
    return Pipeline()


def frames(data: Path) -> list:
    out = []
    for truth in iter_split(data / "test"):
        rgb = load_rgb(data / "test" / f"{truth.scene_id:06d}" / "rgb" / f"{truth.im_id:06d}.jpg")
        out.append((rgb, truth))
    return out


def test_frame_result_holds_every_stage_consistently(pipeline, small_dataset) -> None:
    rgb, truth = frames(small_dataset)[0]
    r = pipeline(rgb, truth.camera_matrix, GravityEstimate.from_up(truth.up_cam))
    n = len(r)
    assert n >= 5
    assert r.poses.masks.shape == (n, 480, 640) and r.poses.codes.shape[0] == n
    assert r.visib_ratio.shape == r.amodal_px.shape == (n,)
    assert len(r.selection.reasons) == n
    ok = r.poses.ok
    assert np.allclose(r.heights[ok], r.poses.cam_from_obj[ok, :3, 3] @ truth.up_cam)
    assert r.selection.mode == "full" and r.selection.unavailable == ()
    # the pose-mask checks: pixel counts within their wholes, where there is a silhouette
    assert r.contradicted_px is not None and r.unexplained_px is not None
    has = ok & np.isfinite(r.visib_ratio)
    assert has.sum() >= 5
    assert (r.contradicted_px[has] >= 0).all()
    assert (r.contradicted_px[has] <= r.amodal_px[has]).all()
    assert (r.unexplained_px[has] >= 0).all()
    assert (r.unexplained_px[has] <= r.visible_px[has]).all()
    # a right pose explains its own mask: most poses here leave little of it unexplained
    assert np.median(r.unexplained_px[has] / r.visible_px[has]) < 0.1
    for stage in ("detect", "pose_network", "pnp_and_masks", "visibility", "select", "total"):
        assert r.timings_ms[stage] >= 0
    assert r.selection.pick_poses is not None and len(r.picks) >= 1
    for pick in r.picks:
        assert r.selection.reasons[pick.index] == ""
        assert pick.visib_ratio >= pipeline.selection.eps_vis
        # handed out on its layer: on the estimated ray, turned by at most the flat limit
        est = r.poses.cam_from_obj[pick.index]
        np.testing.assert_array_equal(pick.cam_from_obj, r.selection.pick_poses[pick.index])
        cos_turn = (np.trace(pick.cam_from_obj[:3, :3] @ est[:3, :3].T) - 1) / 2
        assert cos_turn >= np.cos(np.radians(pipeline.selection.flat_tilt_deg)) - 1e-9
        ray = est[:3, 3] / np.linalg.norm(est[:3, 3])
        assert np.linalg.norm(np.cross(pick.cam_from_obj[:3, 3], ray)) < 1e-9
        assert pick.height_m == pytest.approx(pick.cam_from_obj[:3, 3] @ truth.up_cam)


def test_picks_are_graspable_bricks_and_vision_only_without_gravity(
    pipeline, small_dataset
) -> None:
    model = errors.load_error_model(small_dataset / "models")
    hits = picked = 0
    for rgb, truth in frames(small_dataset):
        r = pipeline(rgb, truth.camera_matrix, GravityEstimate.from_up(truth.up_cam))
        if not r.picks:
            continue
        picked += 1
        q = np.flatnonzero(truth.graspable)
        t = r.picks[0].cam_from_obj
        e = errors.mssd(
            model, t[None, :3, :3], t[None, :3, 3], truth.rotations[q], truth.translations[q]
        )
        hits += bool(e.size and e.min() < 0.25 * model.diameter)
    assert picked >= 16  # of 20 frames
    # measured 0.29 top-1 success at 0.1 d on the test split (docs/benchmark.md); random
    # choice 0.11: most picks land on a graspable brick within a quarter diameter
    assert hits >= 0.45 * picked
    rgb, truth = frames(small_dataset)[1]
    blind = pipeline(rgb, truth.camera_matrix, None)
    assert blind.selection.mode == "vision_only"
    assert {u.split(":")[0] for u in blind.selection.unavailable} == {"structural"}
    assert np.isnan(blind.heights).all()
    assert all(p.mode == "vision_only" for p in blind.picks)
    invalid = GravityEstimate(truth.up_cam, valid=False, reason="IMU silent")
    assert pipeline(rgb, truth.camera_matrix, invalid).selection.mode == "vision_only"
