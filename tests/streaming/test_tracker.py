"""Pick tracking: identities survive camera motion and noise; the first pick does not flicker."""

from __future__ import annotations

import numpy as np

from jenga_stream.detections import Detections
from jenga_stream.geometry import invert, look_at, make_transform
from jenga_stream.gravity import GravityEstimate
from jenga_stream.pipeline import FrameResult, select_poses
from jenga_stream.pose.poses import Poses
from jenga_stream.selection.filters import ObjectBox
from jenga_stream.selection.select import SelectionConfig
from jenga_stream.streaming.tracker import PickTracker

K = np.array([[615.0, 0, 320], [0, 615.0, 240], [0, 0, 1]])
L, W, H = 0.240, 0.115, 0.071
BOX = ObjectBox.from_vertices(np.array([[-L / 2, -W / 2, -H / 2], [L / 2, W / 2, H / 2]]))
#: world_from_obj of a stack's top layer: 3 x 3 bricks, 5 mm joints, on a lower layer
TOP = np.stack(
    [
        make_transform(np.eye(3), [(ix - 1) * (L + 0.005), (iy - 1) * (W + 0.005), 1.5 * H])
        for ix in range(3)
        for iy in range(3)
    ]
)


def in_camera(world_from_cam: np.ndarray, world_from_obj: np.ndarray) -> np.ndarray:
    return np.einsum("ij,njk->nik", invert(world_from_cam), world_from_obj)


VISION = SelectionConfig(steps=("vision",), k=1, tier_m=0.0)  # ranked by height alone


def make_result(
    cam_from_obj: np.ndarray,
    up: np.ndarray,
    ratios: np.ndarray | None = None,
    cfg: SelectionConfig = VISION,
) -> FrameResult:
    n = len(cam_from_obj)
    ratios = np.full(n, 0.95) if ratios is None else ratios
    poses = Poses(
        cam_from_obj=cam_from_obj,
        ok=np.ones(n, bool),
        n_inliers=np.full(n, 380),
        confidence=np.full(n, 0.95),
        masks=np.zeros((n, 2, 2), bool),
        codes=np.zeros((n, 2, 2), np.int32),
        rois=(),
        timings_ms={},
    )
    gravity = GravityEstimate.from_up(up)
    sel = select_poses(poses, ratios, gravity, BOX, cfg)
    det = Detections(np.zeros((n, 4), np.float32), np.full(n, 0.9, np.float32))
    return FrameResult(
        image_size=(640, 480),
        camera_matrix=K,
        detections=det,
        poses=poses,
        visible_px=np.ones(n),
        amodal_px=np.ones(n),
        visib_ratio=ratios,
        selection=sel,
        gravity=gravity,
    )


def camera(i: int) -> np.ndarray:
    """world_from_cam of a flange camera sweeping back and forth over the stack: 5 cm a
    frame (about 30 px in the image, more than the tight gate), reversing every 8 frames."""
    phase = i % 16
    x = 0.05 * (phase if phase <= 8 else 16 - phase) - 0.2
    base = look_at([0.5, -0.4, 1.0], [0.0, 0.0, 0.1], roll=0.1)
    shift = np.eye(4)
    shift[:3, 3] = [x, 0.3 * x, 0.0]
    return shift @ base


def up_of(world_from_cam: np.ndarray) -> np.ndarray:
    return invert(world_from_cam)[:3, :3] @ np.array([0.0, 0.0, 1.0])


def noisy(cam_from_obj: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Pose noise as the network makes it: ~2 cm along the viewing ray, ~3 mm across."""
    out = cam_from_obj.copy()
    t = out[:, :3, 3]
    ray = t / np.linalg.norm(t, axis=1, keepdims=True)
    out[:, :3, 3] = t + ray * rng.normal(0, 0.02, (len(t), 1)) + rng.normal(0, 0.003, t.shape)
    return out


def test_every_brick_keeps_one_identity_while_the_camera_moves() -> None:
    rng = np.random.default_rng(0)
    top = TOP
    tracker = PickTracker()
    seen: dict[int, list[int]] = {}
    for i in range(40):
        wc = camera(i)
        truth = in_camera(wc, top)
        keep = np.flatnonzero(rng.random(len(top)) > 0.1)  # missed detections
        est = noisy(truth[keep], rng)
        # a false candidate on the pallet beside the stack (one where a brick was missed
        # would take over its identity: the module says so)
        beside = top[[rng.integers(len(top))]].copy()
        beside[0, :2, 3] += rng.choice([-1, 1], 2) * rng.uniform(0.45, 0.6, 2)
        stray = in_camera(wc, beside)
        out = tracker(make_result(np.concatenate([est, stray]), up_of(wc)))
        assert out.track_ids is not None and (out.track_ids >= 0).all()
        for j, brick in enumerate(keep):
            seen.setdefault(int(brick), []).append(int(out.track_ids[j]))
    majority = {b: np.bincount(ids).argmax() for b, ids in seen.items()}
    for b, ids in seen.items():
        assert np.mean(np.array(ids) == majority[b]) >= 0.95, (b, ids)
    assert len(set(majority.values())) == len(top)  # no two bricks share an identity
    assert tracker.stats.tracks <= len(top) + 40  # the bricks' 9 and the 40 false ones
    # the picks carry the identity too
    assert out.picks[0].track_id == out.track_ids[out.selection.picks[0]]


def test_a_near_tie_does_not_make_the_first_pick_flicker() -> None:
    wc = camera(0)
    up = up_of(wc)
    base = in_camera(wc, TOP)
    a, b = 0, 2  # two top corners at the same height
    picks_raw, picks_tracked = [], []
    tracker = PickTracker()
    for i in range(20):
        est = base.copy()
        est[a, :3, 3] += up * (0.003 if i % 2 else -0.003)  # height noise: A, B, A, B...
        est[[k for k in range(9) if k not in (a, b)], :3, 3] -= up * 0.05  # others lower
        r = make_result(est, up)
        picks_raw.append(int(r.selection.picks[0]))
        out = tracker(r)
        picks_tracked.append(int(out.selection.picks[0]))
        assert out.selection.reasons[out.selection.picks[0]] == ""
        assert sum(x == "" for x in out.selection.reasons) == 1  # still one pick
    assert len(set(picks_raw)) == 2  # without the tracker it flickers
    assert len(set(picks_tracked)) == 1
    assert tracker.stats.first_pick_changes == 0 and tracker.stats.kept >= 9

    # the kept pick is given up when it stops passing the filters ...
    kept = picks_tracked[-1]
    ratios = np.full(9, 0.95)
    ratios[kept] = 0.3
    out = tracker(make_result(base, up, ratios))
    assert out.selection.picks[0] != kept
    # ... or when another brick is clearly higher
    tracker2 = PickTracker()
    est = base.copy()
    tracker2(make_result(est, up))
    first = int(tracker2(make_result(est, up)).selection.picks[0])
    other = (first + 1) % 9
    est[other, :3, 3] += up * 0.05
    assert int(tracker2(make_result(est, up)).selection.picks[0]) == other
    assert tracker2.stats.first_pick_changes == 1


def test_with_a_top_tier_the_first_pick_stays_while_it_is_in_the_tier() -> None:
    wc = camera(0)
    up = up_of(wc)
    est = in_camera(wc, TOP)
    cfg = SelectionConfig(steps=("vision",), k=1, tier_m=0.035, tier_key="visibility")
    a, b = 0, 2
    est[a, :3, 3] += up * 0.03  # A 30 mm up: B is in its tier, past keep_margin_m
    raw, tracked = [], []
    tracker = PickTracker()
    for i in range(12):
        ratios = np.full(9, 0.92)
        ratios[a], ratios[b] = (0.97, 0.95) if i % 2 else (0.95, 0.97)  # the key wobbles
        r = make_result(est, up, ratios, cfg)
        raw.append(int(r.selection.picks[0]))
        tracked.append(int(tracker(r).selection.picks[0]))
    assert set(raw) == {a, b}  # ranked by visibility, the first pick swaps every frame
    assert len(set(tracked)) == 1 and tracker.stats.first_pick_changes == 0
    # out of the tier (another brick 50 mm above it) the kept pick gives way
    kept = tracked[-1]
    other = 4
    est[other, :3, 3] += up * (0.05 + (0.03 if kept == a else 0.0))
    assert int(tracker(make_result(est, up, np.full(9, 0.95), cfg)).selection.picks[0]) == other


def test_a_first_pick_just_below_the_visibility_cut_stays_first() -> None:
    wc = camera(0)
    up = up_of(wc)
    est = in_camera(wc, TOP)
    cfg = SelectionConfig(steps=("vision", "structural"), eps_vis=0.9, k=1)
    tracker = PickTracker()
    first = int(tracker(make_result(est, up, cfg=cfg)).selection.picks[0])
    for ratio, stays in ((0.87, True), (0.91, True), (0.86, True), (0.8, False)):
        ratios = np.full(9, 0.95)
        ratios[first] = ratio
        r = make_result(est, up, ratios, cfg)
        if ratio < 0.9:  # the selection alone drops it: it is "occluded" at this cut
            assert r.selection.reasons[first] == "occluded"
        out = tracker(r)
        assert (int(out.selection.picks[0]) == first) == stays, ratio
        assert sum(x == "" for x in out.selection.reasons) == 1
    assert tracker.stats.kept_below_cut == 2
    # a brick that fails another filter too is not rescued by the hysteresis
    tracker2 = PickTracker()
    first = int(tracker2(make_result(est, up, cfg=cfg)).selection.picks[0])
    blocked = est.copy()
    blocked[first, :3, 3] -= up * 0.2  # now below the others: not on top, blocked
    ratios = np.full(9, 0.95)
    ratios[first] = 0.88
    r = make_result(blocked, up, ratios, cfg)
    assert tracker2(r).selection.picks[0] != first


def test_a_second_pose_of_the_first_pick_does_not_take_its_identity() -> None:
    """Frame 2 sees brick A twice: its pose where it was and a second one 8 mm aside and
    4 mm higher, which the selection ranks first and calls A's duplicate. The tracked
    pose keeps the pick, the second pose becomes the duplicate, one pick all along."""
    wc = camera(0)
    up = up_of(wc)
    est = in_camera(wc, TOP)
    est[1:, :3, 3] -= up * 0.05  # A (brick 0) clearly on top
    tracker = PickTracker()
    first = tracker(make_result(est, up))
    assert int(first.selection.picks[0]) == 0
    twin = est[:1].copy()
    twin[0, :3, 3] += up * 0.004 + np.cross(up, [0.0, 0.0, 1.0]) * 0.008
    r = make_result(np.concatenate([est, twin]), up)
    assert int(r.selection.picks[0]) == 9 and r.selection.reasons[0] == "duplicate_pose"
    out = tracker(r)
    sel = out.selection
    assert sel.picks.tolist() == [0] and sel.reasons[9] == "duplicate_pose"
    assert sel.duplicate_of is not None and sel.duplicate_of.tolist() == [-1] * 9 + [0]
    assert sum(x == "" for x in sel.reasons) == 1
    assert out.track_ids is not None and out.track_ids[0] == first.track_ids[0]
    assert tracker.stats.first_pick_changes == 0 and tracker.stats.kept == 1


def test_a_pose_kept_below_the_cut_takes_the_place_of_its_second_pose() -> None:
    """Two picks. Frame 2 sees the first pick's brick A just below the visibility cut and
    a second pose of A, 8 mm aside, above it: the selection picks the second pose. The
    tracker keeps A first; the second pose, a pose of the same brick, does not stay the
    second pick: top-2 still names two bricks."""
    wc = camera(0)
    up = up_of(wc)
    est = in_camera(wc, TOP)
    est[1:, :3, 3] -= up * 0.03
    cfg = SelectionConfig(steps=("vision",), eps_vis=0.9, k=2, tier_m=0.0)
    tracker = PickTracker()
    first = tracker(make_result(est, up, cfg=cfg))
    assert int(first.selection.picks[0]) == 0
    twin = est[:1].copy()
    twin[0, :3, 3] += up * 0.004 + np.cross(up, [0.0, 0.0, 1.0]) * 0.008
    ratios = np.append(np.full(9, 0.95), 0.95)
    ratios[0] = 0.87
    r = make_result(np.concatenate([est, twin]), up, ratios, cfg)
    assert r.selection.picks[0] == 9 and r.selection.reasons[0] == "occluded"
    sel = tracker(r).selection
    assert sel.picks[0] == 0 and 9 not in sel.picks.tolist() and len(sel.picks) == 2
    assert sel.reasons[9] == "duplicate_pose"
    assert sel.duplicate_of is not None and sel.duplicate_of[9] == 0
    assert sum(x == "" for x in sel.reasons) == 2


def test_after_a_reset_the_same_bricks_get_new_identities() -> None:
    wc = camera(0)
    frames = [make_result(in_camera(wc, TOP), up_of(wc)) for _ in range(2)]
    tracker = PickTracker()
    first = tracker(frames[0]).track_ids
    again = tracker(frames[1]).track_ids
    assert first is not None and again is not None and (first == again).all()
    tracker.reset()
    after = tracker(frames[1]).track_ids
    assert after is not None and not set(after.tolist()) & set(first.tolist())
    assert tracker.stats.tracks == 18 and tracker.stats.frames == 3
