"""Pick tracking across frames: each brick keeps an identity, and the pick does not flicker.

Association is on the image positions of the brick origins (the estimated pose's origin
projected with K): a pose's lateral position is good to a few millimetres, its depth
only to centimetres (docs/benchmark.md), and the bricks of a stack sit side by side a
whole width apart in the image. The bricks are static while the flange camera moves, so
between two frames the image positions move together; per frame:

1. the tracks' positions are shifted by the last frame-to-frame image motion (constant
   velocity) and matched to the frame's candidates (Hungarian on the distance, the wide
   gate ``wide_gate_px``);
2. the frame's image motion is the median shift of those pairs; the matching is redone
   with it and the tight gate ``gate_px`` (well under half the ~70 px a brick's width
   spans at 1 m);
3. unmatched candidates start new tracks; tracks unseen for more than ``max_misses``
   frames end (their positions coast with the image motion meanwhile).

Depth is not used to gate a match: estimated depths of one brick jump by tens of
centimetres between frames when a pose is an outlier (on the sample recording a 0.15 m
depth gate split identities: 46 instead of 34). The price: a false detection at the
image position of a brick that was missed in that frame takes over its identity.

Candidates are the poses the selection accepted (reason not in ``NOT_A_HYPOTHESIS``:
no, weak, contradicted or misfit pose; an isolated pose is tracked).
Anti-flicker: when the previous frame's first pick is still a survivor of every filter
(picked or ``not_top_k``) — or fails only the visibility cut, by less than
``keep_below_cut`` (hysteresis) — and ranks within ``keep_margin_m`` (height;
``keep_margin_ratio`` in vision-only mode) of the new best, it stays first: two top
bricks at the same height no longer swap with pose noise, and a brick near the cut
does not drop in and out. With a top tier (``SelectionConfig.tier_m`` > 0) "within"
is in the tier: within ``tier_m`` of the highest survivor, whatever its key, so the
robot's target does not move along a layer as the keys wobble. The other picks keep
the selection's order. Two detections of one brick give two poses at one image
position, and the previous first pick's identity may land on the one the selection
calls the ``duplicate_pose`` of the new first pick: the two then swap, so the brick
keeps its identity and is still picked once.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from jenga_stream.results import FrameResult
from jenga_stream.selection.select import (
    DUPLICATE,
    NOT_A_HYPOTHESIS,
    NOT_TOP_K,
    PICKED,
    REASONS,
    second_poses,
)

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]


@dataclass(frozen=True)
class TrackerConfig:
    gate_px: float = 25.0  # association gate after motion compensation
    wide_gate_px: float = 80.0  # first pass, before the frame's motion is known
    max_misses: int = 10  # frames a track survives unseen (occlusion, a missed detection)
    # the previous first pick stays first within this height of the new one (a selection
    # with a top tier: within its tier instead)
    keep_margin_m: float = 0.02
    keep_margin_ratio: float = 0.05  # ... or this visibility ratio in vision-only mode
    # hysteresis on the visibility cut: the previous first pick, failing only the vision
    # filter, stays eligible down to eps_vis minus this (its ratio wobbles with the
    # frame's mask and pose: at eps 0.9 a top brick near the line dropped in and out)
    keep_below_cut: float = 0.05


@dataclass
class TrackStats:
    frames: int = 0
    tracks: int = 0  # identities created (the next identity to hand out)
    first_pick_frames: int = 0  # consecutive frame pairs that both have a first pick
    first_pick_changes: int = 0  # ... whose first pick changed identity
    kept: int = 0  # times the anti-flicker rule kept the previous first pick
    kept_below_cut: int = 0  # ... of which it was just below the visibility cut

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


def _match(pred: F64, obs: F64, gate: float) -> tuple[I64, I64]:
    """Optimal one-to-one matching of predicted track positions to observed ones within
    ``gate``."""
    if len(pred) == 0 or len(obs) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    cost = np.linalg.norm(pred[:, None] - obs[None], axis=-1)
    rows, cols = linear_sum_assignment(np.minimum(cost, gate * 10))
    keep = cost[rows, cols] < gate
    return rows[keep].astype(np.int64), cols[keep].astype(np.int64)


@dataclass
class PickTracker:
    config: TrackerConfig = field(default_factory=TrackerConfig)
    stats: TrackStats = field(default_factory=TrackStats)
    _ids: I64 = field(default_factory=lambda: np.zeros(0, np.int64))
    _pos: F64 = field(default_factory=lambda: np.zeros((0, 2)))  # image positions, px
    _misses: I64 = field(default_factory=lambda: np.zeros(0, np.int64))
    _motion: F64 = field(default_factory=lambda: np.zeros(2))  # last frame-to-frame shift
    _first: int | None = None  # identity of the last frame's first pick

    def reset(self) -> None:
        """Forget every track (the stream restarted); identities are never reused and the
        statistics go on."""
        self._ids, self._pos = np.zeros(0, np.int64), np.zeros((0, 2))
        self._misses, self._motion = np.zeros(0, np.int64), np.zeros(2)
        self._first = None

    def __call__(self, result: FrameResult) -> FrameResult:
        """``result`` with ``track_ids`` and, where the rule applies, the first pick kept."""
        cfg = self.config
        sel = result.selection
        t = result.poses.cam_from_obj[:, :3, 3]
        posed = np.array([r not in NOT_A_HYPOTHESIS for r in sel.reasons], dtype=bool)
        cand = np.flatnonzero(posed & np.isfinite(t).all(axis=1))
        uvw = t[cand] @ result.camera_matrix.T
        obs = uvw[:, :2] / np.maximum(uvw[:, 2:3], 1e-9)
        rows, cols = _match(self._pos + self._motion, obs, cfg.wide_gate_px)
        shift = np.median(obs[cols] - self._pos[rows], axis=0) if len(rows) else self._motion
        pred = self._pos + shift
        rows, cols = _match(pred, obs, cfg.gate_px)
        self._motion = shift

        ids = np.full(len(result), -1, np.int64)
        ids[cand[cols]] = self._ids[rows]
        misses = self._misses + 1
        misses[rows] = 0
        pos = pred.copy()
        pos[rows] = obs[cols]
        new = np.setdiff1d(np.arange(len(cand)), cols)
        new_ids = np.arange(self.stats.tracks, self.stats.tracks + len(new), dtype=np.int64)
        self.stats.tracks += len(new)
        ids[cand[new]] = new_ids
        alive = misses <= cfg.max_misses
        self._ids = np.concatenate([self._ids[alive], new_ids])
        self._pos = np.concatenate([pos[alive], obs[new]])
        self._misses = np.concatenate([misses[alive], np.zeros(len(new), np.int64)])
        self.stats.frames += 1

        out = replace(result, track_ids=ids)
        out = self._keep_first_pick(out, ids)
        first = int(ids[out.selection.picks[0]]) if len(out.selection.picks) else None
        if first is not None and self._first is not None:
            self.stats.first_pick_frames += 1
            self.stats.first_pick_changes += int(first != self._first)
        self._first = first
        return out

    def _keep_first_pick(self, result: FrameResult, ids: I64) -> FrameResult:
        sel = result.selection
        if self._first is None or len(sel.picks) == 0 or ids[sel.picks[0]] == self._first:
            return result
        prev = np.flatnonzero(ids == self._first)
        if len(prev) == 0:
            return result
        j, best = int(prev[0]), int(sel.picks[0])
        below_cut = self._just_below_the_cut(result, j)
        of = sel.duplicate_of
        twin = sel.reasons[j] == DUPLICATE and of is not None and int(of[j]) == best
        if sel.reasons[j] not in (PICKED, NOT_TOP_K) and not below_cut and not twin:
            return result
        if sel.mode != "full":
            value, ref, margin = result.visib_ratio, best, self.config.keep_margin_ratio
        elif sel.config.tier_m > 0.0:
            # the layer is ranked by the tier's key, whose wobble must not move the pick:
            # near enough is in the tier, within tier_m of the highest survivor
            alive = [i for i, r in enumerate(sel.reasons) if r in (PICKED, NOT_TOP_K)]
            value, margin = sel.heights, sel.config.tier_m
            ref = alive[int(np.nanargmax(value[alive]))]
        else:
            value, ref, margin = sel.heights, best, self.config.keep_margin_m
        if not value[j] >= value[ref] - margin:
            return result
        k = len(sel.picks)
        reasons = list(sel.reasons)
        for i in sel.picks:
            reasons[int(i)] = NOT_TOP_K
        # the kept pose first; a pick that is a second pose of it (a twin's brick, or a
        # pose below the cut that no duplicate check saw) or of another pick goes
        order, of = self._one_pick_a_brick(result, [j, *[int(i) for i in sel.picks if i != j]])
        for i in set(sel.picks.tolist()) - set(order):
            if of is not None and of[i] >= 0:
                reasons[i] = DUPLICATE
        order = order[:k]
        for i in order:
            reasons[i] = PICKED
        self.stats.kept += 1
        self.stats.kept_below_cut += int(below_cut)
        picks = np.array(order, np.int64)
        kept = replace(sel, picks=picks, reasons=tuple(reasons), duplicate_of=of)
        return replace(result, selection=kept)

    @staticmethod
    def _one_pick_a_brick(result: FrameResult, cands: list[int]) -> tuple[list[int], I64 | None]:
        """``cands`` (best first) without those whose box sinks into a better one's (the
        selection's duplicate rule, ``filters.duplicates``), and the selection's
        ``duplicate_of`` with them added (None when the selection has no such table)."""
        sel = result.selection
        of = None if sel.duplicate_of is None else sel.duplicate_of.copy()
        if sel.box is None or len(cands) < 2:
            return cands, of
        pose = result.poses.cam_from_obj[cands]
        into = second_poses(sel.config, sel.box, pose[:, :3, :3], pose[:, :3, 3])
        if of is not None:
            of[cands[0]] = -1
            for pos in np.flatnonzero(into >= 0):
                of[cands[pos]] = cands[int(into[pos])]
        return [c for pos, c in enumerate(cands) if into[pos] < 0], of

    def _just_below_the_cut(self, result: FrameResult, j: int) -> bool:
        """Candidate ``j`` failed the vision filter only, by less than ``keep_below_cut``
        (every filter's mask covers every candidate, so the others can be checked)."""
        sel = result.selection
        if sel.reasons[j] != REASONS["vision"] or "vision" not in sel.masks:
            return False
        if not all(bool(m[j]) for step, m in sel.masks.items() if step != "vision"):
            return False
        cut = sel.config.eps_vis if sel.eps_vis_used is None else sel.eps_vis_used
        return bool(result.visib_ratio[j] >= cut - self.config.keep_below_cut)
