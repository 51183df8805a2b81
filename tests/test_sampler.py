"""Scene sampling: determinism, seed ranges, stack geometry, the saved description."""

from dataclasses import replace

import numpy as np
import pytest

from jenga_stream.geometry import invert, transform_points
from jenga_stream.imu import up_in_camera
from jenga_stream.scene import as_matrix, spec_from_json, spec_to_json
from jenga_stream.synth.config import GeneratorConfig, ImuConfig
from jenga_stream.synth.sampler import sample_scene

CFG = GeneratorConfig()


def test_same_seed_same_scene_and_json_round_trip(brick) -> None:
    a = sample_scene(brick, CFG, seed=3, split="train", scene_index=7)
    b = sample_scene(brick, CFG, seed=3, split="train", scene_index=7)
    assert spec_to_json(a) == spec_to_json(b)
    assert spec_from_json(spec_to_json(a)) == a


def test_splits_and_indices_draw_different_scenes(brick) -> None:
    base = spec_to_json(sample_scene(brick, CFG, seed=3, split="train", scene_index=0))
    assert spec_to_json(sample_scene(brick, CFG, seed=3, split="test", scene_index=0)) != base
    assert spec_to_json(sample_scene(brick, CFG, seed=3, split="train", scene_index=1)) != base
    with pytest.raises(ValueError, match="unknown split"):
        sample_scene(brick, CFG, seed=3, split="dev", scene_index=0)


def _footprint(t: np.ndarray, size: np.ndarray) -> np.ndarray:
    half = size[:2] / 2
    pts = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]]) * [*half, 0]
    return transform_points(t, pts)[:, :2]


def _overlap_2d(a: np.ndarray, b: np.ndarray) -> bool:
    """Separating-axis test for two convex quads; True when they overlap by more than 0.1 mm."""
    for poly in (a, b):
        for i in range(4):
            edge = poly[(i + 1) % 4] - poly[i]
            axis = np.array([-edge[1], edge[0]]) / np.linalg.norm(edge)
            pa, pb = a @ axis, b @ axis
            if pa.max() <= pb.min() + 1e-4 or pb.max() <= pa.min() + 1e-4:
                return False
    return True


@pytest.mark.parametrize("index", range(12))
def test_stacks_are_physical_and_sized(brick, index: int) -> None:
    spec = sample_scene(brick, CFG, seed=0, split="val", scene_index=index, n_views=2)
    assert CFG.stack.bricks_range[0] <= len(spec.bricks) <= CFG.stack.bricks_range[1]
    poses = [as_matrix(b.world_from_obj) for b in spec.bricks]
    for t in poses:
        assert np.allclose(t[:3, 2], [0, 0, 1])  # lying flat, world-aligned up axis
        lowest = transform_points(t, brick.vertices)[:, 2].min()
        assert lowest >= -1e-9  # on or above the floor
    grid = [(b, t) for b, t in zip(spec.bricks, poses, strict=True) if b.role == "grid"]
    for i, (bi, ti) in enumerate(grid):
        for bj, tj in grid[i + 1 :]:
            if bi.stack == bj.stack and bi.layer == bj.layer:
                assert not _overlap_2d(_footprint(ti, brick.extents), _footprint(tj, brick.extents))
    # every camera sees the stack centre region in front of it
    for view in spec.views:
        cam_from_world = invert(as_matrix(view.world_from_cam))
        depth = transform_points(cam_from_world, np.stack([t[:3, 3] for t in poses]))[:, 2]
        assert depth.min() > CFG.camera.min_depth_m


def test_noise_free_imu_is_exactly_world_up(brick) -> None:
    quiet = replace(
        CFG,
        imu=ImuConfig(
            acc_noise_std=0, acc_bias_std=0, acc_scale_std=0, gyro_noise_std=0, gyro_bias_std=0
        ),
    )
    spec = sample_scene(brick, quiet, seed=1, split="test", scene_index=0, n_views=4)
    for view in spec.views:
        up = up_in_camera(view.imu.acc, as_matrix(spec.cam_from_imu))
        expected = invert(as_matrix(view.world_from_cam))[:3, :3] @ [0, 0, 1.0]
        assert np.allclose(up, expected, atol=1e-12)
        assert np.isclose(np.linalg.norm(view.imu.acc), quiet.imu.gravity)
        assert view.imu.gyro == (0.0, 0.0, 0.0)


def test_irregular_stacks_appear(brick) -> None:
    roles, layers, stacks = set(), [], []
    for k in range(30):
        spec = sample_scene(brick, CFG, seed=0, split="train", scene_index=k, n_views=1)
        roles |= {b.role for b in spec.bricks}
        layers.append(max(b.layer for b in spec.bricks) + 1)
        stacks.append(len({b.stack for b in spec.bricks}))
    assert "across" in roles
    assert max(stacks) >= 2 and min(stacks) == 1
    assert len(set(layers)) >= 3
