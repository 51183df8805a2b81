"""Amodal silhouettes at estimated poses vs pyrender, and the visibility ratio."""

import numpy as np
import pyrender
import pytest

import jenga_stream.render  # noqa: F401  (selects EGL before pyrender touches GL)
from jenga_stream.geometry import CV_FROM_GL, look_at, make_transform, rot_z
from jenga_stream.selection.silhouette import amodal_counts, visibility_ratios

K = np.array([[615.0, 0, 320.0], [0, 615.0, 240.0], [0, 0, 1]])
W, H = 640, 480


def pyrender_count(model, cam_from_obj: np.ndarray) -> tuple[int, int]:
    """(pixels in the 640x480 image, pixels on the 3x canvas around it) from pyrender."""
    scene = pyrender.Scene()
    node = scene.add(pyrender.Mesh.from_trimesh(model.mesh), pose=cam_from_obj)
    # the canvas: 3W x 3H, the image in its middle (principal point shifted by W, H)
    cam = pyrender.IntrinsicsCamera(615.0, 615.0, 320.5 + W, 240.5 + H, znear=0.05, zfar=10)
    scene.add(cam, pose=CV_FROM_GL)
    r = pyrender.OffscreenRenderer(3 * W, 3 * H)
    try:
        seg, _ = r.render(
            scene, flags=pyrender.RenderFlags.SEG, seg_node_map={node: [255, 255, 255]}
        )
    finally:
        r.delete()
    mask = seg[..., 0] > 0
    return int(mask[H : 2 * H, W : 2 * W].sum()), int(mask.sum())


@pytest.mark.parametrize("u_offset", [0.0, 0.25, 0.45])
def test_amodal_count_matches_pyrender_including_outside_the_image(brick, u_offset) -> None:
    # brick moved towards the right border: a growing part lies outside the image
    world_from_cam = look_at([0.5, -0.6, 0.7], [0.02, 0.01, 0.0], roll=0.3)
    cam_from_obj = np.linalg.inv(world_from_cam) @ make_transform(rot_z(0.4), [0, 0, 0])
    cam_from_obj[0, 3] += u_offset * cam_from_obj[2, 3] * W / 615.0
    inside, canvas = pyrender_count(brick, cam_from_obj)
    count = amodal_counts(brick, cam_from_obj[None], K, W, H)[0]
    assert canvas > 5000
    assert abs(count - canvas) <= 0.003 * canvas
    if u_offset > 0.4:  # a good part is outside: the amodal count must see it
        assert inside < 0.8 * canvas
        assert visibility_ratios(np.array([inside]), np.array([count]))[0] == pytest.approx(
            inside / canvas, abs=0.01
        )


def test_pose_behind_the_camera_has_no_silhouette(brick) -> None:
    behind = make_transform(np.eye(3), [0.0, 0.0, -0.5])
    nan_pose = np.full((4, 4), np.nan)
    counts = amodal_counts(brick, np.stack([behind, nan_pose]), K, W, H)
    assert np.isnan(counts).all()
    assert np.isnan(visibility_ratios(np.array([100.0, 100.0]), counts)).all()


def test_visibility_ratio_is_a_clipped_fraction() -> None:
    r = visibility_ratios(np.array([50.0, 120.0, 0.0, 5.0]), np.array([100.0, 100.0, 80.0, 0.0]))
    assert r[:3].tolist() == [0.5, 1.0, 0.0]
    assert np.isnan(r[3])


def contradicted(model, poses, masks, k, *, windows=None, **kwargs) -> np.ndarray:
    """Whole-image masks, or their crops in ``windows``, as the pose stage stores them."""
    from jenga_stream.pose.masks import RoiMasks
    from jenga_stream.selection.silhouette import mask_disagreement

    roi_masks = RoiMasks.from_full(masks, windows)
    return mask_disagreement(model, poses, roi_masks, k, **kwargs)[0]


def _silhouette(model, pose: np.ndarray) -> np.ndarray:
    from jenga_stream.render.raster import silhouette

    return silhouette(model.vertices, None, pose, K, W, H, convex=True).in_image(W, H)


def test_a_pose_in_front_of_a_brick_that_is_seen_is_contradicted(brick) -> None:
    """Two bricks side by side at 1 m, the right one partly hidden by a third, nearer
    brick; the masks are exact modal masks. Then a wrong pose of the near brick, moved
    onto the left brick (still near): its silhouette covers the left brick's visible
    mask, which it would hide. Only it is contradicted, by exactly that overlap."""
    left = make_transform(np.eye(3), [-0.16, 0.0, 1.0])
    right = make_transform(np.eye(3), [0.16, 0.0, 1.0])
    near = make_transform(np.eye(3), [0.22, 0.05, 0.8])
    sil = [_silhouette(brick, p) for p in (left, right, near)]
    masks = np.stack([sil[0], sil[1] & ~sil[2], sil[2]])
    poses = np.stack([left, right, near])
    counts = contradicted(brick, poses, masks, K)
    assert counts.tolist() == [0, 0, 0]
    wrong = make_transform(np.eye(3), [-0.10, 0.02, 0.8])  # in front of the left brick
    poses_w = np.stack([left, right, wrong])
    counts_w = contradicted(brick, poses_w, masks, K)
    overlap = int((_silhouette(brick, wrong) & masks[0]).sum())
    assert overlap > 1000
    assert counts_w.tolist() == [0, 0, overlap]
    # masks kept as crops of tight windows give the same counts as whole-image masks
    boxes = []
    for m in masks:
        ys, xs = np.nonzero(m)
        boxes.append((int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1))
    windowed = contradicted(brick, poses_w, masks, K, windows=boxes)
    assert windowed.tolist() == counts_w.tolist()
    # the margin: a brick 0.2 m farther no longer counts when 0.25 m is asked for
    assert contradicted(brick, poses_w, masks, K, margin_m=0.25).tolist() == [0, 0, 0]
    # unused poses are NaN and lend no mask
    used = contradicted(brick, poses_w, masks, K, use=np.array([False, True, True]))
    assert np.isnan(used[0]) and used[2] == 0


def test_contradiction_counts_only_the_part_in_the_image(brick) -> None:
    """A pose cut by the left border (its rows start off the image): only the visible
    pixels that lie on the farther mask count, whatever lies left of the image."""
    far = make_transform(rot_z(0.3), [-0.45, 0.0, 1.2])
    wrong = make_transform(rot_z(0.3), [-0.40, 0.03, 0.9])
    far_sil, wrong_sil = _silhouette(brick, far), _silhouette(brick, wrong)
    assert not wrong_sil[:, -1].any() and wrong_sil[:, 0].any()  # cut by the left border
    masks = np.stack([far_sil, np.zeros_like(far_sil)])
    counts = contradicted(brick, np.stack([far, wrong]), masks, K)
    expected = int((wrong_sil & far_sil).sum())
    assert expected > 500
    assert counts.tolist() == [0, expected]


def test_the_part_of_a_mask_outside_the_silhouette_is_unexplained(brick) -> None:
    """A pose shifted sideways off its exact mask: the mask pixels its silhouette no
    longer covers are unexplained (the true pose explains all of them)."""
    from jenga_stream.pose.masks import RoiMasks
    from jenga_stream.selection.silhouette import mask_disagreement

    true = make_transform(rot_z(0.2), [0.05, 0.0, 1.0])
    mask = _silhouette(brick, true)[None]
    shifted = make_transform(rot_z(0.2), [0.09, 0.0, 1.0])
    off = int((mask[0] & ~_silhouette(brick, shifted)).sum())
    for pose, expected in ((true, 0), (shifted, off)):
        _, unexplained = mask_disagreement(brick, pose[None], RoiMasks.from_full(mask), K)
        assert unexplained.tolist() == [expected]
    assert expected > 0.2 * mask.sum()
