"""What ``jenga-stream sweep`` writes: sweep.csv, sweep.md, sweep.png and best.json."""

from __future__ import annotations

import csv
import json
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

from jenga_stream.evaluation.scores import MethodScores
from jenga_stream.evaluation.sweep import (
    MIN_COVERAGE,
    POSE_RULES,
    best,
    coverage_lower_bound,
    label,
)
from jenga_stream.selection.select import SelectionConfig


def write_sweep(
    out_dir: Path,
    results: list[tuple[SelectionConfig, MethodScores]],
    verdict: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """sweep.csv, sweep.md (sorted by mAP), sweep.png, best.json (with ``verdict``, the
    choice against the current default from :func:`versus_default`, when given)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = sorted(results, key=lambda r: -r[1].map)
    with (out_dir / "sweep.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["config", "ap_adds", "ap_mssd", "map", "coverage", "recall", "top1_success"])
        for c, s in rows:
            w.writerow(
                [
                    label(c),
                    *(
                        f"{v:.4f}"
                        for v in (s.ap_adds, s.ap_mssd, s.map, s.coverage, s.recall, s.top1_success)
                    ),
                ]
            )
    lines = [
        "| configuration (top-1) | AP_ADD-S | AP_MSSD | mAP | coverage | top-1 success |",
        "|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {label(c)} | {s.ap_adds:.3f} | {s.ap_mssd:.3f} | {s.map:.3f} | {s.coverage:.3f} | "
        f"{s.top1_success:.3f} |"
        for c, s in rows
    ]
    (out_dir / "sweep.md").write_text("\n".join(lines) + "\n")
    cfg, sc = best(results)
    _plot(out_dir / "sweep.png", results, cfg)
    chosen = {
        "config": asdict(cfg),
        "label": label(cfg),
        "map": sc.map,
        "coverage": sc.coverage,
        "coverage_lower_bound": coverage_lower_bound(sc),
        "rule": "best mAP among configurations whose coverage has a 95% Wilson lower bound "
        f">= {MIN_COVERAGE}",
        **({"versus_default": verdict} if verdict is not None else {}),
    }
    (out_dir / "best.json").write_text(json.dumps(chosen, indent=1) + "\n")
    return chosen


def _plot(
    path: Path, results: list[tuple[SelectionConfig, MethodScores]], chosen: SelectionConfig
) -> None:
    """Left: mAP against eps_vis per composition, at the chosen pose rules
    (:data:`POSE_RULES`) and the grid's ranking; then mAP and coverage against each pose
    rule for the chosen configuration's other settings."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, *rule_axes) = plt.subplots(1, 4, figsize=(18, 5), width_ratios=(2, 1, 1, 1))
    grid_ranking = SelectionConfig()  # the ranking every composition of the grid has
    series: dict[str, list[tuple[float, float]]] = {}
    here = [
        (c, s)
        for c, s in results
        if all(getattr(c, f) == getattr(chosen, f) for f, _ in POSE_RULES)
        and (c.tier_m, c.tier_key, c.isolation_m)
        == (grid_ranking.tier_m, grid_ranking.tier_key, grid_ranking.isolation_m)
    ]
    for c, s in here:
        if "vision" not in c.steps:
            continue
        words = label(c).split(" ")
        key = " ".join(
            [
                words[0],
                *(w for w in words[2:] if not w.startswith(("inliers", "contradicted", "unex"))),
            ]
        )
        series.setdefault(key.strip(), []).append((c.eps_vis, s.map))
    for key, pts in sorted(series.items()):
        pts.sort()
        ax.plot([p[0] for p in pts], [p[1] for p in pts], marker="o", label=key)
    for c, s in here:
        if "vision" not in c.steps:
            ax.axhline(s.map, ls=":", lw=1, color="grey")
    ax.set_xlabel("eps_vis (visibility threshold)")
    ax.set_ylabel("mAP (top-1)")
    ax.set_title(
        f"inliers >= {chosen.min_inliers}, contradicted <= {chosen.max_contradicted:g}, "
        f"unexplained <= {chosen.max_unexplained:g} (dotted: no vision filter)",
        fontsize=9,
    )
    ax.legend(fontsize=6, loc="lower left")
    ax.grid(alpha=0.3)
    for axis, (field, xlabel) in zip(rule_axes, POSE_RULES, strict=True):
        line = sorted(
            (getattr(c, field), s.map, s.coverage)
            for c, s in results
            if replace(c, **{field: getattr(chosen, field)}) == chosen
        )
        axis.plot([p[0] for p in line], [p[1] for p in line], marker="o", label="mAP")
        axis.plot([p[0] for p in line], [p[2] for p in line], marker="s", label="coverage")
        axis.set_xlabel(xlabel)
        axis.legend(fontsize=7)
        axis.grid(alpha=0.3)
    rule_axes[0].set_title(label(chosen), fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
