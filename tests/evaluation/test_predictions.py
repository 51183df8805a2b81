from pathlib import Path

import numpy as np
import pytest

from jenga_stream.evaluation.predictions import (
    BOP_COLUMNS,
    Candidates,
    read_predictions,
    write_predictions,
)


def test_round_trip_with_extra_columns(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    c = Candidates(
        np.stack([np.eye(3)] * 3),
        rng.normal(size=(3, 3)),
        np.array([0.9, 0.5, 0.7]),
        {"visib_ratio": np.array([1.0, 0.5, 0.2]), "height_mm": np.array([10.0, -3.0, 7.5])},
    )
    path = tmp_path / "p.csv"
    assert write_predictions(path, [((0, 4), c, 0.25)], columns=("visib_ratio", "height_mm")) == 3
    header = path.read_text().splitlines()[0]
    assert header == ",".join((*BOP_COLUMNS, "visib_ratio", "height_mm"))
    # BOP results convention: t in mm, space separated
    first = path.read_text().splitlines()[1].split(",")
    assert np.allclose([float(v) for v in first[5].split()], c.translations[0] * 1000)
    p = read_predictions(path)
    back = p.get((0, 4))
    assert np.allclose(back.translations, c.translations) and np.allclose(
        back.rotations, c.rotations
    )
    assert np.allclose(back.attrs["height_mm"], c.attrs["height_mm"])
    assert p.times[(0, 4)] == 0.25
    assert len(p.get((9, 9))) == 0


def test_bop_columns_only(tmp_path: Path) -> None:
    path = tmp_path / "bop.csv"
    path.write_text(
        "scene_id,im_id,obj_id,score,R,t,time\n1,2,1,0.8,1 0 0 0 1 0 0 0 1,10 20 1000,0.1\n"
    )
    p = read_predictions(path)
    assert p.columns == ()
    assert np.allclose(p.get((1, 2)).translations, [[0.01, 0.02, 1.0]])


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("scene,im\n", "header must start with"),
        (
            "scene_id,im_id,obj_id,score,R,t,time\n1,2,1,0.8,1 0 0,0 0 1,0.1\n",
            ":2: R must be 9 finite numbers",
        ),
        ("scene_id,im_id,obj_id,score,R,t,time\n1,2,1,high,1 0 0 0 1 0 0 0 1,0 0 1,0.1\n", ":2:"),
        (
            "scene_id,im_id,obj_id,score,R,t,time\n1,2,1,0.8,1 0 0 0 1 0 0 0 1,0 0 nan,0.1\n",
            "t must be 3 finite",
        ),
        ("scene_id,im_id,obj_id,score,R,t,time\n1,2,1\n", "3 fields, the header has 7"),
    ],
)
def test_bad_files_name_the_line_and_problem(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ValueError, match=message):
        read_predictions(path)
