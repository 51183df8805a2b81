"""RoiMasks: masks kept as crops of their windows read back as the full-image masks."""

import numpy as np
import pytest

from jenga_stream.pose.masks import RoiMasks

W, H = 64, 48


def random_masks(seed: int) -> tuple[np.ndarray, list[tuple[int, int, int, int]]]:
    """Masks that are True only inside their windows, some windows cut by the border."""
    rng = np.random.default_rng(seed)
    stack = np.zeros((5, H, W), bool)
    windows = []
    for i in range(5):
        x0, y0 = int(rng.integers(-10, W - 5)), int(rng.integers(-10, H - 5))
        win = (x0, y0, x0 + int(rng.integers(3, 30)), y0 + int(rng.integers(3, 30)))
        windows.append(win)
        xa, ya, xb, yb = max(win[0], 0), max(win[1], 0), min(win[2], W), min(win[3], H)
        stack[i, ya:yb, xa:xb] = rng.random((yb - ya, xb - xa)) < 0.6
    return stack, windows


def test_crops_read_back_as_the_full_masks_and_windows_are_clipped() -> None:
    stack, windows = random_masks(0)
    masks = RoiMasks.from_full(stack, windows)
    assert masks.shape == stack.shape and len(masks) == 5
    np.testing.assert_array_equal(masks.stack(), stack)
    for i in range(5):
        np.testing.assert_array_equal(masks.full(i), stack[i])
        xa, ya, xb, yb = masks.windows[i]
        assert xa >= 0 and ya >= 0 and xb <= W and yb <= H
    np.testing.assert_array_equal(masks.areas(), stack.sum(axis=(1, 2)))


def test_any_window_reads_as_the_slice_of_the_full_mask() -> None:
    stack, windows = random_masks(1)
    masks = RoiMasks.from_full(stack, windows)
    rng = np.random.default_rng(2)
    for _ in range(200):
        i = int(rng.integers(5))
        x0, y0 = int(rng.integers(0, W)), int(rng.integers(0, H))
        win = (x0, y0, int(rng.integers(x0, W + 1)), int(rng.integers(y0, H + 1)))
        np.testing.assert_array_equal(
            masks.in_window(i, win), stack[i, win[1] : win[3], win[0] : win[2]]
        )


def test_what_lies_outside_a_window_is_dropped_and_bad_crops_are_refused() -> None:
    stack = np.ones((1, H, W), bool)
    masks = RoiMasks.from_full(stack, [(10, 5, 20, 15)])
    assert masks.areas().tolist() == [100.0]
    outside = RoiMasks.from_full(stack, [(W + 5, 0, W + 9, 4)])  # wholly off the image
    assert outside.crops[0].shape == (0, 0) and not outside.full(0).any()
    with pytest.raises(ValueError, match="mask 0 has a bool crop of"):
        RoiMasks((W, H), ((0, 0, 4, 4),), (np.zeros((3, 4), bool),))
    with pytest.raises(ValueError, match="1 windows, 0 crops"):
        RoiMasks((W, H), ((0, 0, 4, 4),), ())
