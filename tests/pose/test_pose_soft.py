"""Soft decoding of the codes and the whitened PnP refinement (pose/soft.py)."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from jenga_stream.detections import Detections
from jenga_stream.detector.data import load_rgb
from jenga_stream.geometry import axis_angle, invert, look_at, make_transform, rotation_angle
from jenga_stream.pose.decoding import level_centres, read_codes
from jenga_stream.pose.encoding import SurfaceCode
from jenga_stream.pose.infer import PoseEstimator
from jenga_stream.pose.refine import refine_poses
from jenga_stream.pose.samples import by_image, read_instances
from jenga_stream.pose.soft import CodeLevels, SoftRefineConfig, soft_points

K = np.array([[615.0, 0, 320], [0, 615.0, 240], [0, 0, 1]])
BITS = 10  # small enough to build in a moment; the stage does not depend on the length


@pytest.fixture(scope="module")
def code(brick) -> SurfaceCode:
    return SurfaceCode.build(brick.sample_surface(4 * 2**BITS), BITS)


def logits_of(code_value: int, bits: int = BITS, sure: float = 12.0) -> np.ndarray:
    b = (code_value >> np.arange(bits - 1, -1, -1)) & 1
    return np.where(b == 1, sure, -sure).astype(np.float32)


def test_code_levels_hold_every_prefix_group(code) -> None:
    levels = CodeLevels.of(code.centres)
    plain = level_centres(code.centres)
    for k in range(BITS + 1):
        rows = slice(levels.offsets[k], levels.offsets[k] + 2**k)
        np.testing.assert_allclose(levels.points[rows], plain[k])
    top = ((code.centres - code.centres.mean(0)) ** 2).sum(1).mean()
    assert levels.spread[0] == pytest.approx(top)
    assert np.all(levels.spread[levels.offsets[BITS] :] == 0)  # a leaf has no spread
    with pytest.raises(ValueError, match="power of two"):
        CodeLevels.of(code.centres[:-1])


def test_sure_bits_give_the_leaf_and_one_unsure_bit_the_mixture_of_its_two_groups(code) -> None:
    levels, plain = CodeLevels.of(code.centres), level_centres(code.centres)
    c = 0b1011001110
    sure = logits_of(c)
    codes, depth = read_codes(sure[None], 0.25)
    mean, cov = soft_points(sure[None], codes, depth, levels, 5)
    np.testing.assert_allclose(mean[0], code.centres[c], atol=1e-5)
    assert np.linalg.eigvalsh(cov[0]).max() < 1e-6  # (1 mm)^2
    # bit 4 a coin flip, the rest sure: the cell is one of two level-9 groups, evenly
    flip = sure.copy()
    flip[4] = 0.0
    codes, depth = read_codes(flip[None], 0.25)
    assert depth[0] == 4
    mean, cov = soft_points(flip[None], codes, depth, levels, 5)
    below = (c >> (BITS - 9)) & 0b1111  # bits 5..8 of c
    a = plain[9][((c >> (BITS - 4)) << 5) | below]
    b = plain[9][((c >> (BITS - 4)) << 5) | 0b10000 | below]
    np.testing.assert_allclose(mean[0], (a + b) / 2, atol=1e-5)
    # stretched along the line between the two groups, by half their distance
    val, vec = np.linalg.eigh(cov[0])
    gap = (a - b) / np.linalg.norm(a - b)
    assert abs(vec[:, -1] @ gap) > 0.99
    assert np.sqrt(val[-1]) == pytest.approx(np.linalg.norm(a - b) / 2, rel=0.05)
    assert np.sqrt(val[1]) < 0.2 * np.sqrt(val[-1])


def scene(brick, n: int = 300, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(pose, object points, their exact pixels) of a brick 1.5 m away, seen obliquely."""
    cam_from_world = invert(look_at(np.array([0.9, -0.6, 1.1]), np.zeros(3)))
    pose = cam_from_world @ make_transform(axis_angle([0, 0, 1], 0.4), np.zeros(3))
    pts = brick.sample_surface(n, seed=seed)
    uv, _ = cv2.projectPoints(pts, cv2.Rodrigues(pose[:3, :3])[0], pose[:3, 3], K, None)
    return pose, pts, uv.reshape(-1, 2)


def distance_error(a: np.ndarray, b: np.ndarray) -> float:
    return float(abs(np.linalg.norm(a[:3, 3]) / np.linalg.norm(b[:3, 3]) - 1))


def test_refinement_recovers_a_pose_from_a_start_off_in_distance_and_rotation(brick) -> None:
    pose, pts, uv = scene(brick)
    start = pose.copy()
    start[:3, :3] = axis_angle([1, 1, 0], np.radians(2.0)) @ pose[:3, :3]
    start[:3, 3] *= 0.97
    cov = np.broadcast_to(np.eye(3) * 1e-6, (len(pts), 3, 3))
    out, refined = refine_poses(
        uv,
        pts,
        cov,
        np.zeros(len(pts), np.int64),
        start[None],
        np.array([True]),
        K,
        np.array([0.25]),
        SoftRefineConfig(gate=50.0),
    )
    assert refined[0]
    assert distance_error(out[0], pose) < 1e-4
    assert np.degrees(rotation_angle(out[0, :3, :3] @ pose[:3, :3].T)) < 0.05


def test_whitening_trusts_a_point_only_along_the_axes_it_is_sure_of(brick) -> None:
    """Points whose x is off by up to 40 mm (and say so in their covariance): the
    whitened refinement keeps the distance, plain reprojection LM does not."""
    pose, pts, uv = scene(brick, seed=1)
    rng = np.random.default_rng(2)
    off = pts.copy()
    off[:, 0] += np.where(pts[:, 0] > 0, -1.0, 1.0) * rng.uniform(0, 0.04, len(pts))  # shrunk
    cov = np.broadcast_to(np.diag([0.02**2, 1e-6, 1e-6]), (len(pts), 3, 3))
    out, refined = refine_poses(
        uv,
        off,
        cov,
        np.zeros(len(pts), np.int64),
        pose[None],
        np.array([True]),
        K,
        np.array([0.25]),
        SoftRefineConfig(),
    )
    rvec, tvec = cv2.solvePnPRefineLM(
        off, uv, K, None, cv2.Rodrigues(pose[:3, :3])[0], pose[:3, 3].reshape(3, 1).copy()
    )
    plain = make_transform(cv2.Rodrigues(rvec)[0], tvec.ravel())
    assert refined[0]
    assert distance_error(plain, pose) > 0.01
    assert distance_error(out[0], pose) < 0.3 * distance_error(plain, pose)


def test_a_roi_without_a_pose_or_points_keeps_its_pose(brick) -> None:
    pose, pts, uv = scene(brick)
    start = pose.copy()
    start[:3, 3] *= 0.98
    poses = np.stack([start, start, start])
    roi_of = np.r_[np.zeros(100), np.ones(100), np.full(4, 2)].astype(np.int64)
    pick = np.r_[np.arange(100), np.arange(100), np.arange(4)]
    cov = np.broadcast_to(np.eye(3) * 1e-6, (len(pick), 3, 3))
    out, refined = refine_poses(
        uv[pick],
        pts[pick],
        cov,
        roi_of,
        poses,
        np.array([True, False, True]),
        K,
        np.full(3, 0.25),
        SoftRefineConfig(gate=50.0),
    )
    assert refined.tolist() == [True, False, False]
    assert distance_error(out[0], pose) < 1e-4
    np.testing.assert_array_equal(out[1:], poses[1:])


def test_a_runaway_start_keeps_its_pose_quietly(brick) -> None:
    """A degenerate RANSAC pose (a brick 1e39 m away) overflows the refinement: it keeps
    its input pose, the other RoI is still refined, and no warning reaches the user."""
    import warnings

    pose, pts, uv = scene(brick)
    bad = pose.copy()
    bad[:3, 3] = [1e39, -1e39, 1e39]  # past float32: the casts overflow
    good = pose.copy()
    good[:3, 3] *= 0.98
    roi_of = np.r_[np.zeros(len(pts)), np.ones(len(pts))].astype(np.int64)
    cov = np.broadcast_to(np.eye(3) * 1e-6, (2 * len(pts), 3, 3))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out, refined = refine_poses(
            np.r_[uv, uv],
            np.r_[pts, pts],
            cov,
            roi_of,
            np.stack([bad, good]),
            np.array([True, True]),
            K,
            np.full(2, 0.25),
            SoftRefineConfig(gate=50.0),
        )
    assert refined.tolist() == [False, True]
    np.testing.assert_array_equal(out[0], bad)
    assert distance_error(out[1], pose) < 1e-4


def test_rois_refined_together_come_out_as_refined_alone(brick) -> None:
    """The refinement pads every RoI to the frame's largest; padding must change nothing."""
    pose_a, pts_a, uv_a = scene(brick, n=300, seed=3)
    pose_b, pts_b, uv_b = scene(brick, n=120, seed=4)
    starts = []
    for pose, scale in ((pose_a, 0.98), (pose_b, 1.03)):
        s = pose.copy()
        s[:3, 3] *= scale
        starts.append(s)
    cfg = SoftRefineConfig(gate=50.0)

    def run(uv, pts, roi_of, poses):
        cov = np.broadcast_to(np.eye(3) * 4e-6, (len(pts), 3, 3))
        ok = np.ones(len(poses), bool)
        return refine_poses(uv, pts, cov, roi_of, poses, ok, K, np.full(len(poses), 0.5), cfg)[0]

    both = run(
        np.r_[uv_a, uv_b],
        np.r_[pts_a, pts_b],
        np.r_[np.zeros(300), np.ones(120)].astype(np.int64),
        np.stack(starts),
    )
    alone_a = run(uv_a, pts_a, np.zeros(300, np.int64), starts[0][None])
    alone_b = run(uv_b, pts_b, np.zeros(120, np.int64), starts[1][None])
    # float32 sums over another padding width: equal to a micrometre, not to the last bit
    np.testing.assert_allclose(both[0], alone_a[0], atol=1e-6)
    np.testing.assert_allclose(both[1], alone_b[0], atol=1e-6)


def test_settings_out_of_range_are_refused() -> None:
    with pytest.raises(ValueError, match="extra_bits"):
        SoftRefineConfig(extra_bits=11)
    with pytest.raises(ValueError, match="invalid"):
        SoftRefineConfig(max_points=3)
    with pytest.raises(ValueError, match="gate"):
        SoftRefineConfig(gate=0.0)


def test_the_estimator_refines_only_the_poses(small_dataset: Path) -> None:
    images = by_image(read_instances(small_dataset / "test", min_visib=0.3))
    insts = max(images.values(), key=len)
    rgb = load_rgb(insts[0].rgb_path)
    boxes = Detections(
        np.stack([i.box for i in insts]).astype(np.float32), np.ones(len(insts), np.float32)
    )
    plain = PoseEstimator(soft_refine=SoftRefineConfig(enabled=False))(
        rgb, insts[0].camera_matrix, boxes
    )
    soft = PoseEstimator(soft_refine=SoftRefineConfig())(rgb, insts[0].camera_matrix, boxes)
    np.testing.assert_array_equal(plain.masks.stack(), soft.masks.stack())
    np.testing.assert_array_equal(plain.codes, soft.codes)
    assert (plain.ok == soft.ok).all() and (plain.n_inliers == soft.n_inliers).all()
    moved = [
        distance_error(a, b)
        for a, b, ok in zip(soft.cam_from_obj, plain.cam_from_obj, soft.ok, strict=True)
        if ok
    ]
    assert max(moved) > 1e-4  # it did refine
    assert max(moved) < 0.1  # and from the RANSAC pose, not from nowhere


def test_the_two_threaded_halves_give_the_serial_result(small_dataset: Path) -> None:
    images = by_image(read_instances(small_dataset / "test", min_visib=0.3))
    insts = max(images.values(), key=len)
    rgb = load_rgb(insts[0].rgb_path)
    xyxy = np.stack([i.box for i in insts]).astype(np.float32)
    xyxy = np.concatenate([xyxy, xyxy + 2.0])  # at least 8 RoIs: the split is taken
    assert len(xyxy) >= 8
    boxes = Detections(xyxy, np.ones(len(xyxy), np.float32))
    serial = PoseEstimator(decode_threads=1)(rgb, insts[0].camera_matrix, boxes)
    threaded = PoseEstimator(decode_threads=2)(rgb, insts[0].camera_matrix, boxes)
    np.testing.assert_allclose(serial.cam_from_obj, threaded.cam_from_obj, atol=1e-6)
    assert (serial.ok == threaded.ok).all()
