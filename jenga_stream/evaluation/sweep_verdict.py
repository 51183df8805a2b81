"""Should a sweep's choice replace the default selection? A paired comparison on one split."""

from __future__ import annotations

from functools import partial
from pathlib import Path
from typing import Any

from jenga_stream.dataset.reader import iter_split
from jenga_stream.evaluation.errors import load_error_model
from jenga_stream.evaluation.predictions import read_predictions
from jenga_stream.evaluation.run import Evaluation
from jenga_stream.evaluation.scores import paired_map_difference
from jenga_stream.evaluation.strategies import ours
from jenga_stream.evaluation.sweep import label
from jenga_stream.selection.select import SelectionConfig


def versus_default(
    data: Path,
    split: str,
    predictions: Path,
    challenger: SelectionConfig,
    incumbent: SelectionConfig | None = None,
    *,
    bootstrap: int = 2000,
) -> dict[str, Any]:
    """Should the sweep's choice replace the default? Only when the paired 95% interval of
    mAP(challenger) - mAP(incumbent) on this split excludes 0 (a +0.004 "best" on val with
    an interval of -0.018 to +0.025 scored 0.02 lower on two fresh splits; docs/benchmark.md)."""
    incumbent = incumbent or SelectionConfig()
    model = load_error_model(data / "models")
    pred = read_predictions(predictions)
    ev = Evaluation(
        model,
        strategies={
            "challenger": partial(ours, k=1, cfg=challenger),
            "incumbent": partial(ours, k=1, cfg=incumbent),
        },
        oracle_pose={},
    )
    for truth in iter_split(data / split):
        ev.update(truth, pred.get(truth.key))
    diff, lo, hi = paired_map_difference(
        ev.accumulators["challenger"], ev.accumulators["incumbent"], bootstrap=bootstrap
    )
    scores = ev.compute(bootstrap=0)
    return {
        "incumbent": label(incumbent),
        "incumbent_map": scores["incumbent"].map,
        "challenger_map": scores["challenger"].map,
        "difference": diff,
        "ci95": [lo, hi],
        "replace_default": lo > 0.0 and challenger != incumbent,
        "rule": "replace the default only when the paired 95% interval (scenes resampled "
        "together) of the mAP difference excludes 0",
    }
