"""Pose errors against values derived by hand (each derivation in a comment)."""

import numpy as np
import pytest
from helpers import DIAMETER, corner_model, dense_model

from jenga_stream.evaluation import errors
from jenga_stream.geometry import axis_angle

I3 = np.eye(3)[None]
T0 = np.array([[0.0, 0.0, 1.0]])
K = np.array([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]])


def all_errors(model, r_e, t_e, r_g=I3, t_g=T0):
    return (
        errors.add(model, r_e, t_e, r_g, t_g)[0, 0],
        errors.adds(model, r_e, t_e, r_g, t_g)[0, 0],
        errors.mssd(model, r_e, t_e, r_g, t_g)[0, 0],
        errors.mspd(model, K, r_e, t_e, r_g, t_g)[0, 0],
    )


def test_identity_every_error_zero() -> None:
    for model in (corner_model(), dense_model()):
        assert np.allclose(all_errors(model, I3, T0), 0.0, atol=1e-12)


def test_half_turn_about_x_is_symmetric_but_not_for_add() -> None:
    # Rx(pi) maps a corner (x, y, z) to (x, -y, -z): each corner moves 2 sqrt(y^2 + z^2)
    # = 2 sqrt(57.5^2 + 35.5^2) mm = 135.15 mm, so ADD = 135.15 mm; the corner set and
    # the vertices are closed under Rx(pi), so ADD-S = 0 and MSSD = 0 (and MSPD = 0).
    model = corner_model()
    rx = axis_angle([1, 0, 0], np.pi)[None]
    e_add, e_adds, e_mssd, e_mspd = all_errors(model, rx, T0)
    assert e_add == pytest.approx(2 * np.hypot(0.0575, 0.0355), abs=1e-12)
    assert e_add == pytest.approx(0.13515, abs=1e-5)
    assert e_adds == pytest.approx(0.0, abs=1e-12)
    assert e_mssd == pytest.approx(0.0, abs=1e-12)
    assert e_mspd == pytest.approx(0.0, abs=1e-9)
    # the dense sampling is closed under the symmetries too: ADD-S exactly 0 there as well
    dense = dense_model()
    assert errors.adds(dense, rx, T0, I3, T0)[0, 0] == pytest.approx(0.0, abs=1e-12)
    assert errors.add(dense, rx, T0, I3, T0)[0, 0] > 0.05


def test_pure_5mm_shift() -> None:
    # every corner moves 5 mm; the nearest other corner is >= 71 mm away, so ADD = ADD-S =
    # MSSD = 5 mm (other symmetries move corners much further)
    e_add, e_adds, e_mssd, _ = all_errors(corner_model(), I3, T0 + [0, 0, 0.005])
    assert (e_add, e_adds, e_mssd) == pytest.approx((0.005, 0.005, 0.005), abs=1e-12)


def test_mspd_of_a_known_shift() -> None:
    # a 5 mm shift along x at 1 m: a vertex at depth z moves fx * 0.005 / z pixels; the
    # nearest corners are at z = 1 - 0.0355 m, so MSPD = 600 * 0.005 / 0.9645 = 3.1104 px
    _, _, _, e_mspd = all_errors(corner_model(), I3, T0 + [0.005, 0, 0])
    assert e_mspd == pytest.approx(600 * 0.005 / (1 - 0.0355), abs=1e-9)
    assert e_mspd == pytest.approx(3.1104, abs=1e-4)


def test_matrices_are_pairwise_and_adds_cap_is_exact_below_it() -> None:
    rng = np.random.default_rng(1)
    model = dense_model()
    r = np.stack([axis_angle(rng.normal(size=3), rng.uniform(0, 3)) for _ in range(5)])
    t = rng.normal(0, 0.2, (5, 3)) + [0, 0, 1]
    full = np.array(
        [
            [
                errors.adds(model, r[i : i + 1], t[i : i + 1], r[j : j + 1], t[j : j + 1])[0, 0]
                for j in range(4)
            ]
            for i in range(5)
        ]
    )
    assert np.allclose(errors.adds(model, r, t, r[:4], t[:4]), full)
    cap = 0.5 * DIAMETER
    capped = errors.adds(model, r, t, r[:4], t[:4], cap=cap)
    assert np.allclose(capped, np.minimum(full, cap))
    mssd = errors.mssd(model, r, t, r[:4], t[:4])
    for i in range(5):
        for j in range(4):
            assert mssd[i, j] == pytest.approx(
                errors.mssd(model, r[i : i + 1], t[i : i + 1], r[j : j + 1], t[j : j + 1])[0, 0]
            )
    assert np.all(np.diag(mssd[:4]) < 1e-12)
    # ADD-S <= MSSD (nearest point <= the symmetric counterpart <= the surface maximum) and
    # ADD-S <= ADD (nearest point <= the same point)
    assert np.all(full <= mssd + 1e-9)
    assert np.all(full <= errors.add(model, r, t, r[:4], t[:4]) + 1e-9)


def test_errors_of_corners_loaded_from_a_bop_models_dir(tmp_path, brick) -> None:
    from jenga_stream.dataset.bop import write_models

    write_models(tmp_path, brick)
    model = errors.load_error_model(tmp_path / "models", n_points=1000)
    assert model.diameter == pytest.approx(brick.diameter)
    assert len(model.symmetries) == 4 and 990 <= len(model.points) <= 1000
    assert np.allclose(model.points.mean(axis=0), 0.0, atol=1e-12)  # closed under the half-turns
    assert errors.mssd(model, axis_angle([0, 1, 0], np.pi)[None], T0, I3, T0)[0, 0] < 1e-9
