"""generate --config / --preset: overrides of the generator's config tree, refused with the
key named when wrong, recorded with the split, reproducible bit for bit."""

import hashlib
import json
from pathlib import Path

import pytest
from conftest import generate_cli

from jenga_stream.cli import main
from jenga_stream.synth.config import GeneratorConfig
from jenga_stream.synth.overrides import ConfigError, apply_overrides, load_overrides
from jenga_stream.synth.presets import PRESETS


def test_any_field_of_the_tree_is_overridden_and_the_rest_kept() -> None:
    cfg = apply_overrides(
        GeneratorConfig(),
        {
            "camera": {"distance_range_m": [1.2, 2.5], "fx": 600, "views_per_scene": 4},
            "imu": {"acc_noise_std": 0.05},
            "scene": {"ambient_range": [0.05, 0.2], "n_lights_range": [1, 1]},
            "stack": {"layouts": ["units"], "layout_weights": [1], "units_range": [2, 2]},
        },
    )
    assert cfg.camera.distance_range_m == (1.2, 2.5) and cfg.camera.fx == 600.0
    assert isinstance(cfg.camera.fx, float) and cfg.camera.views_per_scene == 4
    assert cfg.imu.acc_noise_std == 0.05 and cfg.scene.ambient_range == (0.05, 0.2)
    assert cfg.stack.layouts == ("units",) and cfg.stack.units_range == (2, 2)
    default = GeneratorConfig()
    assert cfg.camera.elevation_range_deg == default.camera.elevation_range_deg
    assert cfg.imu.gyro_noise_std == default.imu.gyro_noise_std


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"camera": {"distanse_range_m": [1, 2]}}, "unknown config key 'camera.distanse_range_m'"),
        ({"lighting": {}}, "unknown config key 'lighting'"),
        ({"camera": {"distance_range_m": [2.0, 1.0]}}, "camera.distance_range_m: the low end"),
        ({"camera": {"distance_range_m": [1.0]}}, "camera.distance_range_m: expected 2 values"),
        ({"camera": {"views_per_scene": 2.5}}, "camera.views_per_scene: expected a whole number"),
        ({"camera": {"fx": "wide"}}, "camera.fx: expected a number"),
        ({"stack": {"p_partial_top": 1.5}}, "stack.p_partial_top: a probability"),
        ({"stack": {"layouts": ["pyramid"], "layout_weights": [1]}}, "unknown layout 'pyramid'"),
        ({"stack": {"layouts": ["units"]}}, "stack.layout_weights: one non-negative weight"),
        ({"camera": {"cx": 700.0}}, "camera.cx, camera.cy: the principal point"),
        ({"imu": {"acc_noise_std": -0.1}}, "imu.acc_noise_std: must not be negative"),
        ({"camera": 3}, "camera: expected a mapping"),
    ],
)
def test_a_bad_key_or_value_is_refused_with_its_name(overrides: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace("[", r"\[")):
        apply_overrides(GeneratorConfig(), overrides)


def test_files_are_yaml_or_json_and_a_bad_one_names_itself(tmp_path: Path) -> None:
    (tmp_path / "cell.yaml").write_text("camera:\n  elevation_range_deg: [20, 60]\n")
    (tmp_path / "cell.json").write_text(json.dumps({"camera": {"elevation_range_deg": [20, 60]}}))
    assert load_overrides(tmp_path / "cell.yaml") == load_overrides(tmp_path / "cell.json")
    (tmp_path / "bad.yaml").write_text("camera: [unclosed\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml: not readable as yaml"):
        load_overrides(tmp_path / "bad.yaml")
    (tmp_path / "list.json").write_text("[1, 2]")
    with pytest.raises(ConfigError, match="the top level must be a mapping"):
        load_overrides(tmp_path / "list.json")
    (tmp_path / "cell.txt").write_text("camera: {}")
    with pytest.raises(ConfigError, match=r"a config file is \.yaml, \.yml or \.json"):
        load_overrides(tmp_path / "cell.txt")


def test_every_preset_is_a_valid_tree() -> None:
    for overrides in PRESETS.values():
        assert isinstance(apply_overrides(GeneratorConfig(), overrides), GeneratorConfig)
    assert apply_overrides(GeneratorConfig(), PRESETS["default"]) == GeneratorConfig()


def test_the_cli_refuses_a_bad_key_naming_the_file_and_the_key(tmp_path: Path, capsys) -> None:
    cfg = tmp_path / "cell.yaml"
    cfg.write_text("scene:\n  ambeint_range: [0.1, 0.2]\n")
    code = main(
        [
            "generate",
            "--out",
            str(tmp_path / "d"),
            "--split",
            "test",
            "--images",
            "2",
            "--config",
            str(cfg),
            "--no-progress",
        ]
    )
    err = capsys.readouterr().err
    assert code == 2 and "cell.yaml" in err and "'scene.ambeint_range'" in err
    assert not (tmp_path / "d").exists()  # nothing written for a refused config
    assert (
        main(
            [
                "generate",
                "--out",
                str(tmp_path / "d"),
                "--split",
                "test",
                "--images",
                "2",
                "--preset",
                "hard",
                "--no-progress",
            ]
        )
        == 2
    )
    assert "unknown preset 'hard'" in capsys.readouterr().err


def _digest(split: Path) -> str:
    """Every file of the split, byte for byte (the config record included)."""
    h = hashlib.sha256()
    for path in sorted(p for p in split.rglob("*") if p.is_file()):
        h.update(str(path.relative_to(split)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def test_an_overridden_split_is_recorded_and_reproduces_bit_for_bit(tmp_path: Path) -> None:
    cfg = tmp_path / "cell.yaml"
    cfg.write_text(
        "camera:\n  elevation_range_deg: [25, 45]\n  width: 320\n  height: 240\n"
        "  cx: 160\n  cy: 120\n  fx: 300\n  fy: 300\n"
        "stack:\n  layouts: [units]\n  layout_weights: [1]\n  layers_range: [2, 3]\n"
        "sensor:\n  noise_std_range: [2, 5]\n  motion_blur_px_range: [0, 4]\n"
        "  jpeg_quality_range: [50, 90]\n"
    )
    a = generate_cli(tmp_path / "a", "--config", str(cfg), images=2, views=2, seed=3)
    b = generate_cli(tmp_path / "b", "--config", str(cfg), images=2, views=2, seed=3)
    record = json.loads((a / "test" / "generation_config.json").read_text())
    assert record["preset"] == "default"
    assert record["overrides"]["camera"]["elevation_range_deg"] == [25, 45]
    assert record["overrides"]["camera"]["views_per_scene"] == 2  # --views-per-scene too
    assert record["config"]["camera"]["width"] == 320
    assert record["config"]["stack"]["layouts"] == ["units"]
    assert record["config"]["sensor"]["noise_std_range"] == [2, 5]
    assert _digest(a / "test") == _digest(b / "test")
    spec = json.loads(next((a / "test").glob("*/scene_spec.json")).read_text())
    assert spec["intrinsics"]["width"] == 320
    # the same command into the same split resumes; another config there is refused
    assert generate_cli(tmp_path / "a", "--config", str(cfg), images=2, views=2, seed=3)
    with pytest.raises(AssertionError):
        generate_cli(tmp_path / "a", images=2, views=2, seed=3)


def test_the_worked_examples_in_the_docs_are_valid_trees() -> None:
    import re

    import yaml

    doc = (Path(__file__).resolve().parents[1] / "docs" / "dataset.md").read_text()
    blocks = re.findall(r"```yaml\n(.*?)```", doc, flags=re.S)
    assert len(blocks) >= 3
    for block in blocks:
        apply_overrides(GeneratorConfig(), yaml.safe_load(block))
