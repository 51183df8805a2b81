"""The pose gate: its rules, the named presets' gates and gate files."""

from pathlib import Path

import numpy as np
import pytest
from test_strategies import _candidates, _misfit

from jenga_stream.config_file import ConfigError
from jenga_stream.evaluation.gates import NAMED, PoseGate, gate_for, load_gate
from jenga_stream.evaluation.strategies import STRATEGIES, indices, strategies_for
from jenga_stream.selection.files import NAMED as SELECTIONS
from jenga_stream.selection.select import SelectionConfig


def test_the_default_gate_is_the_default_selection_s_pose_rules() -> None:
    cfg = SelectionConfig()
    assert NAMED["default"] == PoseGate(cfg.min_inliers, cfg.max_contradicted, cfg.max_unexplained)
    assert set(NAMED) <= set(SELECTIONS)  # every gate belongs to a preset's selection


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
    assert gate_for("paper") == NAMED["paper"]
    assert gate_for(f) == gate_for("default") == NAMED["default"]  # a file selection
    f.write_text("max_unexplained: 2\n")
    with pytest.raises(ConfigError, match=r"g.yaml: max_unexplained must be in \[0, 1\]"):
        load_gate(f)
    with pytest.raises(ConfigError, match="unknown pose gate 'strict'"):
        load_gate("strict")


def test_a_stricter_gate_keeps_a_misfit_pose_from_the_ablation_rows() -> None:
    c, ctx = _candidates(np.full(12, 400))
    c = _misfit(c, [5], 0.1)  # within the default gate's 0.15
    assert STRATEGIES["inertial_only"](c, ctx).tolist() == [5]
    strict = strategies_for(SelectionConfig(), PoseGate(max_unexplained=0.05))
    for name in ("inertial_only", "vision_only", "confidence_accepted"):
        picked = strict[name](c, ctx)
        assert len(picked) == 1 and picked[0] != 5, name
    # the paper's baselines and ours do not go through the gate
    assert strict["confidence"](c, ctx).tolist() == STRATEGIES["confidence"](c, ctx).tolist()
    ours_strict = indices(strict["ours_top1"](c, ctx)).tolist()
    assert ours_strict == indices(STRATEGIES["ours_top1"](c, ctx)).tolist()
