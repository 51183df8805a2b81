"""Should a sweep's choice replace the default selection? A paired comparison on one split."""

from __future__ import annotations

from functools import partial
from pathlib import Path
from typing import Any

from jenga_stream.evaluation.run import replay_split
from jenga_stream.evaluation.scores import paired_map_difference
from jenga_stream.evaluation.strategies import ours
from jenga_stream.evaluation.sweep import MIN_COVERAGE, coverage_lower_bound, label
from jenga_stream.selection.select import SelectionConfig

RULE = (
    "coverage first: a configuration covers enough images when the 95% Wilson lower bound "
    f"of its coverage is at least {MIN_COVERAGE}. Against an incumbent that does, replace it "
    "only when the paired 95% interval (scenes resampled together) of the mAP difference "
    "excludes 0 and the challenger covers enough too; against one that does not, a "
    "challenger that does replaces it unless that interval lies wholly below 0"
)


def replaces(
    difference_ci: tuple[float, float], incumbent_covers: bool, challenger_covers: bool
) -> bool:
    """:data:`RULE` on the paired interval of mAP(challenger) - mAP(incumbent)."""
    lo, hi = difference_ci
    if incumbent_covers and not challenger_covers:
        return False
    if challenger_covers and not incumbent_covers:
        return hi >= 0.0  # coverage gained, at no measurable cost in mAP
    return lo > 0.0


def versus_default(
    data: Path,
    split: str,
    predictions: Path,
    challenger: SelectionConfig,
    incumbent: SelectionConfig | None = None,
    *,
    bootstrap: int = 2000,
) -> dict[str, Any]:
    """Should the sweep's choice replace the default? By :data:`RULE`: a better mAP only
    when the paired 95% interval of mAP(challenger) - mAP(incumbent) on this split
    excludes 0 (a +0.004 "best" on val with an interval of -0.018 to +0.025 scored 0.02
    lower on two fresh splits; docs/benchmark.md); an incumbent that covers too few images
    gives way to one that covers enough at no measurable cost in mAP."""
    incumbent = incumbent or SelectionConfig()
    strategies = {
        "challenger": partial(ours, k=1, cfg=challenger),
        "incumbent": partial(ours, k=1, cfg=incumbent),
    }
    ev = replay_split(data, split, predictions, strategies)
    diff, lo, hi = paired_map_difference(
        ev.accumulators["challenger"], ev.accumulators["incumbent"], bootstrap=bootstrap
    )
    scores = ev.compute(bootstrap=0)
    covers = {k: coverage_lower_bound(scores[k]) >= MIN_COVERAGE for k in scores}
    return {
        "incumbent": label(incumbent),
        "incumbent_map": scores["incumbent"].map,
        "challenger_map": scores["challenger"].map,
        "incumbent_coverage": scores["incumbent"].coverage,
        "challenger_coverage": scores["challenger"].coverage,
        "incumbent_covers": covers["incumbent"],
        "challenger_covers": covers["challenger"],
        "difference": diff,
        "ci95": [lo, hi],
        "replace_default": challenger != incumbent
        and replaces((lo, hi), covers["incumbent"], covers["challenger"]),
        "rule": RULE,
    }
