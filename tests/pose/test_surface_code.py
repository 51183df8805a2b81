"""The surface code is the same on every machine, and the shipped weights carry theirs."""

import numpy as np
import pytest
import torch

from jenga_stream.pose import encoding
from jenga_stream.pose.encoding import SurfaceCode, pack_orientation, unpack_orientation
from jenga_stream.pose.infer import WEIGHTS
from jenga_stream.pose.train import build_code, carried_code, carried_orientation

# sha256 of the canonical leaf means (1 nm) at the shipped settings; a change here means
# every machine now builds another code and a network trained with it reads it wrongly
CANONICAL_SHIPPED_SETTINGS = "3598c63a653359c2"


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


def test_ulps_between_two_equally_large_axis_components_do_not_change_the_split(
    monkeypatch,
) -> None:
    # a group along a face diagonal: its axis has two components of one magnitude but for
    # the last bits, and which is larger depends on the BLAS kernel (AVX2 against AVX-512
    # OpenBLAS): the sign rule must not hang on them
    t = np.linspace(-1.0, 1.0, 9)
    pts = np.stack([t, -t, 0.01 * np.cos(7 * t)], axis=1)
    svd = np.linalg.svd

    def nudged(later_larger: bool):
        def svd_(a, full_matrices=True):
            u, s, vt = svd(a, full_matrices=full_matrices)
            ax = vt[..., 0, :]
            tied = np.abs(ax) >= np.abs(ax).max(axis=-1, keepdims=True) - 1e-9
            step = 1e-15 * (np.arange(3) if later_larger else -np.arange(3))
            vt = vt.copy()
            vt[..., 0, :] = ax * np.where(tied, 1 + step, 1.0)
            return u, s, vt

        return svd_

    def half(later_larger: bool) -> list[bool]:
        with monkeypatch.context() as m:
            m.setattr(encoding.np.linalg, "svd", nudged(later_larger))
            return encoding.balanced_split(pts).tolist()

    # the far side along +x (the first of the two components, made positive)
    assert half(True) == half(False) == [False] * 4 + [True] * 5
    # the check can fail: compared exactly, those ulps pick the sign
    monkeypatch.setattr(encoding, "LEAD_TOL", 0.0)
    assert half(True) != half(False)


def test_a_file_carries_its_code_by_its_centres(brick) -> None:
    # a weights file whose flags were written against another canonical labelling (an
    # older rule) still reads as the code its centres say; other groups are refused
    source = brick.source
    canonical = build_code(source, 8, 2)
    flips = np.random.default_rng(1).random(2**8 - 1) < 0.5
    trained = canonical.oriented(flips)
    stale = np.random.default_rng(2).random(2**8 - 1) < 0.5
    blob = {
        "code_centres": torch.from_numpy(trained.centres.astype(np.float32)),
        "code_orientation": torch.from_numpy(pack_orientation(stale)),
    }
    got = carried_code(blob, source, 8, 2)
    assert np.array_equal(got.sample_codes, trained.sample_codes)
    assert np.array_equal(got.orientation, flips)
    # flags alone are taken as they are
    del blob["code_centres"]
    assert np.array_equal(carried_code(blob, source, 8, 2).orientation, stale)
    other = SurfaceCode.build(brick.sample_surface(2 * 2**8, seed=4), 8)
    blob["code_centres"] = torch.from_numpy(other.centres)
    with pytest.raises(ValueError, match="groups differ"):
        carried_code(blob, source, 8, 2)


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
