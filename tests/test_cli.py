"""Bad input to the CLI: one clear line, exit status 2, nothing already written lost."""

from pathlib import Path

import pytest
from conftest import generate_cli

from jenga_stream.cli import main


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--images", "0"], "--images must be at least 1"),
        (["--images", "4", "--shard", "2/2"], "--shard must be i/N"),
        (["--images", "4", "--workers", "0"], "--workers must be at least 1"),
        (["--images", "4", "--object-size-mm", "240", "115", "5"], "sides must exceed 10 mm"),
    ],
)
def test_bad_arguments_name_the_problem(tmp_path: Path, capsys, args, message) -> None:
    code = main(["generate", "--out", str(tmp_path), "--split", "test", *args])
    assert code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "test").exists()


def test_unparsable_shard_is_an_argparse_error(tmp_path: Path, capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(
            ["generate", "--out", str(tmp_path), "--split", "test", "--images", "2", "--shard", "x"]
        )
    assert exc.value.code == 2
    assert "expected i/N" in capsys.readouterr().err


def test_other_settings_into_an_existing_split_are_refused(tmp_path: Path, capsys) -> None:
    generate_cli(tmp_path, images=2, views=2, seed=1)
    before = sorted(p.name for p in (tmp_path / "test" / "000000" / "rgb").iterdir())
    code = main(
        [
            "generate",
            "--out",
            str(tmp_path),
            "--split",
            "test",
            "--images",
            "2",
            "--seed",
            "2",
            "--views-per-scene",
            "2",
            "--no-progress",
        ]
    )
    assert code == 2
    assert "different settings (seed differ)" in capsys.readouterr().err
    assert sorted(p.name for p in (tmp_path / "test" / "000000" / "rgb").iterdir()) == before


def test_rerun_resumes_by_skipping_complete_scenes(tmp_path: Path, capsys) -> None:
    generate_cli(tmp_path, images=4, views=2, seed=1)
    info = tmp_path / "test" / "000001" / "scene_gt_info.json"
    info.unlink()  # scene 1 "interrupted"
    capsys.readouterr()
    generate_cli(tmp_path, images=4, views=2, seed=1)
    assert "1 complete scenes skipped" in capsys.readouterr().out
    assert info.is_file()


def test_preview_of_missing_split(tmp_path: Path, capsys) -> None:
    assert (
        main(
            ["preview", "--data", str(tmp_path), "--split", "val", "--out", str(tmp_path / "p.png")]
        )
        == 2
    )
    assert "generate it first" in capsys.readouterr().err


def test_mesh_object_through_the_cli(tmp_path: Path) -> None:
    import trimesh

    trimesh.creation.box(extents=(200.0, 100.0, 60.0)).export(tmp_path / "block.ply")
    out = generate_cli(
        tmp_path / "d", "--object-mesh", str(tmp_path / "block.ply"), images=2, views=2
    )
    text = (out / "models" / "models_info.json").read_text()
    assert '"size_x": 200.0' in text


@pytest.mark.parametrize(
    ("flags", "soft", "area"),
    [([], True, False), (["--no-soft-refine", "--depth-correction"], False, True)],
)
def test_pose_refinement_flags_reach_the_pose_stage(flags, soft, area) -> None:
    from jenga_stream.cli import build_parser
    from jenga_stream.cli.evaluation import _pose_estimator
    from jenga_stream.runtime.choice import choose

    args = build_parser().parse_args(["predict", "--data", "d", "--out", "p.csv", *flags])
    est = _pose_estimator(None, args, choose())
    assert est.soft_refine.enabled is soft and est.area_depth.enabled is area
