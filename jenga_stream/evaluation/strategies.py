"""Selection strategies, replayable over per-candidate attributes (no networks re-run).

A strategy maps one image's :class:`Candidates` to the indices it selects, best
first (the order decides top-1 success), or to :class:`Posed` when it hands its picks
out with poses of its own (``ours``: each pick on its layer); :func:`indices` reads
either. Strategies that need an attribute the predictions file lacks raise
:class:`Unavailable`.

Heights: the ``height_mm`` column when present; otherwise ``up_cam . t`` with
the up-vector from the ``up_x, up_y, up_z`` columns (the gravity estimate the
pipeline used) or else the dataset's accelerometer reading (``scene_imu.json``).

``ours_top{k}`` is :func:`jenga_stream.selection.select.select` with the
pipeline's default :class:`SelectionConfig` (or the one given to
:func:`strategies_for`) — the same code the pipeline runs.

What each method chooses from:

- ``all_poses``, ``random`` and ``confidence`` are the paper's: every detection with a
  pose (every row of the predictions file), as the paper defines them ("random
  selection from all detections", "top confidence detection").
- ``inertial_only``, ``vision_only``, the oracle selection and the ``*_accepted``
  variants of the three above choose from the poses a :class:`PoseGate` passes
  (:mod:`jenga_stream.evaluation.gates`: PnP inliers and the two mask checks; a file
  without those columns: no such check; :func:`on_accepted_poses`). The gate is the
  preset's (the default selection's pose rules unless :func:`strategies_for` is given
  another), whichever selection ``ours`` runs; ``ours`` applies its own config's rules
  inside ``select``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import partial

import numpy as np
from numpy.typing import NDArray

from jenga_stream.dataset.reader import ImageTruth
from jenga_stream.evaluation.gates import PoseGate
from jenga_stream.evaluation.predictions import Candidates
from jenga_stream.selection.filters import ObjectBox, at_most, pose_support
from jenga_stream.selection.select import SelectionConfig, rank, select

Index = NDArray[np.int64]
EPS_VIS = 0.8  # the paper's visibility threshold


class Unavailable(Exception):
    """The strategy needs something the predictions (or the dataset) do not have."""


@dataclass(frozen=True)
class Context:
    truth: ImageTruth
    rng: np.random.Generator
    diameter: float
    box: ObjectBox
    seed: tuple[int, ...] = (0,)  # what ``rng`` was seeded with (each method gets a fresh one)


@dataclass(frozen=True)
class Posed:
    """Picks with the poses the method hands them out with."""

    index: Index
    rotations: NDArray[np.float64]  # (len(index), 3, 3)
    translations: NDArray[np.float64]  # (len(index), 3) metres


Strategy = Callable[[Candidates, Context], "Index | Posed"]


def indices(chosen: Index | Posed) -> Index:
    """The rows a strategy chose, best first."""
    return chosen.index if isinstance(chosen, Posed) else chosen


def _rank(values: np.ndarray, c: Candidates) -> Index:
    return rank(values, c.translations)


UP_COLUMNS = ("up_x", "up_y", "up_z")


def up_vector(c: Candidates, ctx: Context) -> np.ndarray | None:
    """The up-vector the predictions were made with, else the dataset's IMU reading."""
    if len(c) and all(k in c.attrs for k in UP_COLUMNS):
        up = np.array([c.attrs[k][0] for k in UP_COLUMNS])
        return up if np.all(np.isfinite(up)) else None
    return ctx.truth.up_cam


def heights(c: Candidates, ctx: Context) -> np.ndarray:
    if "height_mm" in c.attrs and not np.isnan(c.attrs["height_mm"]).any():
        return c.attrs["height_mm"] / 1000.0
    up = up_vector(c, ctx)
    if up is None:
        raise Unavailable("no height_mm column and no IMU reading in the dataset")
    return c.translations @ up


def visibility(c: Candidates) -> np.ndarray:
    if "visib_ratio" not in c.attrs or np.isnan(c.attrs["visib_ratio"]).any():
        raise Unavailable("needs the visib_ratio column")
    return c.attrs["visib_ratio"]


def _share(c: Candidates, part: str, whole: str) -> np.ndarray | None:
    if part not in c.attrs or whole not in c.attrs:
        return None
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.asarray(c.attrs[part] / c.attrs[whole], dtype=np.float64)


def contradicted_share(c: Candidates) -> np.ndarray | None:
    """Each row's share of its silhouette on a farther brick's mask (None: no columns)."""
    return _share(c, "contradicted_px", "amodal_px")


def unexplained_share(c: Candidates) -> np.ndarray | None:
    """Each row's share of its mask outside its silhouette (None: no columns)."""
    return _share(c, "unexplained_px", "visible_px")


def accepted_poses(c: Candidates, gate: PoseGate | None = None) -> Index:
    """Rows ``gate`` passes (default: the default selection's pose rules); a rule whose
    columns the file lacks is not applied."""
    gate = gate or PoseGate()
    keep = np.ones(len(c), dtype=bool)
    if "n_inliers" in c.attrs:
        keep &= pose_support(c.attrs["n_inliers"], gate.min_inliers)
    for share, limit in (
        (contradicted_share(c), gate.max_contradicted),
        (unexplained_share(c), gate.max_unexplained),
    ):
        if share is not None and limit < 1.0:
            keep &= at_most(share, limit)
    return np.flatnonzero(keep).astype(np.int64)


def on_accepted_poses(strategy: Strategy, gate: PoseGate | None = None) -> Strategy:
    """``strategy`` run on the poses ``gate`` passes only; indices into the full set."""

    def run(c: Candidates, ctx: Context) -> Index | Posed:
        keep = accepted_poses(c, gate)
        chosen = strategy(c.take(keep), ctx)
        if isinstance(chosen, Posed):
            return Posed(keep[chosen.index], chosen.rotations, chosen.translations)
        return keep[chosen]

    run.__name__ = getattr(strategy, "__name__", "strategy")
    run.__doc__ = strategy.__doc__
    return run


def all_poses(c: Candidates, ctx: Context) -> Index:
    return _rank(c.scores, c)


def random_choice(c: Candidates, ctx: Context) -> Index:
    """One candidate uniformly at random (drawn in pose order: row order does not matter)."""
    if len(c) == 0:
        return np.zeros(0, np.int64)
    canonical = _rank(np.zeros(len(c)), c)
    return canonical[[ctx.rng.integers(len(c))]]


def confidence(c: Candidates, ctx: Context) -> Index:
    return _rank(c.scores, c)[:1]


def inertial_only(c: Candidates, ctx: Context) -> Index:
    return _rank(heights(c, ctx), c)[:1] if len(c) else np.zeros(0, np.int64)


def vision_only(c: Candidates, ctx: Context, *, eps_vis: float = EPS_VIS) -> Index:
    r = visibility(c)
    order = _rank(r, c)
    return order[r[order] >= eps_vis][:1]


def ours(c: Candidates, ctx: Context, *, k: int = 1, cfg: SelectionConfig | None = None) -> Posed:
    """The pipeline's selection (default composition unless ``cfg``), top-k, each pick
    with the pose the pipeline hands it out with (on its layer)."""
    cfg = replace(cfg or SelectionConfig(), k=k)
    if len(c) == 0:
        return Posed(np.zeros(0, np.int64), np.zeros((0, 3, 3)), np.zeros((0, 3)))
    up = up_vector(c, ctx)
    if up is None and any(s in ("top_layer", "structural", "height_topk") for s in cfg.steps):
        raise Unavailable("needs gravity: up_x/up_y/up_z columns or the dataset's IMU")
    tiered = cfg.tier_m > 0.0
    wants_ratio = "vision" in cfg.steps or (tiered and cfg.tier_key == "visibility")
    r = visibility(c) if wants_ratio else np.ones(len(c))
    if tiered and cfg.tier_key == "inliers" and "n_inliers" not in c.attrs:
        raise Unavailable("tier_key 'inliers' needs the n_inliers column")
    h = heights(c, ctx)
    sel = select(
        c.rotations,
        c.translations,
        r,
        up,
        ctx.box,
        cfg,
        confidence=c.attrs.get("pose_conf"),
        n_inliers=c.attrs.get("n_inliers"),
        contradicted=contradicted_share(c),
        unexplained=unexplained_share(c),
        heights=h,
        scores=c.scores,
    )
    if sel.pick_poses is None:
        return Posed(sel.picks, c.rotations[sel.picks], c.translations[sel.picks])
    on_layer = sel.pick_poses[sel.picks]
    return Posed(sel.picks, on_layer[:, :3, :3], on_layer[:, :3, 3])


def associated_gt(c: Candidates, ctx: Context) -> Index:
    """Each candidate's GT brick: the ``gt_id`` column, else the nearest GT origin
    within a quarter diameter (-1 when none)."""
    if "gt_id" in c.attrs:
        return c.attrs["gt_id"].astype(np.int64)
    t_g = ctx.truth.translations
    if len(c) == 0 or len(t_g) == 0:
        return np.full(len(c), -1, np.int64)
    dist = np.linalg.norm(c.translations[:, None] - t_g[None], axis=-1)
    nearest = dist.argmin(axis=1)
    return np.where(dist.min(axis=1) < 0.25 * ctx.diameter, nearest, -1).astype(np.int64)


def oracle_selection(c: Candidates, ctx: Context) -> Index:
    """GT selection: the candidates that belong to a graspable brick, by score."""
    gt = associated_gt(c, ctx)
    order = _rank(c.scores, c)
    keep = np.array([g >= 0 and bool(ctx.truth.graspable[g]) for g in gt[order]], dtype=bool)
    return order[keep] if len(order) else order


def strategies_for(cfg: SelectionConfig, gate: PoseGate | None = None) -> dict[str, Strategy]:
    """The report's methods, in the paper's table order, with ``cfg`` as "ours" and the
    ablation rows on the poses ``gate`` passes (default: the default gate). The baselines
    do not depend on ``cfg``: every report on the same predictions with the same gate has
    the same reference rows, whichever selection it scores. ``oracle_pose_*``
    (:func:`oracle_pose_for`) run the same selection on GT poses (see
    :func:`gt_candidates`)."""

    def gated(strategy: Strategy) -> Strategy:
        return on_accepted_poses(strategy, gate)

    return {
        "all_poses": all_poses,
        "random": random_choice,
        "confidence": confidence,
        "inertial_only": gated(inertial_only),
        "vision_only": gated(vision_only),
        "ours_top1": partial(ours, k=1, cfg=cfg),
        "ours_top2": partial(ours, k=2, cfg=cfg),
        "ours_top3": partial(ours, k=3, cfg=cfg),
        "oracle_selection": gated(oracle_selection),
        "all_poses_accepted": gated(all_poses),
        "random_accepted": gated(random_choice),
        "confidence_accepted": gated(confidence),
    }


def oracle_pose_for(cfg: SelectionConfig) -> dict[str, Strategy]:
    """``ours`` top-1 on the GT poses, scored at them: no layer height or flattening (the
    IMU's own misalignment would tilt an exact pose by a fraction of a degree)."""
    exact = replace(cfg, layer_window=0.0, flat_tilt_deg=0.0)
    return {"oracle_pose_top1": partial(ours, k=1, cfg=exact)}


#: the methods with the pipeline's default selection
STRATEGIES: dict[str, Strategy] = strategies_for(SelectionConfig())
ORACLE_POSE = oracle_pose_for(SelectionConfig())


def gt_candidates(truth: ImageTruth, *, visible_only: bool = True) -> Candidates:
    """GT poses as candidates: visibility = GT visib_fract, score = visib_fract, gt_id.

    ``visible_only`` drops bricks with no visible pixel (a detector cannot see them).
    """
    keep = (
        np.flatnonzero(truth.visib_fract > 0) if visible_only else np.arange(len(truth.graspable))
    )
    return Candidates(
        truth.rotations[keep],
        truth.translations[keep],
        truth.visib_fract[keep].copy(),
        {"visib_ratio": truth.visib_fract[keep].copy(), "gt_id": keep.astype(np.float64)},
    )
