"""Score every strategy over a split: errors once per image, then each selection.

Per image the ADD-S and MSSD errors of all hypotheses against the graspable GT
set are computed once (clipped at the largest threshold); each strategy then
takes its rows. ``oracle_pose_top1`` runs the "ours" selection on GT poses.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field, replace
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from jenga_stream.dataset.reader import ImageTruth, iter_split
from jenga_stream.evaluation.errors import DEFAULT_POINTS, ErrorModel, load_error_model
from jenga_stream.evaluation.gates import PoseGate, resolve_gate
from jenga_stream.evaluation.matching import (
    THRESHOLDS,
    TOP1_THRESHOLD,
    match_image,
    protocol_errors,
)
from jenga_stream.evaluation.predictions import Candidates, read_predictions
from jenga_stream.evaluation.scores import MethodAccumulator, MethodScores
from jenga_stream.evaluation.strategies import (
    EPS_VIS,
    ORACLE_POSE,
    STRATEGIES,
    Context,
    Index,
    Posed,
    Strategy,
    Unavailable,
    gt_candidates,
    oracle_pose_for,
    strategies_for,
)
from jenga_stream.selection.filters import ObjectBox
from jenga_stream.selection.select import SelectionConfig


@dataclass
class Evaluation:
    """Accumulates matches per method; ``unavailable`` maps a method to why it was skipped."""

    model: ErrorModel
    seed: int = 0
    strategies: dict[str, Strategy] = field(default_factory=lambda: dict(STRATEGIES))
    oracle_pose: dict[str, Strategy] = field(default_factory=lambda: dict(ORACLE_POSE))
    accumulators: dict[str, MethodAccumulator] = field(default_factory=dict)
    unavailable: dict[str, str] = field(default_factory=dict)

    @cached_property
    def box(self) -> ObjectBox:
        return ObjectBox.from_vertices(self.model.vertices)

    def _select(
        self, strategies: dict[str, Strategy], c: Candidates, ctx: Context
    ) -> dict[str, Index | Posed]:
        chosen = {}
        for name, strategy in strategies.items():
            if name in self.unavailable:
                continue
            try:  # each its own draws: a method's picks do not depend on the others run
                chosen[name] = strategy(c, replace(ctx, rng=np.random.default_rng(ctx.seed)))
            except Unavailable as exc:
                self.unavailable[name] = str(exc)
                self.accumulators.pop(name, None)
        return chosen

    def _score(self, chosen: dict[str, Index | Posed], c: Candidates, truth: ImageTruth) -> None:
        """Errors only for the rows some strategy selected (once, at the rows' poses; a
        strategy's own poses apart), then one match per strategy."""
        if not chosen:
            return
        plain = [v for v in chosen.values() if not isinstance(v, Posed)]
        rows = np.unique(np.concatenate([*plain, np.zeros(0, np.int64)]))
        q = np.flatnonzero(truth.graspable)

        def errors(
            rotations: np.ndarray, translations: np.ndarray
        ) -> tuple[np.ndarray, np.ndarray]:
            return protocol_errors(
                self.model, rotations, translations, truth.rotations[q], truth.translations[q]
            )

        e_adds, e_mssd = errors(c.rotations[rows], c.translations[rows])
        for name, v in chosen.items():
            if isinstance(v, Posed):
                ea, em = errors(v.rotations, v.translations)
            else:
                pos = np.searchsorted(rows, v)
                ea, em = e_adds[pos], e_mssd[pos]
            match = match_image(ea, em, self.model.diameter)
            self.accumulators.setdefault(name, MethodAccumulator()).update(match, truth.scene_id)

    def update(self, truth: ImageTruth, candidates: Candidates) -> None:
        seed = (self.seed, truth.scene_id, truth.im_id)
        ctx = Context(truth, np.random.default_rng(seed), self.model.diameter, self.box, seed)
        self._score(self._select(self.strategies, candidates, ctx), candidates, truth)
        if self.oracle_pose:
            gt = gt_candidates(truth)
            self._score(self._select(self.oracle_pose, gt, ctx), gt, truth)

    def compute(self, *, bootstrap: int = 1000) -> dict[str, MethodScores]:
        return {
            n: a.compute(bootstrap=bootstrap, seed=self.seed) for n, a in self.accumulators.items()
        }


def replay_split(
    data: Path, split: str, predictions: Path, strategies: Mapping[str, Strategy]
) -> Evaluation:
    """``strategies`` over a split's predictions file, no oracle-pose rows: the
    accumulators that the paired comparisons (the benches, ``sweep_verdict``) read."""
    ev = Evaluation(load_error_model(data / "models"), strategies=dict(strategies), oracle_pose={})
    pred = read_predictions(predictions)
    for truth in iter_split(data / split):
        ev.update(truth, pred.get(truth.key))
    return ev


def evaluate_images(
    model: ErrorModel,
    images: Iterable[tuple[ImageTruth, Candidates]],
    *,
    seed: int = 0,
    bootstrap: int = 1000,
    selection: SelectionConfig | None = None,
    gate: PoseGate | None = None,
) -> tuple[dict[str, MethodScores], dict[str, str]]:
    """Every method over ``images``; ``selection``: "ours" and its pose rules (default:
    the pipeline's :class:`SelectionConfig`); ``gate``: the poses the ablation rows
    choose from (default: the default gate)."""
    cfg = selection or SelectionConfig()
    ev = Evaluation(
        model, seed=seed, strategies=strategies_for(cfg, gate), oracle_pose=oracle_pose_for(cfg)
    )
    for truth, candidates in images:
        ev.update(truth, candidates)
    return ev.compute(bootstrap=bootstrap), dict(ev.unavailable)


def protocol(
    seed: int,
    n_points: int,
    bootstrap: int,
    selection: SelectionConfig | None = None,
    gate: PoseGate | None = None,
) -> dict[str, Any]:
    """Every choice the numbers depend on, for the report."""
    default = SelectionConfig()
    cfg = selection or default
    gate = gate or PoseGate()
    return {
        "thresholds_x_diameter": [float(t) for t in THRESHOLDS],
        "precision": "micro over the split: sum TP / sum selected; 0 if nothing is selected",
        "matching": "one Hungarian assignment per error type per image on errors clipped at "
        "0.5 diameter; matched pair with error < threshold is TP, every other selection FP",
        "gt_set": "graspable bricks of the image (scene_gt_info 'graspable'), paper's rule",
        "ap": "mean precision over thresholds; map = mean(ap_adds, ap_mssd)",
        "recall": "sum TP / sum |graspable|, mean over thresholds and both errors",
        "coverage": "fraction of images with at least one selected candidate",
        "top1_success": f"first-ranked candidate within {TOP1_THRESHOLD} x diameter MSSD of a "
        "graspable brick; no candidate = failure",
        "adds_points": f"{n_points} surface samples closed under the symmetries (seeded)",
        "mssd": "max over mesh vertices, min over models_info symmetries",
        "eps_vis": EPS_VIS,
        "pose_hypotheses": f"the rows the pose gate passes: {gate.describe()}; "
        "inertial_only, vision_only, the oracle selection and the *_accepted rows choose "
        "among them, whichever selection ours runs; ours applies its own config's rules",
        "pose_gate": asdict(gate),
        "all_detections": "all_poses, random and confidence choose among every row (every "
        "detection with a pose), as the paper defines them",
        "ours": "the pipeline's selection (jenga_stream.selection.select), "
        + ("the default config " if cfg == default else "config ")
        + f"{asdict(cfg)}, top-k",
        "vision_only": "highest visib_ratio among those >= eps_vis",
        "inertial_only": "highest height (height_mm column, else up_cam . t from scene_imu.json)",
        "random": "one candidate drawn uniformly, rng seeded by (seed, scene_id, im_id) for "
        "each method afresh",
        "oracle_pose_top1": "ours_top1 on GT poses of visible bricks, visib_ratio = visib_fract "
        "(and the detector score, for a tier ranked by it, = visib_fract)",
        "oracle_selection": "candidates whose brick (gt_id, else nearest GT origin within 0.25 d) "
        "is graspable",
        "bootstrap": f"{bootstrap} resamples of whole scenes (an image's outcome goes with "
        "its scene's), percentile 95% interval",
        "seed": seed,
    }


def evaluate_split(
    data: Path,
    split: str,
    predictions: str,
    *,
    seed: int = 0,
    bootstrap: int = 1000,
    n_points: int = DEFAULT_POINTS,
    selection: SelectionConfig | None = None,
    gate: PoseGate | None = None,
) -> tuple[dict[str, MethodScores], dict[str, str], dict[str, Any]]:
    """Score a predictions CSV (or ``"gt"``: every GT pose as a prediction) on a BOP split;
    ``selection``: the config "ours" runs (default: the pipeline's); ``gate``: the poses
    the ablation rows choose from (default: the gate of the split's preset,
    :func:`jenga_stream.evaluation.gates.resolve_gate`).

    Returns the scores, the methods that could not run (with why), and the
    report metadata (protocol, counts, inputs).
    """
    model = load_error_model(data / "models", n_points=n_points)
    if gate is None:
        gate = resolve_gate(None, data / split)[0]
    truths = list(iter_split(data / split))
    if predictions == "gt":
        pred = None
        images = [(t, gt_candidates(t, visible_only=False)) for t in truths]
    else:
        pred = read_predictions(Path(predictions))
        keys = {t.key for t in truths}
        if pred.by_image and not keys & set(pred.by_image):
            raise ValueError(
                f"{predictions} refers to no image of {data / split} "
                "(scene/im ids differ): wrong split?"
            )
        images = [(t, pred.get(t.key)) for t in truths]
    scores, unavailable = evaluate_images(
        model, images, seed=seed, bootstrap=bootstrap, selection=selection, gate=gate
    )
    stray = 0 if pred is None else len(set(pred.by_image) - {t.key for t in truths})
    meta = {
        "dataset": {
            "data": str(data),
            "split": split,
            "n_images": len(truths),
            "n_graspable": int(sum(t.graspable.sum() for t in truths)),
            "n_bricks": int(sum(len(t.graspable) for t in truths)),
        },
        "predictions": {
            "source": predictions,
            "columns": list(pred.columns) if pred else ["gt_id", "visib_ratio"],
            "n_rows": sum(len(c) for _, c in images),
            "images_not_in_split": stray,
        },
    }
    meta["protocol"] = protocol(seed, len(model.points), bootstrap, selection, gate)
    return scores, unavailable, meta
