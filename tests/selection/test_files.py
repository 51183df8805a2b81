"""``--selection NAME|FILE``: named selections, YAML / JSON files and a sweep's best.json."""

import json
from dataclasses import asdict
from pathlib import Path

import pytest

from jenga_stream.config_file import ConfigError
from jenga_stream.selection.files import NAMED, load_selection, selection_fields
from jenga_stream.selection.select import SelectionConfig


def test_the_named_selections_load_and_default_is_the_default() -> None:
    assert load_selection("default") == SelectionConfig()
    for name in NAMED:
        cfg = load_selection(name)
        assert isinstance(cfg, SelectionConfig)
        # a named selection states only what differs from the default
        assert all(getattr(cfg, k) != getattr(SelectionConfig(), k) for k in NAMED[name])


def test_a_yaml_file_sets_fields_and_keeps_the_rest(tmp_path: Path) -> None:
    f = tmp_path / "cell.yaml"
    f.write_text("steps: [vision, top_layer]\neps_vis: 0.85\neps_vis_fallback: [0.8, 0.7]\n")
    cfg = load_selection(f)
    assert cfg.steps == ("vision", "top_layer") and cfg.eps_vis == 0.85
    assert cfg.eps_vis_fallback == (0.8, 0.7)
    assert cfg.min_inliers == SelectionConfig().min_inliers


def test_a_sweeps_best_json_is_read_as_written(tmp_path: Path) -> None:
    chosen = SelectionConfig(steps=("vision",), eps_vis=0.7, eps_vis_fallback=(0.6,), k=1)
    f = tmp_path / "best.json"
    f.write_text(json.dumps({"config": asdict(chosen), "label": "x", "map": 0.8}))
    assert load_selection(f) == chosen
    # and what selection_fields writes reads back the same
    g = tmp_path / "fields.json"
    g.write_text(json.dumps(selection_fields(chosen)))
    assert load_selection(g) == chosen


@pytest.mark.parametrize(
    "text, message",
    [
        ("eps_viss: 0.8\n", "unknown config key 'eps_viss'"),
        ("eps_vis: high\n", "eps_vis: expected a number"),
        ("eps_vis: 1.5\n", "eps_vis is a visibility ratio in [0, 1]"),
        ("steps: [vision, magic]\n", "unknown selection step"),
        ("eps_vis_fallback: [0.95]\n", "eps_vis_fallback must descend"),
        ("eps_vis_fallback: 0.8\n", "eps_vis_fallback: expected a list"),
        ("min_inliers: -3\n", "min_inliers must be >= 0"),
        ("- 1\n- 2\n", "the top level must be a mapping"),
    ],
)
def test_bad_files_are_refused_with_the_field_named(tmp_path: Path, text, message) -> None:
    f = tmp_path / "sel.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("]", r"\]")) as e:
        load_selection(f)
    assert str(f) in str(e.value)


def test_an_unknown_name_lists_the_names() -> None:
    with pytest.raises(ConfigError, match=r"unknown selection 'papr'.*default, paper"):
        load_selection("papr")
    with pytest.raises(ConfigError, match="no such config file"):
        load_selection("missing.yaml")
