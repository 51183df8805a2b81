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
default config is the one this chose on the val split. Whether a choice should replace
the default: :mod:`.sweep_verdict`; the files it writes: :mod:`.sweep_report`.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import replace
from functools import partial
from itertools import product
from pathlib import Path

from jenga_stream.dataset.reader import ImageTruth, iter_split
from jenga_stream.evaluation.errors import load_error_model
from jenga_stream.evaluation.predictions import Predictions, read_predictions
from jenga_stream.evaluation.run import Evaluation
from jenga_stream.evaluation.scores import MethodScores
from jenga_stream.evaluation.strategies import Strategy, ours
from jenga_stream.selection.select import TIER_KEYS, SelectionConfig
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


#: the visibility fallbacks the third stage tries (each kept only below the config's eps)
FALLBACKS: tuple[tuple[float, ...], ...] = ((0.8,), (0.8, 0.7), (0.8, 0.7, 0.6, 0.5))


def fallback_grid(configs: list[SelectionConfig]) -> list[SelectionConfig]:
    """Each configuration with the vision step given each fallback ladder below its eps."""
    out: list[SelectionConfig] = []
    for c in configs:
        if "vision" not in c.steps:
            continue
        ladders = {tuple(e for e in f if e < c.eps_vis) for f in FALLBACKS}
        out += [
            replace(c, eps_vis_fallback=f) for f in sorted(ladders) if f and f != c.eps_vis_fallback
        ]
    return out


#: the top tier's depths (metres) the fourth stage tries, each with every key of
#: TIER_KEYS, beside the height ranking: a third to two thirds of a layer (71 mm)
TIERS = (0.02, 0.035, 0.05)


def tier_grid(
    configs: list[SelectionConfig], keys: Iterable[str] = TIER_KEYS
) -> list[SelectionConfig]:
    """Each configuration with each top tier (depth, and key of ``keys``) and with the
    height ranking (``tier_m`` 0), each but its own: a ranking only, so each one's
    coverage is its configuration's."""
    out: list[SelectionConfig] = []
    for c in configs:
        if c.tier_m > 0.0:
            out.append(replace(c, tier_m=0.0))
        out += [
            replace(c, tier_m=m, tier_key=key)
            for m, key in product(TIERS, tuple(keys))
            if (m, key) != (c.tier_m, c.tier_key)
        ]
    return out


#: the isolation gaps (metres; SelectionConfig.isolation_m) the last stage tries
ISOLATIONS = (0.02, 0.03, 0.05, 0.08)
#: how many of the best configurations the isolation stage takes
ISOLATION_TOP = 5


def isolation_grid(configs: list[SelectionConfig]) -> list[SelectionConfig]:
    """Each configuration with each isolation gap of ``ISOLATIONS`` and without the rule
    (``isolation_m`` 0), each but its own. Like the ranking, the rule takes no frame's
    pick away: an isolated pose is still picked when nothing else survives."""
    return [
        replace(c, isolation_m=m) for c in configs for m in (0.0, *ISOLATIONS) if m != c.isolation_m
    ]


def tier_keys(pred: Predictions) -> tuple[str, ...]:
    """The keys of TIER_KEYS that a predictions file can replay (``inliers`` needs its
    ``n_inliers`` column)."""
    return tuple(k for k in TIER_KEYS if k != "inliers" or "n_inliers" in pred.columns)


def label(cfg: SelectionConfig) -> str:
    parts = ["+".join(cfg.steps)]
    if "vision" in cfg.steps:
        parts.append(f"eps={cfg.eps_vis:g}")
        if cfg.eps_vis_fallback:
            parts.append("then " + ",".join(f"{e:g}" for e in cfg.eps_vis_fallback))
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
    if cfg.tier_m > 0.0:
        parts.append(f"top {cfg.tier_m * 1000:g}mm by {cfg.tier_key}")
    if cfg.isolation_m > 0.0:
        parts.append(f"isolated>{cfg.isolation_m * 1000:g}mm last")
    if cfg.duplicate_overlap != SelectionConfig.duplicate_overlap:
        d = cfg.duplicate_overlap
        parts.append(f"duplicates>{d:g} thin" if d > 0.0 else "duplicates kept")
    if (cfg.layer_window, cfg.layer_min_visibility) != (
        SelectionConfig.layer_window,
        SelectionConfig.layer_min_visibility,
    ):
        w, v = cfg.layer_window, cfg.layer_min_visibility
        parts.append(f"layer {w:g} thin of vis>={v:g}" if w > 0.0 else "heights as estimated")
    if cfg.flat_tilt_deg != SelectionConfig.flat_tilt_deg:
        f = cfg.flat_tilt_deg
        parts.append(f"flat under {f:g} deg" if f > 0.0 else "tilts as estimated")
    return " ".join(parts)


#: the first stage's best feasible configurations that the second stage refines
REFINE_TOP = 30


def sweep(
    data: Path,
    split: str,
    predictions: Path,
    configs: list[SelectionConfig] | None = None,
    *,
    ranking_of: SelectionConfig | None = None,
    progress: bool = False,
) -> list[tuple[SelectionConfig, MethodScores]]:
    """``configs`` given: exactly those. ``ranking_of`` given: that configuration ranked
    by height and with each top tier (:func:`tier_grid`), then the best of those with
    each isolation gap (:func:`isolation_grid`). Otherwise five stages (the full cross
    product would be over 100x the first stage): :func:`grid`; the ``REFINE_TOP`` best
    configurations with a coverage lower bound >= ``MIN_COVERAGE`` crossed with the
    pose-mask checks (:func:`pose_rule_grid`); the ``REFINE_TOP`` best by mAP of both
    with each visibility fallback (:func:`fallback_grid`); the ``REFINE_TOP`` best
    feasible of all three with each top tier (:func:`tier_grid`); the ``ISOLATION_TOP``
    best feasible of all four with each isolation gap. Every stage's rows are
    returned. ``progress``: a bar per stage on stderr (the paper preset's val
    split takes over an hour on 2 cores)."""
    model = load_error_model(data / "models")
    pred = read_predictions(predictions)
    truths = list(iter_split(data / split))

    def run(
        cfgs: list[SelectionConfig], stage: str = "sweep"
    ) -> list[tuple[SelectionConfig, MethodScores]]:
        strategies: dict[str, Strategy] = {
            str(i): partial(ours, k=1, cfg=c) for i, c in enumerate(cfgs)
        }
        ev = Evaluation(model, strategies=strategies, oracle_pose={})
        for truth in _progress(truths, progress, f"{stage}: {len(cfgs)} configurations"):
            ev.update(truth, pred.get(truth.key))
        scores = ev.compute(bootstrap=0)
        if ev.unavailable:
            raise ValueError(f"the predictions cannot replay the selection: {ev.unavailable}")
        return [(c, scores[str(i)]) for i, c in enumerate(cfgs)]

    keys = tier_keys(pred)
    if configs is not None:
        return run(configs)

    def leaders(
        rows: list[tuple[SelectionConfig, MethodScores]], top: int = REFINE_TOP
    ) -> list[SelectionConfig]:
        feasible = [r for r in rows if coverage_lower_bound(r[1]) >= MIN_COVERAGE] or rows
        return [c for c, _ in sorted(feasible, key=lambda r: -r[1].map)[:top]]

    if ranking_of is not None:
        by_height = replace(ranking_of, tier_m=0.0)
        ranked = run([by_height, *tier_grid([by_height], keys)], "ranking")
        return ranked + run(isolation_grid(leaders(ranked, 1)), "isolation")

    first = run(grid(), "stage 1/5")
    second = run(pose_rule_grid(leaders(first)), "stage 2/5")
    # fallbacks on the best by mAP regardless of coverage: they only add picks to frames
    # that had none, so they can lift a precise configuration over the line
    best_map = sorted(first + second, key=lambda r: -r[1].map)[:REFINE_TOP]
    third = run(fallback_grid([c for c, _ in best_map]), "stage 3/5")
    # the ranking last: it moves no frame's coverage, only which survivor comes first
    rows = first + second + third
    rows += run(tier_grid(leaders(rows), keys), "stage 4/5")
    return rows + run(isolation_grid(leaders(rows, ISOLATION_TOP)), "stage 5/5")


def _progress(items: list[ImageTruth], on: bool, desc: str) -> Iterable[ImageTruth]:
    if not on:
        return items
    from tqdm import tqdm

    return tqdm(items, desc=desc, unit="img", leave=True)


MIN_COVERAGE = 0.95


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
