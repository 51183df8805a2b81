"""The paper's graspability rule on hand-built stacks (SPEC section 5)."""

import numpy as np
import pytest

from jenga_stream.geometry import make_transform, rot_z
from jenga_stream.graspability import DIRECTIONS, graspability, rule

L, W, H = 0.240, 0.115, 0.071
CORNERS = np.array(
    [[x, y, z] for x in (-L / 2, L / 2) for y in (-W / 2, W / 2) for z in (-H / 2, H / 2)]
)


def pose(x: float, y: float, z: float, yaw: float = 0.0) -> np.ndarray:
    return make_transform(rot_z(yaw), [x, y, z])


def layer_3x3(k: int, gap: float = 0.004) -> list[np.ndarray]:
    z = H / 2 + k * H
    return [pose(i * (L + gap), j * (W + gap), z) for i in (-1, 0, 1) for j in (-1, 0, 1)]


def test_single_3x3_layer_only_the_four_corners() -> None:
    g = graspability(np.stack(layer_3x3(0)), CORNERS)
    # index = 3 * (i + 1) + (j + 1): corners are 0, 2, 6, 8
    assert np.flatnonzero(g.graspable).tolist() == [0, 2, 6, 8]
    # the edge-middle bricks miss exactly 3 directions (one side, up, down) -> rule (ii)/(iii) fails
    assert g.n_missing.tolist() == [4, 3, 4, 3, 2, 3, 4, 3, 4]


def test_two_full_layers_nothing_graspable_below() -> None:
    g = graspability(np.stack(layer_3x3(0) + layer_3x3(1)), CORNERS)
    assert not g.graspable[:9].any()
    # top corners miss exactly 3 (+z and one of each horizontal axis): graspable by the 3-rule
    assert np.flatnonzero(g.graspable[9:]).tolist() == [0, 2, 6, 8]
    assert (g.n_missing[9:][[0, 2, 6, 8]] == 3).all()


def test_alternating_layer_on_top_is_the_neighbour_above() -> None:
    lower = [pose(0.0, (j - 1) * (W + 0.004), H / 2) for j in range(3)]  # 3 along y
    upper = [
        pose((i - 1) * (W + 0.004), 0.0, 1.5 * H, np.pi / 2) for i in range(3)
    ]  # turned 90 deg
    g = graspability(np.stack(lower + upper), CORNERS)
    assert not g.missing[:3, DIRECTIONS.index("+z")].any()
    # the middle one misses only +-x and the floor; the ends also miss their y side: 4 ->
    # graspable by the paper's rule although covered (a quirk of the rule, kept)
    assert g.graspable[:3].tolist() == [True, False, True]


def test_lone_brick_is_graspable() -> None:
    g = graspability(pose(0.3, 0.2, H / 2)[None], CORNERS)
    assert g.graspable.tolist() == [True]
    assert g.missing.all()


def test_tower_of_two_lone_bricks_both_graspable_quirk() -> None:
    g = graspability(np.stack([pose(0, 0, H / 2), pose(0, 0, 1.5 * H)]), CORNERS)
    assert g.graspable.tolist() == [True, True]
    # the quirk: the lower brick has a brick on top yet misses 5 of 6 directions
    assert g.n_missing.tolist() == [5, 5]
    assert not g.missing[0, DIRECTIONS.index("+z")]


@pytest.mark.parametrize(
    ("missing", "expected"),
    [
        ("+x +y +z", True),  # up free, one x side, one y side
        ("-x -y +z", True),
        ("+x -x +z", False),  # no y side free
        ("+y -y +z", False),  # no x side free
        ("+x +y -z", False),  # something on top
        ("+x -x +y", False),  # 3 missing but +z occupied
        ("+x -x +y -y", True),  # 4 missing: graspable whatever they are
        ("+x +y", False),
    ],
)
def test_exactly_three_missing_rule_both_ways(missing: str, expected: bool) -> None:
    row = np.array([[d in missing.split() for d in DIRECTIONS]])
    assert rule(row).tolist() == [expected]


def test_touching_diagonal_neighbours_do_not_count() -> None:
    # two bricks side by side along y with zero gap: shifting along +x must not find the other
    g = graspability(np.stack([pose(0, 0, H / 2), pose(0, W, H / 2)]), CORNERS)
    assert g.missing[0, DIRECTIONS.index("+x")] and not g.missing[0, DIRECTIONS.index("+y")]


def test_brick_lying_across_is_a_neighbour_of_the_bricks_below() -> None:
    row = [pose(0.0, (j - 1) * (W + 0.004), H / 2) for j in range(3)]
    across = pose(0.0, 0.0, 1.5 * H, np.deg2rad(40))
    g = graspability(np.stack([*row, across]), CORNERS)
    assert not g.missing[:3, DIRECTIONS.index("+z")].any()
    assert g.graspable[3]
