"""The pose gate: its rules, the named presets' gates and gate files."""

import json
from pathlib import Path

import numpy as np
import pytest
from helpers import gated_candidates, with_unexplained

from jenga_stream.config_file import ConfigError
from jenga_stream.dataset.generate import CONFIG_FILE
from jenga_stream.evaluation.gates import (
    NAMED,
    SPLIT_RECORD,
    PoseGate,
    load_gate,
    resolve_gate,
)
from jenga_stream.evaluation.strategies import STRATEGIES, indices, strategies_for
from jenga_stream.selection.files import NAMED as SELECTIONS
from jenga_stream.selection.files import load_selection
from jenga_stream.selection.select import SelectionConfig


def test_the_default_gate_is_the_default_selection_s_pose_rules() -> None:
    assert NAMED["default"] == PoseGate.of(SelectionConfig()) == PoseGate(200, 0.2, 0.15)
    # the paper preset's selection applies its own rules; its gate is another thing
    assert PoseGate.of(load_selection("paper")) == PoseGate(100, 1.0, 1.0) != NAMED["paper"]
    assert set(NAMED) <= set(SELECTIONS)  # every gate belongs to a preset
    assert SPLIT_RECORD == CONFIG_FILE


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"min_inliers": -1}, "min_inliers must be >= 0"),
        ({"max_contradicted": 1.5}, r"max_contradicted must be in \[0, 1\]"),
        ({"max_unexplained": -0.1}, r"max_unexplained must be in \[0, 1\]"),
    ],
)
def test_a_bad_gate_is_refused(fields: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        PoseGate(**fields)


def test_gate_files_and_names(tmp_path: Path) -> None:
    f = tmp_path / "g.yaml"
    f.write_text("max_unexplained: 0.05\n")
    assert load_gate(f) == PoseGate(max_unexplained=0.05)  # the rest: the default gate's
    assert load_gate("paper") == NAMED["paper"] != NAMED["default"]
    f.write_text("max_unexplained: 2\n")
    with pytest.raises(ConfigError, match=r"g.yaml: max_unexplained must be in \[0, 1\]"):
        load_gate(f)
    with pytest.raises(ConfigError, match="unknown pose gate 'strict'"):
        load_gate("strict")


def test_a_report_takes_the_gate_of_the_split_s_preset(tmp_path: Path) -> None:
    split = tmp_path / "test"
    split.mkdir()
    assert resolve_gate(None, split) == (NAMED["default"], "default (the split records no preset)")
    (split / SPLIT_RECORD).write_text(json.dumps({"preset": "paper", "seed": 1}))
    assert resolve_gate(None, split) == (NAMED["paper"], "the split's preset 'paper'")
    assert resolve_gate("default", split) == (NAMED["default"], "--pose-gate default")
    (split / SPLIT_RECORD).write_text(json.dumps({"preset": "default"}))
    assert resolve_gate(None, split) == (NAMED["default"], "the split's preset 'default'")
    (split / SPLIT_RECORD).write_text("{not json")
    with pytest.raises(ConfigError, match=r"generation_config\.json: not readable as JSON"):
        resolve_gate(None, split)
    assert resolve_gate("paper", split)[0] == NAMED["paper"]  # the record is not read


def test_a_stricter_gate_keeps_a_misfit_pose_from_the_ablation_rows() -> None:
    c, ctx = gated_candidates(np.full(12, 400))
    c = with_unexplained(c, [5], 0.1)  # within the default gate's 0.15
    for name in ("inertial_only", "vision_only", "confidence_accepted"):
        assert STRATEGIES[name](c, ctx).tolist() == [5], name
    strict = strategies_for(SelectionConfig(), PoseGate(max_unexplained=0.05))
    for name in ("inertial_only", "vision_only", "confidence_accepted"):
        picked = strict[name](c, ctx)
        assert len(picked) == 1 and picked[0] != 5, name
    # the paper's baselines and ours do not go through the gate
    assert strict["confidence"](c, ctx).tolist() == STRATEGIES["confidence"](c, ctx).tolist()
    ours_strict = indices(strict["ours_top1"](c, ctx)).tolist()
    assert ours_strict == indices(STRATEGIES["ours_top1"](c, ctx)).tolist()
