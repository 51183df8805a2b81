"""Compose the filters, rank, keep the top k and say why every other candidate lost.

A composition is an ordered tuple of steps. Every filter's mask is computed
over all candidates (kept in :attr:`Selection.masks`); the steps then remove
candidates in order, and a rejected candidate's reason is the first step that
removed it. Survivors are ranked by height (by visibility ratio when gravity is
unavailable) and the first k are the picks. With ``tier_m`` > 0 the survivors within
``tier_m`` of the highest survivor's height (the top tier: one layer, whose heights
differ by the poses' errors rather than by the stack) come first, ranked by
``tier_key``; the others follow by height. Within a layer a pure height ranking picks
the pose whose distance came out too near (it reads highest); which brick that is
depends on the last millimetres of the poses, so it changes with the runtime.

Before any step, a pose needs ``min_inliers`` PnP inliers (when the inlier counts
are given): fewer is a "weak_pose" — on val, most such poses are more than 0.1 d
from every brick, and one floating above the stack wins any height ranking and
blocks its real neighbours in the structural rule. A weak pose is nobody's
neighbour and never defines the top. Likewise, checked against the predicted
masks: a pose with more than ``max_contradicted`` of its silhouette on the visible
mask of a farther brick is a "contradicted_pose" (it would hide what is seen; on
val, mostly a wrong pose in front of the stack), and one with more than
``max_unexplained`` of its own mask outside its silhouette a "misfit_pose".

A pose whose box is more than ``isolation_m`` from the box of every other pose (any
detection's, trusted or not) touches nothing; in a stack that is most often a pose
whose distance came out wrong (on the paper preset's test split, 8% of the first picks
lay on no brick, 8.7 cm too near at the median, three quarters of them alone in the
top tier). Such an "isolated_pose" is a last resort: at each visibility threshold the
composition runs without it (it is nobody's neighbour and never defines the top) and,
only when that leaves no survivor, again with it. So no isolated pose is picked while
any other survives, whatever k (top-k may then hold fewer than k), and a frame with a
pick at ``eps_vis`` keeps it at ``eps_vis``.

Two detections of one brick give two poses of it, both survivors. A ranked survivor
whose box sinks into a better-ranked survivor's by more than ``duplicate_overlap`` of the
box's thinnest extent is a "duplicate_pose" and never a pick, so the top k are k bricks.
On val the picks of one brick overlap by 50 mm and more, those of two bricks by 20 mm
at most (brick 71 mm thick). The first pick never changes.

With gravity, every pose hypothesis is also given its pose on its layer
(:mod:`jenga_stream.selection.layers`): moved along its viewing ray to the median height
of the well-seen poses within ``layer_window`` of the box's thinnest extent of it, and,
when it is tilted by less than ``flat_tilt_deg``, turned to lie flat. It is the pose a
pick is handed out with; the ranking runs on the poses as estimated, so which brick is
picked does not depend on it.

Steps:
    ``confidence``   pose confidence (PnP inlier ratio) >= ``min_pose_conf``
    ``vision``       visibility ratio >= ``eps_vis``                  -> "occluded"
    ``top_layer``    height within ``layer_tol`` x layer height of the top -> "low_layer"
    ``structural``   the graspability rule on the estimated poses     -> "blocked"
    ``height_topk``  keep the ``prefilter_k`` highest (the paper's literal order:
                     top-k by height first, then the vision filter)   -> "not_top_k"

Steps that need gravity are skipped, and listed in ``unavailable``, when
``up_cam`` is None; the result's ``mode`` is then ``"vision_only"``.

When nothing survives the composition and ``eps_vis_fallback`` lists lower
visibility thresholds, the steps run again at each in turn until one leaves a
survivor (:attr:`Selection.eps_vis_used` says which): a frame whose graspable
bricks are all a little occluded then still gets a pick, and every frame that has
one at ``eps_vis`` keeps exactly the picks it had.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from itertools import pairwise, product

import numpy as np
from numpy.typing import NDArray

from jenga_stream.selection import filters, layers
from jenga_stream.selection.filters import ObjectBox

F64 = NDArray[np.float64]
Index = NDArray[np.int64]

STEPS = ("confidence", "vision", "top_layer", "structural", "height_topk")
NEEDS_GRAVITY = frozenset({"top_layer", "structural", "height_topk"})
REASONS = {
    "confidence": "uncertain_pose",
    "vision": "occluded",
    "top_layer": "low_layer",
    "structural": "blocked",
    "height_topk": "not_top_k",
}
NO_POSE, WEAK_POSE, NOT_TOP_K, PICKED = "no_pose", "weak_pose", "not_top_k", ""
CONTRADICTED, MISFIT, ISOLATED = "contradicted_pose", "misfit_pose", "isolated_pose"
DUPLICATE = "duplicate_pose"
#: the reasons of candidates that are not pose hypotheses at all (before any step); an
#: isolated pose is not in it: a hypothesis, held back as a last resort
NOT_A_HYPOTHESIS = frozenset({NO_POSE, WEAK_POSE, CONTRADICTED, MISFIT})
#: what ranks the top tier (``tier_m`` > 0), highest first: the visibility ratio, the
#: detector's score, the PnP inlier count, or nearness to the optical axis
TIER_KEYS = ("visibility", "detector", "inliers", "axis")


@dataclass(frozen=True)
class SelectionConfig:
    """The default composition and thresholds: chosen on the val split (docs/benchmark.md)."""

    # chosen by `jenga-stream sweep` on the val split: the best mAP (top-1) among the
    # configurations whose coverage has a 95% lower bound >= 0.95, and it replaces the
    # default only when the paired 95% interval of the val mAP difference excludes 0
    # (docs/benchmark.md). With the shipped networks (AMX, torch bf16) the sweep's best on
    # val is this default (0.862; paired difference +0.000, 95% CI -0.020 to +0.021).
    steps: tuple[str, ...] = ("vision", "structural")
    eps_vis: float = 0.9
    layer_tol: float = 0.5
    struct_tol_m: float = 0.02
    assume_support: bool = True
    min_pose_conf: float = 0.0  # used by the "confidence" step only
    min_inliers: int = 200
    # the largest share of a pose's silhouette on a farther brick's visible mask, and of
    # its own mask outside its silhouette; 1: no such check
    max_contradicted: float = 0.2
    max_unexplained: float = 0.15
    # visibility thresholds tried in turn, each below the one before, when no candidate
    # survives the composition at eps_vis (() = none: the frame gets no pick)
    eps_vis_fallback: tuple[float, ...] = ()
    prefilter_k: int = 3
    # the top tier's depth below the highest survivor (metres) and what ranks it; 0: the
    # survivors by height alone (the paper's ranking). Chosen by `sweep --ranking-only` on
    # a second val split (`generate --split val --seed 10`, OpenVINO int8 on AVX-512 BF16):
    # +0.017 (+0.007..+0.028) over the height ranking there, +0.009 (+0.002..+0.016)
    # pooled with the first val split (bench/paired_selections.py; docs/benchmark.md)
    tier_m: float = 0.035
    tier_key: str = "visibility"
    # a pose hypothesis farther than this from every other pose (their model boxes'
    # separating-axis gap, metres) is a last resort, used only when no other survives;
    # 0: no such rule. Off here: on the two val splits (OpenVINO int8) the best gap, 80 mm,
    # reads +0.002 (-0.000..+0.006); the paper preset's selection uses 20 mm
    # (docs/benchmark.md, "Isolated poses")
    isolation_m: float = 0.0
    # a survivor whose model box sinks into a better-ranked survivor's by more than this
    # share of the box's thinnest extent is the same brick seen twice, never a pick; 0: no
    # such check. On val (top-3, OpenVINO int8) one brick's two picks overlapped by 50-200
    # mm, two bricks' by at most 20 mm: 0.5 (35.5 mm for the brick) lies between
    duplicate_overlap: float = 0.5
    # a pick's pose is moved along its ray to its layer's height: the median height of the
    # hypotheses at least layer_min_visibility visible within this share of the box's
    # thinnest extent of it (selection/layers.py); 0: the estimated translations. Chosen on the
    # two val splits (OpenVINO int8): ours top-1 +0.009 on each, clear of 0; a window of
    # 0.7 mixes layers (docs/benchmark.md, "Picks on their layer")
    layer_window: float = 0.5
    layer_min_visibility: float = 0.8
    # a pick's pose tilted by less than this (degrees) from lying flat (a box axis along
    # gravity) is handed out lying flat; 0: its rotation as estimated. Chosen on val
    # (OpenVINO int8, with the layer heights): 6 / 10 / 15 / 20 degrees +0.009 / +0.014 /
    # +0.016 / +0.017; 15 keeps clear of the bricks lying across a stack (20-70 degrees)
    flat_tilt_deg: float = 15.0
    k: int = 1

    def __post_init__(self) -> None:
        unknown = [s for s in self.steps if s not in STEPS]
        if unknown:
            raise ValueError(f"unknown selection step(s) {unknown}; choose from {STEPS}")
        if self.k < 1 or self.prefilter_k < 1:
            raise ValueError("k and prefilter_k must be at least 1")
        if self.tier_key not in TIER_KEYS:
            raise ValueError(f"unknown tier_key {self.tier_key!r}; choose from {TIER_KEYS}")
        for name in ("tier_m", "isolation_m", "layer_window"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 <= self.flat_tilt_deg < 90.0:
            raise ValueError(f"flat_tilt_deg must be in [0, 90) degrees, got {self.flat_tilt_deg}")
        if self.min_inliers < 0:
            raise ValueError(f"min_inliers must be >= 0, got {self.min_inliers}")
        ladder = (self.eps_vis, *self.eps_vis_fallback)
        if any(b >= a for a, b in pairwise(ladder)):
            raise ValueError(
                f"eps_vis_fallback must descend below eps_vis {self.eps_vis}, "
                f"got {self.eps_vis_fallback}"
            )
        shares = (
            "max_contradicted",
            "max_unexplained",
            "duplicate_overlap",
            "layer_min_visibility",
        )
        for name in shares:
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")


@dataclass(frozen=True)
class Selection:
    picks: Index  # ranked candidate indices, best first
    reasons: tuple[str, ...]  # per candidate: "" for a pick, else the reason code
    masks: Mapping[str, NDArray[np.bool_]]  # each computed filter's mask over all candidates
    heights: F64  # (N,) metres, NaN without gravity
    missing: NDArray[np.bool_] | None  # (N, 6) structural table, None if not computed
    unavailable: tuple[str, ...]  # steps skipped, each "step: why"
    mode: str  # "full" or "vision_only"
    config: SelectionConfig = field(repr=False)
    # the visibility threshold the picks passed: config.eps_vis, or the fallback that
    # gave the first survivors (the last one tried when none did); None without "vision"
    eps_vis_used: float | None = None
    # (N,) for a "duplicate_pose", the candidate it is a second pose of (the survivor its
    # box sinks into); -1 for every other candidate. None: not computed
    duplicate_of: Index | None = None
    # (N, 4, 4) metres: each candidate's pose on its layer (selection/layers.py: at the
    # layer's height, lying flat; the estimated pose where that does not apply), the pose a
    # pick is handed out with. None: both off, or no gravity
    pick_poses: F64 | None = None
    # the object's box the rules measured with (the tracker's duplicate check); None: unknown
    box: ObjectBox | None = field(default=None, repr=False, compare=False)

    @property
    def relaxed_to(self) -> float | None:
        """The fallback visibility threshold the picks passed, None when they passed
        ``config.eps_vis`` (or there is no pick)."""
        e = self.eps_vis_used
        return e if e is not None and e < self.config.eps_vis and len(self.picks) else None


def rank(values: np.ndarray, translations: np.ndarray) -> Index:
    """Indices by value, descending; ties broken by the pose (x, y, z), never by input
    order, so that no result depends on the order of the candidates."""
    t = np.asarray(translations).reshape(-1, 3)
    v = np.nan_to_num(np.asarray(values, dtype=np.float64), nan=-np.inf)
    return np.lexsort((t[:, 2], t[:, 1], t[:, 0], -v)).astype(np.int64)


def top_tier_first(survivors: Index, h: F64, key: np.ndarray, tier_m: float) -> Index:
    """``survivors`` (ranked by height ``h``, highest first) with those within ``tier_m``
    of the first one moved to the front and ranked by ``key`` (descending; NaN last; ties
    keep the height order); the rest keep their order."""
    if len(survivors) < 2 or tier_m <= 0.0:
        return survivors
    hs = h[survivors]
    top = hs >= hs[0] - tier_m
    v = np.nan_to_num(np.asarray(key, dtype=np.float64)[survivors], nan=-np.inf)
    order = np.lexsort((np.arange(len(survivors)), np.where(top, -v, 0.0), ~top))
    return survivors[order]


def off_axis(translations: np.ndarray) -> F64:
    """Each position's angle from the camera's optical axis (radians, camera frame; a
    position behind the camera is more than 90 degrees off)."""
    t = np.asarray(translations, dtype=np.float64).reshape(-1, 3)
    return np.asarray(np.arctan2(np.hypot(t[:, 0], t[:, 1]), t[:, 2]), dtype=np.float64)


def select(
    rotations: np.ndarray,
    translations: np.ndarray,
    ratios: np.ndarray,
    up_cam: np.ndarray | None,
    box: ObjectBox,
    cfg: SelectionConfig,
    *,
    valid: np.ndarray | None = None,
    confidence: np.ndarray | None = None,
    n_inliers: np.ndarray | None = None,
    contradicted: np.ndarray | None = None,
    unexplained: np.ndarray | None = None,
    heights: np.ndarray | None = None,
    scores: np.ndarray | None = None,
) -> Selection:
    """Select among N candidates (camera frame, metres).

    ``valid``: which candidates have a pose (default: all finite); the others are
    rejected as "no_pose"; ``n_inliers``: the PnP inlier counts (fewer than
    ``cfg.min_inliers``: "weak_pose"; None: no such check); ``contradicted``: the share
    of each silhouette on a farther brick's mask (above ``cfg.max_contradicted``:
    "contradicted_pose"; None: no such check); ``unexplained``: the share of each mask
    outside its silhouette (above ``cfg.max_unexplained``: "misfit_pose"). ``heights``
    overrides ``up_cam . t`` (e.g. a file's height column); ``scores``: the detector's
    (needed by ``tier_key="detector"``).
    """
    rot = np.asarray(rotations, dtype=np.float64).reshape(-1, 3, 3)
    t = np.asarray(translations, dtype=np.float64).reshape(-1, 3)
    n = len(t)
    ok: NDArray[np.bool_] = np.asarray(
        np.isfinite(t).all(axis=1) & np.isfinite(rot).all(axis=(1, 2)), dtype=bool
    )
    if valid is not None:
        ok &= np.asarray(valid, dtype=bool)
    posed = ok.copy()  # every pose, trusted or not: what an isolated pose is apart from
    # the pose-hypothesis checks, in order: a candidate failing one gets its reason
    checks: list[tuple[str, NDArray[np.bool_]]] = []
    if n_inliers is not None:
        checks.append((WEAK_POSE, filters.pose_support(n_inliers, cfg.min_inliers)))
    if contradicted is not None and cfg.max_contradicted < 1.0:
        checks.append((CONTRADICTED, filters.at_most(contradicted, cfg.max_contradicted)))
    if unexplained is not None and cfg.max_unexplained < 1.0:
        checks.append((MISFIT, filters.at_most(unexplained, cfg.max_unexplained)))
    hypothesis_reasons = [PICKED if ok[i] else NO_POSE for i in range(n)]
    for reason, passes in checks:
        for i in np.flatnonzero(ok & ~passes):
            hypothesis_reasons[i] = reason
        ok &= passes
    have_gravity = up_cam is not None and bool(np.all(np.isfinite(up_cam)))
    if heights is not None:
        h = np.asarray(heights, dtype=np.float64).copy()
    elif have_gravity:
        h = filters.heights(t, np.asarray(up_cam))
    else:
        h = np.full(n, np.nan)
    skipped = [step for step in cfg.steps if step in NEEDS_GRAVITY and not have_gravity]
    # an isolated pose is a last resort: at each visibility threshold, first the
    # composition without it (nobody's neighbour, never the top), and only when that
    # leaves no survivor, with it
    rounds = [(ok, hypothesis_reasons)]
    if cfg.isolation_m > 0.0:
        lone = filters.isolated(rot, t, box, posed, cfg.isolation_m) & ok
        if lone.any():
            first = [ISOLATED if lone[i] else r for i, r in enumerate(hypothesis_reasons)]
            rounds.insert(0, (ok & ~lone, first))
    # each round's threshold-independent masks, once, when the round first runs
    fixed: dict[int, tuple[dict[str, NDArray[np.bool_]], np.ndarray | None]] = {}
    # the strictest visibility first; a fallback threshold only when nothing passed
    thresholds = (cfg.eps_vis, *cfg.eps_vis_fallback) if "vision" in cfg.steps else (cfg.eps_vis,)
    for eps, r in product(thresholds, range(len(rounds))):
        hypotheses, round_reasons = rounds[r]
        if r not in fixed:
            fixed[r] = _fixed_masks(cfg, skipped, rot, t, h, up_cam, box, confidence, hypotheses)
        masks_fixed, missing = fixed[r]
        reasons = list(round_reasons)
        vision = filters.vision(ratios, eps)
        masks, alive = _apply_steps(cfg, skipped, masks_fixed, vision, hypotheses, h, t, reasons)
        if alive.any():
            break
    by_height = have_gravity or heights is not None
    order = rank(h if by_height else ratios, t)
    survivors = order[alive[order]]
    if by_height and cfg.tier_m > 0.0:
        key = _tier_values(cfg.tier_key, ratios, scores, n_inliers, t)
        survivors = top_tier_first(survivors, h, key, cfg.tier_m)
    duplicate_of = np.full(n, -1, np.int64)
    into = second_poses(cfg, box, rot[survivors], t[survivors])
    twin = into >= 0
    duplicate_of[survivors[twin]] = survivors[into[twin]]
    for i in survivors[twin]:
        reasons[i] = DUPLICATE
    survivors = survivors[~twin]
    picks = survivors[: cfg.k]
    for i in survivors[cfg.k :]:
        reasons[i] = NOT_TOP_K
    pick_poses = None
    if have_gravity and (cfg.layer_window > 0.0 or cfg.flat_tilt_deg > 0.0):
        # every hypothesis (isolated poses too): the tracker may hand out any of them
        pick_poses = _on_layers(cfg, rot, t, h, ratios, np.asarray(up_cam), box, ok)
    return Selection(
        picks=picks.astype(np.int64),
        reasons=tuple(reasons),
        masks=masks,
        heights=h,
        missing=missing,
        unavailable=tuple(f"{step}: no valid gravity estimate" for step in skipped),
        mode="full" if have_gravity else "vision_only",
        config=cfg,
        eps_vis_used=eps if "vision" in cfg.steps else None,
        duplicate_of=duplicate_of,
        pick_poses=pick_poses,
        box=box,
    )


def second_poses(cfg: SelectionConfig, box: ObjectBox, rot: np.ndarray, t: np.ndarray) -> Index:
    """The duplicate rule over poses in rank order: for each, the position of the better
    kept pose it is a second pose of (``filters.duplicates`` at ``duplicate_overlap`` of the
    box's thinnest extent), -1 for a kept pose; all -1 when the rule is off."""
    if cfg.duplicate_overlap <= 0.0:
        return np.full(len(t), -1, np.int64)
    return filters.duplicates(rot, t, box, cfg.duplicate_overlap * float(box.extents.min()))


def _on_layers(
    cfg: SelectionConfig,
    rot: F64,
    t: F64,
    h: F64,
    ratios: np.ndarray,
    up_cam: np.ndarray,
    box: ObjectBox,
    hypotheses: NDArray[np.bool_],
) -> F64:
    """(N, 4, 4) the pose hypotheses on their layers (the others as estimated)."""
    out = np.zeros((len(t), 4, 4))
    out[:, :3, :3], out[:, :3, 3], out[:, 3, 3] = rot, t, 1.0
    if cfg.layer_window > 0.0:
        seen = hypotheses & filters.vision(ratios, cfg.layer_min_visibility)
        window = cfg.layer_window * float(box.extents.min())
        layer_h = np.where(hypotheses, layers.layer_heights(h, seen, window), np.nan)
        out[:, :3, 3] = layers.to_layer(t, h, layer_h)
    if cfg.flat_tilt_deg > 0.0 and hypotheses.any():
        flat = layers.lie_flat(rot[hypotheses], up_cam, float(np.radians(cfg.flat_tilt_deg)))
        out[hypotheses, :3, :3] = flat
    return out


def _fixed_masks(
    cfg: SelectionConfig,
    skipped: list[str],
    rot: F64,
    t: F64,
    h: F64,
    up_cam: np.ndarray | None,
    box: ObjectBox,
    confidence: np.ndarray | None,
    ok: NDArray[np.bool_],
) -> tuple[dict[str, NDArray[np.bool_]], np.ndarray | None]:
    """The steps' masks that do not depend on the visibility threshold, over the pose
    hypotheses ``ok``, and the structural rule's missing-neighbour table (None: not run)."""
    fixed: dict[str, NDArray[np.bool_]] = {}
    missing = None
    for step in cfg.steps:
        if step in skipped:
            continue
        if step == "confidence":
            conf = np.ones(len(t)) if confidence is None else np.asarray(confidence)
            fixed[step] = filters.pose_confidence(conf, cfg.min_pose_conf)
        elif step == "top_layer":
            fixed[step] = filters.top_layer(rot, h, np.asarray(up_cam), box, cfg.layer_tol, ok)
        elif step == "structural":
            fixed[step], missing = filters.structural(
                rot,
                t,
                np.asarray(up_cam),
                box,
                ok,
                tol_m=cfg.struct_tol_m,
                assume_support=cfg.assume_support,
            )
    return fixed, missing


def _tier_values(
    key: str,
    ratios: np.ndarray,
    scores: np.ndarray | None,
    n_inliers: np.ndarray | None,
    t: F64,
) -> F64:
    """The values ``key`` (one of :data:`TIER_KEYS`) ranks the top tier by, highest first."""
    if key == "visibility":
        return np.asarray(ratios, dtype=np.float64)
    if key == "axis":
        return -off_axis(t)
    given = {"detector": scores, "inliers": n_inliers}[key]
    what = {"detector": "the detector's scores", "inliers": "the PnP inlier counts"}[key]
    if given is None:
        raise ValueError(f"tier_key {key!r} needs {what}, and none were given")
    values = np.asarray(given, dtype=np.float64)
    if values.shape != (len(t),):
        raise ValueError(f"{what}: {values.size} values for {len(t)} candidates")
    return values


def _apply_steps(
    cfg: SelectionConfig,
    skipped: list[str],
    fixed: Mapping[str, NDArray[np.bool_]],
    vision: NDArray[np.bool_],
    ok: NDArray[np.bool_],
    h: F64,
    t: F64,
    reasons: list[str],
) -> tuple[dict[str, NDArray[np.bool_]], NDArray[np.bool_]]:
    """The composition's steps but ``skipped`` in order over the pose hypotheses ``ok``:
    ``fixed`` holds each step's mask but the vision filter's (``vision``) and
    height_topk's (the k highest of those still alive). Writes each removed candidate's
    reason into ``reasons``; returns the masks and the survivors."""
    masks: dict[str, NDArray[np.bool_]] = {}
    alive = ok.copy()
    for step in cfg.steps:
        if step in skipped:
            continue
        if step == "vision":
            mask = vision
        elif step == "height_topk":
            order = rank(h, t)
            mask = np.zeros(len(t), dtype=bool)
            mask[order[alive[order]][: cfg.prefilter_k]] = True
        else:
            mask = fixed[step]
        masks[step] = mask
        for i in np.flatnonzero(alive & ~mask):
            reasons[i] = REASONS[step]
        alive &= mask
    return masks, alive
