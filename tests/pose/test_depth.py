"""The mask-area depth correction: it restores the true distance along the ray, counts
other masks as occluders, and stays out of what it cannot judge."""

import numpy as np

from jenga_stream.geometry import axis_angle, make_transform
from jenga_stream.pose.depth import AreaDepthConfig, depth_scales, free_pixels
from jenga_stream.pose.masks import RoiMasks
from jenga_stream.render.raster import silhouette

K = np.array([[615.0, 0, 320], [0, 615.0, 240], [0, 0, 1]])
W, H = 640, 480
FULL = AreaDepthConfig(mask_to_silhouette=1.0, weight=1.0, min_free=0.0, max_step=float("inf"))


def posed(t: tuple[float, float, float]) -> np.ndarray:
    return make_transform(axis_angle([1.0, 0.4, 0.2], 0.7), np.array(t))


def mask_at(brick, pose: np.ndarray) -> np.ndarray:
    return silhouette(brick.vertices, None, pose, K, W, H, convex=True).in_image(W, H)


def test_a_too_far_pose_is_brought_back_to_the_mask_s_distance(brick) -> None:
    truth = posed((0.05, -0.03, 1.6))
    masks = mask_at(brick, truth)[None]
    for wrong in (1.04, 0.97):
        pose = truth.copy()
        pose[:3, 3] *= wrong
        s = depth_scales(brick, pose[None], np.array([True]), RoiMasks.from_full(masks), K, FULL)
        assert abs(wrong * s[0] - 1.0) < 0.004  # 4% / 3% off -> under 0.4%
        half = depth_scales(
            brick,
            pose[None],
            np.array([True]),
            RoiMasks.from_full(masks),
            K,
            AreaDepthConfig(1.0, weight=0.5),
        )
        # half the log correction: the error about halves
        assert abs(np.log(wrong * half[0])) < 0.6 * abs(np.log(wrong))


def test_another_mask_is_an_occluder_not_a_shrunken_brick(brick) -> None:
    truth = posed((0.0, 0.0, 1.5))
    own = mask_at(brick, truth)
    cols = np.flatnonzero(own.any(axis=0))
    cut = cols[0] + (cols[-1] - cols[0]) // 3  # the left third is hidden by another brick
    other = np.zeros_like(own)
    other[:, : cut + 1] = own[:, : cut + 1]
    visible = own & ~other
    masks = np.stack([visible, other])
    pose = truth.copy()
    pose[:3, 3] *= 1.03
    poses = np.stack([pose, np.eye(4)])
    ok = np.array([True, False])
    s = depth_scales(brick, poses, ok, RoiMasks.from_full(masks), K, FULL)
    assert abs(1.03 * s[0] - 1.0) < 0.006
    assert s[1] == 1.0  # a failed pose is left alone
    # without the other mask the hidden third reads as distance: the brick would be pushed away
    alone = depth_scales(brick, pose[None], ok[:1], RoiMasks.from_full(visible[None]), K, FULL)
    assert 1.03 * alone[0] > 1.1
    # the default gate declines a brick with a third of its silhouette hidden
    gated = depth_scales(brick, poses, ok, RoiMasks.from_full(masks), K, AreaDepthConfig())
    assert gated[0] == 1.0


def test_the_image_border_is_not_seen_and_the_switch_turns_it_off(brick) -> None:
    truth = posed((0.0, 0.0, 1.5))
    # most of the brick leaves the image on the left: too little of it is in view to judge
    edge = truth.copy()
    edge[0, 3] = -0.75
    masks = mask_at(brick, edge)[None]
    assert masks.sum() > 0
    assert (
        depth_scales(
            brick, edge[None], np.array([True]), RoiMasks.from_full(masks), K, AreaDepthConfig()
        )[0]
        == 1.0
    )
    pose = truth.copy()
    pose[:3, 3] *= 1.05
    off = AreaDepthConfig(enabled=False)
    masks = mask_at(brick, truth)[None]
    assert (
        depth_scales(brick, pose[None], np.array([True]), RoiMasks.from_full(masks), K, off)[0]
        == 1.0
    )


def test_the_row_count_of_free_pixels_equals_the_mask_count(brick) -> None:
    rng = np.random.default_rng(3)
    for x in (-0.6, 0.0, 0.55):  # cut by the left border, inside, cut by the right border
        pose = posed((x, 0.1, 1.4))
        sil = silhouette(brick.vertices, None, pose, K, W, H, convex=True)
        own = sil.in_image(W, H) & (rng.random((H, W)) < 0.7)
        count = own.astype(np.uint8) + (rng.random((H, W)) < 0.3)
        free, total = free_pixels(
            brick, pose[None], np.array([True]), RoiMasks.from_full(own[None]), count, K
        )
        assert total[0] == sil.count
        assert free[0] == int((sil.in_image(W, H) & ~(count > own)).sum())
        assert 0 < free[0] < total[0]
    # a batch of poses, one behind the camera and one not asked for, gives the same counts
    poses = np.stack([posed((x, 0.1, 1.4)) for x in (-0.6, 0.0, 0.55)] + [posed((0, 0, -1.0))])
    own = np.stack(
        [
            silhouette(brick.vertices, None, p, K, W, H, convex=True).in_image(W, H)
            for p in poses[:3]
        ]
        + [np.zeros((H, W), bool)]
    )
    count = own.sum(axis=0, dtype=np.uint8)
    use = np.array([True, False, True, True])
    free, total = free_pixels(brick, poses, use, RoiMasks.from_full(own), count, K)
    for i in (0, 2):
        one = free_pixels(
            brick, poses[i : i + 1], use[i : i + 1], RoiMasks.from_full(own[i : i + 1]), count, K
        )
        assert (free[i], total[i]) == (one[0][0], one[1][0])
    assert free[1] == total[1] == free[3] == total[3] == 0


def test_a_large_disagreement_is_skipped_or_clipped(brick) -> None:
    truth = posed((0.05, -0.03, 1.6))
    masks = mask_at(brick, truth)[None]
    pose = truth.copy()
    pose[:3, 3] *= 1.10  # 10% too far: log step -0.095, beyond the 0.05 limit
    ok = np.array([True])
    skip = AreaDepthConfig(1.0, weight=1.0, min_free=0.0, max_step=0.05, beyond="skip")
    clip = AreaDepthConfig(1.0, weight=1.0, min_free=0.0, max_step=0.05, beyond="clip")
    free = AreaDepthConfig(1.0, weight=1.0, min_free=0.0, max_step=float("inf"))
    assert depth_scales(brick, pose[None], ok, RoiMasks.from_full(masks), K, skip)[0] == 1.0
    assert np.isclose(
        depth_scales(brick, pose[None], ok, RoiMasks.from_full(masks), K, clip)[0], np.exp(-0.05)
    )
    assert (
        abs(1.10 * depth_scales(brick, pose[None], ok, RoiMasks.from_full(masks), K, free)[0] - 1.0)
        < 0.005
    )
