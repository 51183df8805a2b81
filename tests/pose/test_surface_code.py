"""The surface code is the same on every machine, and the shipped weights carry theirs."""

import numpy as np
import pytest
import torch

from jenga_stream.pose import encoding
from jenga_stream.pose.encoding import SurfaceCode, pack_orientation, unpack_orientation
from jenga_stream.pose.infer import WEIGHTS
from jenga_stream.pose.train import carried_orientation

# sha256 of the canonical leaf means (1 nm) at the shipped settings; a change here means
# every machine now builds another code and a network trained with it reads it wrongly
CANONICAL_SHIPPED_SETTINGS = "63987cec0438ce71"


@pytest.fixture(scope="module")
def small(brick) -> SurfaceCode:
    return SurfaceCode.build(brick.sample_surface(2 * 2**8, seed=3), 8)


def test_canonical_code_at_the_shipped_settings_is_pinned(shipped_settings_code) -> None:
    assert shipped_settings_code.checksum() == CANONICAL_SHIPPED_SETTINGS
    assert not shipped_settings_code.orientation.any()


def test_the_shipped_weights_carry_the_code_they_were_trained_with(shipped_settings_code) -> None:
    blob = torch.load(WEIGHTS, map_location="cpu", weights_only=True)
    flips = carried_orientation(blob, 17)
    assert flips is not None and 0 < flips.sum() < len(flips)
    code = shipped_settings_code.oriented(flips)
    shipped = blob["code_centres"].double().numpy()
    assert np.abs(code.centres - shipped).max() < 1e-6
    assert code.checksum() == blob["meta"]["code"]["checksum"]


def test_the_axis_sign_lapack_returns_does_not_change_the_code(brick, small, monkeypatch) -> None:
    svd = np.linalg.svd

    def flipped(a, full_matrices=True):  # another BLAS: the same axes, the other sign
        u, s, vt = svd(a, full_matrices=full_matrices)
        return -u, s, -vt

    monkeypatch.setattr(encoding.np.linalg, "svd", flipped)
    again = SurfaceCode.build(small.samples, 8)
    assert np.array_equal(again.sample_codes, small.sample_codes)


def test_equal_scores_at_the_median_go_by_index() -> None:
    pts = np.zeros((6, 3))
    pts[:, 0] = [0.0, 1.0, 1.0, 1.0, 1.0, 2.0]  # four ties around the median
    half = encoding.balanced_split(pts)
    assert half.tolist() == [False, False, False, True, True, True]


def test_an_orientation_relabels_the_same_groups(small) -> None:
    rng = np.random.default_rng(0)
    flips = rng.random(2**8 - 1) < 0.5
    code = small.oriented(flips)
    built = SurfaceCode.build(small.samples, 8, flips)
    assert np.array_equal(code.sample_codes, built.sample_codes)
    assert code.checksum() != small.checksum()
    # same groups: the sorted leaf means agree, the labels do not
    assert np.allclose(np.sort(code.centres, axis=0), np.sort(small.centres, axis=0))
    assert not np.array_equal(code.centres, small.centres)
    # and the orientation is recovered from the leaf means alone
    assert np.array_equal(small.orientation_matching(code.centres), flips)
    back = unpack_orientation(pack_orientation(flips), 8)
    assert np.array_equal(back, flips)


def test_other_groups_are_refused(brick, small) -> None:
    other = SurfaceCode.build(brick.sample_surface(2 * 2**8, seed=4), 8)
    with pytest.raises(ValueError, match="groups differ"):
        small.orientation_matching(other.centres)
    with pytest.raises(ValueError, match="orientation flags"):
        SurfaceCode.build(small.samples, 8, np.zeros(3, bool))
