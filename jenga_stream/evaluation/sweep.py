"""Choose the selection's composition and thresholds on a split, by measured mAP.

Every :class:`SelectionConfig` of a grid is replayed over a predictions file
(no network re-run: the file holds poses, visibility ratios, pose confidences
and the gravity estimate) and scored with the evaluation protocol at top-1.
The best by mAP among the configurations whose coverage (images with a pick)
is at least ``MIN_COVERAGE`` with 95% confidence — the Wilson lower bound of the
val coverage, so that a configuration just above the line on 500 val images is
not chosen to fall below it on the test split (ties: coverage, then the simpler
composition) — is reported: a selection that returns nothing for many images
can score a high precision and still be useless to a robot. The project's
default config is the one this chose on the val split.
"""

from __future__ import annotations

import csv
import json
from dataclasses import asdict, replace
from functools import partial
from itertools import product
from pathlib import Path
from typing import Any

from jenga_stream.dataset.reader import iter_split
from jenga_stream.evaluation.errors import load_error_model
from jenga_stream.evaluation.predictions import read_predictions
from jenga_stream.evaluation.run import Evaluation
from jenga_stream.evaluation.scores import MethodScores, paired_map_difference
from jenga_stream.evaluation.strategies import Strategy, ours
from jenga_stream.selection.select import SelectionConfig
from jenga_stream.stats import wilson_lower_bound

COMPOSITIONS: tuple[tuple[str, ...], ...] = (
    ("vision",),
    ("height_topk", "vision"),  # the paper, literally
    ("vision", "top_layer"),
    ("structural",),
    ("vision", "structural"),
    ("vision", "top_layer", "structural"),
    ("confidence", "vision", "structural"),
)


#: PnP inliers a pose needs (of at most 400 sampled correspondences); 0 = any PnP success
MIN_INLIERS = (0, 50, 100, 150, 200)
#: the largest share of a pose's silhouette contradicted, and of its mask unexplained,
#: that it may have; 1 = no such check
MAX_CONTRADICTED = (1.0, 0.3, 0.2)
MAX_UNEXPLAINED = (1.0, 0.15, 0.1, 0.07)
#: the rules that decide which poses are hypotheses at all, with their plot labels
POSE_RULES = (
    ("min_inliers", "PnP inliers a pose needs"),
    ("max_contradicted", "largest contradicted share (1: off)"),
    ("max_unexplained", "largest unexplained share (1: off)"),
)


def grid() -> list[SelectionConfig]:
    """The configurations of the first stage: each composition over the thresholds it
    uses, the pose-mask checks off (the second stage: :func:`pose_rule_grid`)."""
    out: list[SelectionConfig] = []
    for steps in COMPOSITIONS:
        eps = (0.5, 0.6, 0.7, 0.8, 0.9) if "vision" in steps else (0.8,)
        tols = (0.01, 0.02, 0.04) if "structural" in steps else (0.02,)
        support = (True, False) if "structural" in steps else (True,)
        conf = (0.3, 0.5, 0.7) if "confidence" in steps else (0.0,)
        for e, tol, sup, c, inl in product(eps, tols, support, conf, MIN_INLIERS):
            out.append(
                SelectionConfig(
                    steps=steps,
                    eps_vis=e,
                    struct_tol_m=tol,
                    assume_support=sup,
                    min_pose_conf=c,
                    min_inliers=inl,
                    max_contradicted=1.0,
                    max_unexplained=1.0,
                )
            )
    return out


def pose_rule_grid(configs: list[SelectionConfig]) -> list[SelectionConfig]:
    """Each configuration with every setting of the pose-mask checks but its own."""
    return [
        replace(c, max_contradicted=mc, max_unexplained=mu)
        for c in configs
        for mc, mu in product(MAX_CONTRADICTED, MAX_UNEXPLAINED)
        if (mc, mu) != (c.max_contradicted, c.max_unexplained)
    ]


def label(cfg: SelectionConfig) -> str:
    parts = ["+".join(cfg.steps)]
    if "vision" in cfg.steps:
        parts.append(f"eps={cfg.eps_vis:g}")
    if "structural" in cfg.steps:
        parts.append(f"tol={cfg.struct_tol_m * 1000:g}mm")
        parts.append("support" if cfg.assume_support else "no-support")
    if "confidence" in cfg.steps:
        parts.append(f"conf>={cfg.min_pose_conf:g}")
    parts.append(f"inliers>={cfg.min_inliers}")
    if cfg.max_contradicted < 1.0:
        parts.append(f"contradicted<={cfg.max_contradicted:g}")
    if cfg.max_unexplained < 1.0:
        parts.append(f"unexplained<={cfg.max_unexplained:g}")
    return " ".join(parts)


#: the first stage's best feasible configurations that the second stage refines
REFINE_TOP = 30


def sweep(
    data: Path, split: str, predictions: Path, configs: list[SelectionConfig] | None = None
) -> list[tuple[SelectionConfig, MethodScores]]:
    """``configs`` given: exactly those. Otherwise two stages (the full cross product
    would be 12x the first stage, ~2 h on these 2 cores): :func:`grid`, then the
    ``REFINE_TOP`` best configurations with a coverage lower bound >= ``MIN_COVERAGE``
    crossed with the pose-mask checks (:func:`pose_rule_grid`); both stages' rows are
    returned."""
    model = load_error_model(data / "models")
    pred = read_predictions(predictions)
    truths = list(iter_split(data / split))

    def run(cfgs: list[SelectionConfig]) -> list[tuple[SelectionConfig, MethodScores]]:
        strategies: dict[str, Strategy] = {
            str(i): partial(ours, k=1, cfg=c) for i, c in enumerate(cfgs)
        }
        ev = Evaluation(model, strategies=strategies, oracle_pose={})
        for truth in truths:
            ev.update(truth, pred.get(truth.key))
        scores = ev.compute(bootstrap=0)
        if ev.unavailable:
            raise ValueError(f"the predictions cannot replay the selection: {ev.unavailable}")
        return [(c, scores[str(i)]) for i, c in enumerate(cfgs)]

    if configs is not None:
        return run(configs)
    first = run(grid())
    feasible = [r for r in first if coverage_lower_bound(r[1]) >= MIN_COVERAGE] or first
    top = sorted(feasible, key=lambda r: -r[1].map)[:REFINE_TOP]
    return first + run(pose_rule_grid([c for c, _ in top]))


MIN_COVERAGE = 0.95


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
        "rule": "replace the default only when the paired 95% interval (images resampled "
        "together) of the mAP difference excludes 0",
    }


def coverage_lower_bound(s: MethodScores, z: float = 1.96) -> float:
    """Wilson score lower bound of the coverage over ``s.n_images`` (two-sided 95%)."""
    return wilson_lower_bound(s.coverage, s.n_images, z)


def best(
    results: list[tuple[SelectionConfig, MethodScores]], min_coverage: float = MIN_COVERAGE
) -> tuple[SelectionConfig, MethodScores]:
    """The highest mAP (4 decimals) among configurations whose coverage lower bound is at
    least ``min_coverage`` (all of them when none is); ties: coverage, fewer steps."""
    ok = [r for r in results if coverage_lower_bound(r[1]) >= min_coverage] or results
    return max(ok, key=lambda r: (round(r[1].map, 4), r[1].coverage, -len(r[0].steps)))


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
    (:data:`POSE_RULES`); then mAP and coverage against each pose rule for the chosen
    configuration's other settings."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, *rule_axes) = plt.subplots(1, 4, figsize=(18, 5), width_ratios=(2, 1, 1, 1))
    series: dict[str, list[tuple[float, float]]] = {}
    here = [
        (c, s)
        for c, s in results
        if all(getattr(c, f) == getattr(chosen, f) for f, _ in POSE_RULES)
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
