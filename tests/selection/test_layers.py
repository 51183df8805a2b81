"""A pose moved along its ray to its layer's height (selection/layers.py) and the picks
that take it."""

import numpy as np
import pytest
from stack_helpers import BOX, cameras, in_camera, stack_3x3x2, up_from_imu

from jenga_stream.selection import layers
from jenga_stream.selection.select import SelectionConfig, select


def test_a_layer_height_is_the_median_of_its_well_seen_poses() -> None:
    h = np.array([1.0, 1.01, 1.02, 0.9, np.nan, 1.5, 1.2])
    seen = np.array([True, True, False, True, True, True, False])
    got = layers.layer_heights(h, seen, 0.035)
    # 0 and 1: each other; 2 (not well seen) takes 0 and 1 and itself; 3 and 5 have no
    # mate; 6 is not well seen and alone; the NaN height has no layer
    np.testing.assert_allclose(got[:3], [1.005, 1.005, 1.01])
    assert np.isnan(got[3:]).all()
    # the second window re-centres on the median: the far member drops out
    h2 = np.array([1.0, 1.03, 1.034, 1.036])
    assert layers.layer_heights(h2, np.ones(4, bool), 0.035)[0] == pytest.approx(1.032)


def test_a_pose_moves_along_its_ray_to_the_layer_height_within_the_gates() -> None:
    up = np.array([0.0, -np.sqrt(0.5), np.sqrt(0.5)])  # looking down at 45 degrees
    # steep rays but the second, which meets the layer at under 3 degrees
    t = np.array([[0.1, -0.5, 1.2], [0.3, 1.0, 1.1], [0.2, -0.5, 1.0], [0.1, -0.1, 1.0]])
    target = (t @ up) * np.array([1.02, 1.02, 1.3, np.nan])
    moved = layers.to_layer(t, t @ up, target)
    assert moved[0] @ up == pytest.approx(target[0])
    np.testing.assert_allclose(moved[0] / moved[0, 2], t[0] / t[0, 2])  # same image point
    np.testing.assert_array_equal(moved[1:], t[1:])  # flat ray, a 30% move, no layer


def _scene():
    world, _ = stack_3x3x2()
    world_from_cam = cameras()[1]
    est = in_camera(world_from_cam, world)
    ratios = np.where(np.arange(18) >= 9, 0.95, 0.3)
    return est, ratios, up_from_imu(world_from_cam)


def test_the_pick_is_handed_out_at_its_layer_height_and_the_ranking_is_unchanged() -> None:
    est, ratios, up = _scene()
    best = 11
    noisy = est.copy()
    noisy[best, :3, 3] *= 0.985  # 1.5% too near along its ray: it reads highest
    cfg = SelectionConfig(steps=("vision", "structural"))
    sel = select(noisy[:, :3, :3], noisy[:, :3, 3], ratios, up, BOX, cfg)
    off = select(
        noisy[:, :3, :3], noisy[:, :3, 3], ratios, up, BOX, SelectionConfig(layer_window=0)
    )
    assert sel.picks.tolist() == off.picks.tolist() == [best]
    assert (
        select(
            noisy[:, :3, :3],
            noisy[:, :3, 3],
            ratios,
            up,
            BOX,
            SelectionConfig(layer_window=0, flat_tilt_deg=0),
        ).pick_poses
        is None
    )
    assert off.pick_poses is not None and sel.pick_poses is not None
    np.testing.assert_array_equal(off.pick_poses[:, :3, 3], noisy[:, :3, 3])  # flat alone
    moved = sel.pick_poses[:, :3, 3]
    true_h, raw_h = est[best, :3, 3] @ up, noisy[best, :3, 3] @ up
    new_h = moved[best] @ up
    assert abs(new_h - true_h) < 1e-9 < abs(raw_h - true_h)  # the exact top layer's height
    err = np.linalg.norm(moved[best] - est[best, :3, 3])
    assert err < 1e-9 < np.linalg.norm(noisy[best, :3, 3] - est[best, :3, 3])
    # the hidden lower layer (ratio 0.3) gives no layer height: its poses stay
    np.testing.assert_array_equal(moved[:9], noisy[:9, :3, 3])
    # without gravity, no layer
    blind = select(noisy[:, :3, :3], noisy[:, :3, 3], ratios, None, BOX, cfg)
    assert blind.pick_poses is None
    with pytest.raises(ValueError, match="layer_min_visibility"):
        SelectionConfig(layer_min_visibility=1.5)
    with pytest.raises(ValueError, match="flat_tilt_deg"):
        SelectionConfig(flat_tilt_deg=90.0)


def test_a_pose_tilted_by_a_few_degrees_is_handed_out_lying_flat() -> None:
    from jenga_stream.geometry import axis_angle

    est, ratios, up = _scene()
    best = 11
    flat = est[best, :3, :3].copy()
    tilted = est.copy()
    tilted[best, :3, :3] = axis_angle([1.0, 0.4, 0.2], np.radians(8.0)) @ flat
    tilted[12, :3, :3] = axis_angle([0.2, 1.0, 0.0], np.radians(25.0)) @ est[12, :3, :3]
    cfg = SelectionConfig(steps=("vision", "structural"))
    sel = select(tilted[:, :3, :3], tilted[:, :3, 3], ratios, up, BOX, cfg)
    assert sel.pick_poses is not None  # every pose hypothesis has its pose on its layer
    got = sel.pick_poses[best, :3, :3]
    # flat again: the same axis along gravity as the true pose, a proper rotation, the
    # least turn (the yaw about gravity kept)
    np.testing.assert_allclose(got[:, 2] @ up, flat[:, 2] @ up, atol=1e-9)
    np.testing.assert_allclose(got.T @ got, np.eye(3), atol=1e-9)
    turn = np.degrees(np.arccos(np.clip((np.trace(got @ tilted[best, :3, :3].T) - 1) / 2, -1, 1)))
    tilt = np.degrees(np.arccos(abs(tilted[best, :3, 2] @ up)))  # 8 degrees in part yaw
    assert 1.0 < tilt < 8.0 and turn == pytest.approx(tilt, abs=1e-6)
    # 25 degrees is a brick lying across, not an error: kept as estimated
    np.testing.assert_allclose(sel.pick_poses[12, :3, :3], tilted[12, :3, :3])
    kept = select(
        tilted[:, :3, :3], tilted[:, :3, 3], ratios, up, BOX, SelectionConfig(flat_tilt_deg=0)
    )
    assert kept.pick_poses is not None
    np.testing.assert_array_equal(kept.pick_poses[best, :3, :3], tilted[best, :3, :3])
