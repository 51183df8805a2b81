"""Composition, ranking, top-k and reason codes of the selection."""

import numpy as np
import pytest
from stack_helpers import BOX, cameras, in_camera, stack_3x3x2, up_from_imu

from jenga_stream.selection.select import SelectionConfig, select

TOP_CORNERS = [9, 11, 15, 17]


@pytest.fixture
def scene() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    world, _ = stack_3x3x2()
    world = world.copy()
    world[TOP_CORNERS[1], 2, 3] += 0.01  # one corner sits a little higher: the best pick
    world_from_cam = cameras()[1]
    est = in_camera(world_from_cam, world)
    ratios = np.where(np.arange(18) >= 9, 0.95, 0.3)  # the lower layer is mostly hidden
    return est, ratios, up_from_imu(world_from_cam)


#: select's own keyword arguments; every other keyword of ``run`` is a config field
SELECT_KW = frozenset({"confidence", "n_inliers", "scores"})


def run(est, ratios, up, **kw):
    given = {k: kw.pop(k) for k in SELECT_KW & kw.keys()}
    return select(est[:, :3, :3], est[:, :3, 3], ratios, up, BOX, SelectionConfig(**kw), **given)


def test_default_picks_the_highest_graspable_and_explains_the_rest(scene) -> None:
    est, ratios, up = scene
    ratios = ratios.copy()
    ratios[TOP_CORNERS[2]] = 0.5  # a top corner partly occluded
    s = run(est, ratios, up, steps=("vision", "structural"), k=1)
    assert s.picks.tolist() == [TOP_CORNERS[1]]
    assert s.mode == "full" and s.unavailable == ()
    assert s.reasons[TOP_CORNERS[1]] == ""
    assert s.reasons[TOP_CORNERS[2]] == "occluded"
    assert s.reasons[TOP_CORNERS[0]] == "not_top_k"
    assert s.reasons[13] == "blocked"  # top middle
    assert all(s.reasons[i] == "occluded" for i in range(9))  # vision runs first
    assert set(s.masks) == {"vision", "structural"}
    assert s.masks["structural"][TOP_CORNERS].all() and not s.masks["structural"][13]
    # top-3: the three unoccluded top corners, highest first
    s3 = run(est, ratios, up, steps=("vision", "structural"), k=3)
    assert s3.picks[0] == TOP_CORNERS[1]
    assert sorted(s3.picks.tolist()) == sorted([TOP_CORNERS[i] for i in (0, 1, 3)])


def test_the_order_of_the_candidates_does_not_matter(scene) -> None:
    est, ratios, up = scene
    a = run(est, ratios, up, steps=("vision", "structural"), k=3)
    perm = np.random.default_rng(0).permutation(18)
    b = run(est[perm], ratios[perm], up, steps=("vision", "structural"), k=3)
    assert perm[b.picks].tolist() == a.picks.tolist()


def test_without_gravity_the_height_steps_say_so_and_vision_still_runs(scene) -> None:
    est, ratios, _ = scene
    ratios = ratios.copy()
    ratios[4] = 0.99  # the most visible brick is in the lower layer
    s = run(est, ratios, None, steps=("vision", "top_layer", "structural"), k=1)
    assert s.mode == "vision_only"
    assert [u.split(":")[0] for u in s.unavailable] == ["top_layer", "structural"]
    assert set(s.masks) == {"vision"}
    assert np.isnan(s.heights).all()
    assert s.picks.tolist() == [4]  # ranked by visibility


def test_paper_literal_order_can_return_nothing(scene) -> None:
    est, ratios, up = scene
    ratios = ratios.copy()
    ratios[TOP_CORNERS[1]] = 0.4  # the highest brick is occluded
    literal = run(est, ratios, up, steps=("height_topk", "vision"), prefilter_k=1)
    assert literal.picks.size == 0
    assert literal.reasons[TOP_CORNERS[1]] == "occluded"
    assert literal.reasons[TOP_CORNERS[0]] == "not_top_k"
    filtered = run(est, ratios, up, steps=("vision",))
    assert filtered.picks.size == 1 and filtered.picks[0] != TOP_CORNERS[1]


def test_top_layer_and_confidence_steps(scene) -> None:
    est, ratios, up = scene
    ratios = np.full(18, 0.95)
    s = run(est, ratios, up, steps=("top_layer",), k=18)
    assert sorted(s.picks.tolist()) == list(range(9, 18))
    assert all(s.reasons[i] == "low_layer" for i in range(9))
    conf = np.linspace(0, 1, 18)
    c = select(
        est[:, :3, :3],
        est[:, :3, 3],
        ratios,
        up,
        BOX,
        SelectionConfig(steps=("confidence",), min_pose_conf=0.5, k=18),
        confidence=conf,
    )
    assert set(c.picks.tolist()) == set(np.flatnonzero(conf >= 0.5).tolist())
    assert c.reasons[0] == "uncertain_pose"


def test_invalid_poses_are_no_pose_and_never_picked(scene) -> None:
    est, ratios, up = scene
    est = est.copy()
    est[TOP_CORNERS[1], :3, 3] = np.nan
    valid = np.ones(18, bool)
    valid[TOP_CORNERS[3]] = False
    s = select(
        est[:, :3, :3],
        est[:, :3, 3],
        ratios,
        up,
        BOX,
        SelectionConfig(steps=("vision", "structural"), k=4),
        valid=valid,
    )
    assert s.reasons[TOP_CORNERS[1]] == "no_pose" and s.reasons[TOP_CORNERS[3]] == "no_pose"
    assert TOP_CORNERS[1] not in s.picks and TOP_CORNERS[3] not in s.picks


def test_unknown_step_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown selection step"):
        SelectionConfig(steps=("vision", "magic"))


def test_a_weak_pose_is_rejected_first_and_blocks_nobody(scene) -> None:
    """A pose with few PnP inliers floating right above the best top brick: counted, it
    is the highest candidate and blocks that brick; as a weak pose it is neither."""
    est, ratios, up = scene
    world, _ = stack_3x3x2()
    world_from_cam = cameras()[1]
    floater = world[TOP_CORNERS[1]].copy()
    floater[2, 3] += 0.01 + BOX.extents[2] + 0.002  # one layer above the raised corner
    est = np.concatenate([est, in_camera(world_from_cam, floater[None])])
    ratios = np.append(ratios, 0.95)
    inliers = np.full(19, 400)
    inliers[18] = 20
    cfg = SelectionConfig(steps=("vision", "structural"), k=1, min_inliers=150)
    args = (est[:, :3, :3], est[:, :3, 3], ratios, up, BOX, cfg)
    trusting = select(*args)
    assert trusting.picks.tolist() == [18]
    assert trusting.reasons[TOP_CORNERS[1]] == "blocked"
    s = select(*args, n_inliers=inliers)
    assert s.picks.tolist() == [TOP_CORNERS[1]]
    assert s.reasons[18] == "weak_pose"
    # the threshold is the config's: at 0 the floater is trusted again
    s0 = select(*args[:-1], SelectionConfig(steps=cfg.steps, k=1, min_inliers=0), n_inliers=inliers)
    assert s0.picks.tolist() == [18]
    with pytest.raises(ValueError, match="min_inliers"):
        SelectionConfig(min_inliers=-1)


def test_a_contradicted_pose_is_no_hypothesis(scene) -> None:
    """The same floater, with plenty of inliers but a silhouette that lies on a farther
    brick's visible mask: above ``max_contradicted`` it is a "contradicted_pose" and
    blocks nobody; unmeasured (NaN) shares and the limit 1 (off) reject nothing."""
    est, ratios, up = scene
    world, _ = stack_3x3x2()
    floater = world[TOP_CORNERS[1]].copy()
    floater[2, 3] += 0.01 + BOX.extents[2] + 0.002
    est = np.concatenate([est, in_camera(cameras()[1], floater[None])])
    ratios = np.append(ratios, 0.95)
    share = np.zeros(19)
    share[18] = 0.4
    cfg = SelectionConfig(steps=("vision", "structural"), k=1, max_contradicted=0.2)
    args = (est[:, :3, :3], est[:, :3, 3], ratios, up, BOX, cfg)
    s = select(*args, contradicted=share)
    assert s.picks.tolist() == [TOP_CORNERS[1]]
    assert s.reasons[18] == "contradicted_pose"
    assert select(*args, contradicted=np.where(share > 0, np.nan, 0.0)).picks.tolist() == [18]
    off = SelectionConfig(steps=cfg.steps, k=1, max_contradicted=1.0)
    assert select(*args[:-1], off, contradicted=share).picks.tolist() == [18]
    with pytest.raises(ValueError, match="max_contradicted"):
        SelectionConfig(max_contradicted=1.5)
    # a pose that misfits its own mask: "misfit_pose"
    misfit = SelectionConfig(steps=cfg.steps, k=1, max_unexplained=0.1)
    s = select(*args[:-1], misfit, unexplained=share)
    assert s.picks.tolist() == [TOP_CORNERS[1]] and s.reasons[18] == "misfit_pose"


def test_the_fallback_thresholds_apply_only_when_nothing_passes(scene) -> None:
    est, ratios, up = scene
    strict = dict(steps=("vision", "structural"), eps_vis=0.9)
    # every top corner a little occluded: nothing passes 0.9, two corners pass 0.8
    dim = ratios.copy()
    dim[TOP_CORNERS] = [0.85, 0.82, 0.7, 0.6]
    assert run(est, dim, up, **strict).picks.size == 0
    fb = run(est, dim, up, **strict, eps_vis_fallback=(0.8, 0.5))
    assert fb.eps_vis_used == 0.8
    assert fb.picks.size == 1 and fb.picks[0] in TOP_CORNERS[:2]
    assert {fb.reasons[i] for i in TOP_CORNERS[:2]} == {"", "not_top_k"}
    assert fb.reasons[TOP_CORNERS[2]] == fb.reasons[TOP_CORNERS[3]] == "occluded"
    # the next rung when the first still leaves nothing
    dim[TOP_CORNERS] = [0.7, 0.6, 0.55, 0.4]
    lower = run(est, dim, up, **strict, eps_vis_fallback=(0.8, 0.5))
    assert lower.eps_vis_used == 0.5 and lower.picks.size == 1
    assert lower.reasons[TOP_CORNERS[3]] == "occluded"
    # a frame with a pick at eps_vis keeps exactly its selection
    plain = run(est, ratios, up, **strict, k=3)
    with_fb = run(est, ratios, up, **strict, k=3, eps_vis_fallback=(0.8, 0.5))
    assert with_fb.picks.tolist() == plain.picks.tolist()
    assert with_fb.reasons == plain.reasons and with_fb.eps_vis_used == 0.9
    # nothing at any rung: no pick, the last threshold tried reported
    dim[TOP_CORNERS] = 0.1
    none = run(est, dim, up, **strict, eps_vis_fallback=(0.8, 0.5))
    assert none.picks.size == 0 and none.eps_vis_used == 0.5


@pytest.mark.parametrize("ladder", [(0.9,), (0.95,), (0.7, 0.8), (0.8, 0.8)])
def test_a_fallback_ladder_must_descend(ladder) -> None:
    with pytest.raises(ValueError, match="eps_vis_fallback must descend"):
        SelectionConfig(eps_vis=0.9, eps_vis_fallback=ladder)


def test_the_top_tier_is_ranked_by_its_key_and_the_rest_by_height(scene) -> None:
    est, ratios, up = scene
    ratios = ratios.copy()
    ratios[TOP_CORNERS[3]] = 0.99  # the clearest view of the top layer's corners
    scores = np.full(18, 0.5)
    scores[TOP_CORNERS[2]] = 0.9
    by_height = run(est, ratios, up, steps=("vision", "structural"), k=4, tier_m=0.0)
    assert by_height.picks[0] == TOP_CORNERS[1]  # 10 mm above the rest
    kw = dict(steps=("vision", "structural"), k=4, tier_m=0.035)
    vis = run(est, ratios, up, tier_key="visibility", **kw)
    assert vis.picks[0] == TOP_CORNERS[3]
    det = run(est, ratios, up, tier_key="detector", scores=scores, **kw)
    assert det.picks[0] == TOP_CORNERS[2]
    # equal keys keep the height order; the same picks, only ranked otherwise
    assert sorted(det.picks.tolist()) == sorted(by_height.picks.tolist())
    rest = [p for p in by_height.picks.tolist() if p != TOP_CORNERS[2]]
    assert det.picks[1:].tolist() == rest
    # 10 mm is below a tier of 5 mm: the higher corner stays first
    thin = run(est, ratios, up, tier_key="visibility", **(kw | {"tier_m": 0.005}))
    assert thin.picks[0] == TOP_CORNERS[1]


def test_a_tier_below_the_top_follows_by_height(scene) -> None:
    est, ratios, up = scene
    est = est.copy()
    ratios = ratios.copy()
    ratios[TOP_CORNERS[0]] = 0.99
    # the highest corner 60 mm up: the others are out of its 35 mm tier
    est[TOP_CORNERS[1], :3, 3] += 0.06 * up
    s = run(est, ratios, up, steps=("vision",), k=3, tier_m=0.035, tier_key="visibility")
    assert s.picks[0] == TOP_CORNERS[1]
    by_height = run(est, ratios, up, steps=("vision",), k=3, tier_m=0.0)
    assert s.picks.tolist() == by_height.picks.tolist()
    # a deeper tier takes the clearest corner in, and it comes first
    deep = run(est, ratios, up, steps=("vision",), k=3, tier_m=0.07, tier_key="visibility")
    assert deep.picks[0] == TOP_CORNERS[0]


def test_the_axis_key_prefers_the_brick_nearest_the_optical_axis(scene) -> None:
    est, ratios, up = scene
    s = run(est, ratios, up, steps=("vision", "structural"), k=4, tier_m=0.035, tier_key="axis")
    t = est[s.picks, :3, 3]
    off = np.hypot(t[:, 0], t[:, 1]) / t[:, 2]
    assert (np.diff(off) >= 0).all()


def test_a_tier_key_without_its_values_is_refused(scene) -> None:
    est, ratios, up = scene
    with pytest.raises(ValueError, match="detector's scores"):
        run(est, ratios, up, steps=("vision",), tier_m=0.035, tier_key="detector")
    with pytest.raises(ValueError, match="unknown tier_key"):
        SelectionConfig(tier_key="colour")
    with pytest.raises(ValueError, match="tier_m"):
        SelectionConfig(tier_m=-0.01)


def test_a_short_key_is_refused_and_a_nan_key_ranks_last(scene) -> None:
    est, ratios, up = scene
    cfg = dict(steps=("vision", "structural"), k=18, tier_m=0.035, tier_key="detector")
    scores = np.full(18, 0.5)
    scores[TOP_CORNERS[3]] = 0.9
    scores[TOP_CORNERS[1]] = np.nan  # the highest corner: no score, so last of the tier
    s = run(est, ratios, up, scores=scores, **cfg)
    assert TOP_CORNERS[1] in s.picks  # still a survivor
    assert s.picks[0] == TOP_CORNERS[3] and s.picks[-1] == TOP_CORNERS[1]
    with pytest.raises(ValueError, match="3 values for 18 candidates"):
        run(est, ratios, up, scores=scores[:3], **cfg)


def test_the_axis_key_puts_a_pose_behind_the_camera_last() -> None:
    from jenga_stream.selection.select import off_axis

    t = np.array([[0.0, 0.0, 1.0], [0.3, 0.0, 1.0], [0.0, 0.0, -1.0], [0.1, 0.0, 0.0]])
    a = off_axis(t)
    assert a[0] == 0.0 and 0 < a[1] < a[3] < a[2]
    assert np.isclose(a[2], np.pi) and np.isclose(a[3], np.pi / 2)


def test_an_isolated_pose_is_a_last_resort_and_blocks_nobody(scene) -> None:
    """A pose 40 mm above the best top brick, touching nothing: without the rule it is the
    highest and blocks that brick; with it, neither, unless nothing else survives."""
    est, ratios, up = scene
    world, _ = stack_3x3x2()
    world_from_cam = cameras()[1]
    floater = world[TOP_CORNERS[1]].copy()
    floater[2, 3] += 0.01 + BOX.extents[2] + 0.04
    est = np.concatenate([est, in_camera(world_from_cam, floater[None])])
    ratios = np.append(ratios, 0.95)
    steps = ("vision", "structural")
    off = run(est, ratios, up, steps=steps, isolation_m=0.0)
    assert off.picks.tolist() == [18] and off.reasons[TOP_CORNERS[1]] == "blocked"
    s = run(est, ratios, up, steps=steps, isolation_m=0.03)
    assert s.picks.tolist() == [TOP_CORNERS[1]]
    assert s.reasons[18] == "isolated_pose"
    assert run(est, ratios, up, steps=steps, isolation_m=0.05).picks.tolist() == [18]  # within
    # every other candidate occluded: the isolated pose is the pick after all
    hidden = np.where(np.arange(19) == 18, 0.95, 0.3)
    last = run(est, hidden, up, steps=steps, isolation_m=0.03)
    assert last.picks.tolist() == [18] and last.reasons[18] == ""
    assert last.reasons[TOP_CORNERS[1]] == "occluded"
    with pytest.raises(ValueError, match="isolation_m"):
        SelectionConfig(isolation_m=-0.01)


def test_an_isolated_pose_keeps_its_place_on_the_visibility_ladder(scene) -> None:
    """The isolated pose is visible, the top corners only at 0.5: it stays the pick at
    0.9 with or without a fallback (a frame with a pick at eps_vis keeps it); for top-k
    it never fills a slot while another pose survives; without gravity it is held back
    from the visibility ranking too."""
    est, ratios, up = scene
    world, _ = stack_3x3x2()
    floater = world[TOP_CORNERS[1]].copy()
    floater[2, 3] += 0.01 + BOX.extents[2] + 0.04
    est = np.concatenate([est, in_camera(cameras()[1], floater[None])])
    dim = np.append(np.where(np.isin(np.arange(18), TOP_CORNERS), 0.6, 0.3), 0.97)
    steps = ("vision", "structural")
    strict = run(est, dim, up, steps=steps, isolation_m=0.03)
    ladder = run(est, dim, up, steps=steps, isolation_m=0.03, eps_vis_fallback=(0.5,))
    assert strict.picks.tolist() == ladder.picks.tolist() == [18]
    assert ladder.eps_vis_used == 0.9 and ladder.relaxed_to is None
    # the corners visible: three picks asked, the isolated pose in none of them
    ratios = np.append(ratios, 0.97)
    top3 = run(est, ratios, up, steps=steps, isolation_m=0.03, k=3)
    assert len(top3.picks) == 3 and 18 not in top3.picks.tolist()
    assert top3.reasons[18] == "isolated_pose"
    blind = run(est, ratios, None, steps=steps, isolation_m=0.03)
    assert blind.mode == "vision_only" and blind.picks.tolist() != [18]
    assert blind.reasons[18] == "isolated_pose"
    assert run(est, ratios, None, steps=steps, isolation_m=0.0).picks.tolist() == [18]


def test_a_second_pose_of_a_picked_brick_never_fills_a_pick(scene) -> None:
    """A second detection of the best brick, its pose 15 mm aside and 4 mm lower: ranked
    second by height, it would take the second of three picks; as a duplicate it takes
    none, the three picks are three bricks and the first pick does not move."""
    est, ratios, up = scene
    twin = est[TOP_CORNERS[1]].copy()
    world_from_cam = cameras()[1]
    world_twin = world_from_cam @ twin
    world_twin[:3, 3] += [0.015, 0.0, -0.004]
    est = np.concatenate([est, in_camera(world_from_cam, world_twin[None])])
    ratios = np.append(ratios, 0.95)
    steps = ("vision", "structural")
    kept = run(est, ratios, up, steps=steps, k=3, duplicate_overlap=0.0)
    assert kept.picks[:2].tolist() == [TOP_CORNERS[1], 18]
    s = run(est, ratios, up, steps=steps, k=3)
    assert s.picks[0] == TOP_CORNERS[1] and 18 not in s.picks.tolist()
    assert sorted(s.picks.tolist()) == sorted(TOP_CORNERS[i] for i in (0, 1, 3))
    assert s.reasons[18] == "duplicate_pose"
    one = run(est, ratios, up, steps=steps, k=1)
    assert one.picks.tolist() == kept.picks[:1].tolist()
    # without gravity, ranked by visibility: the better-seen pose of the brick stays
    ratios[18] = 0.99
    blind = run(est, ratios, None, steps=steps, k=2)
    assert blind.picks[0] == 18 and blind.reasons[TOP_CORNERS[1]] == "duplicate_pose"
    with pytest.raises(ValueError, match="duplicate_overlap"):
        SelectionConfig(duplicate_overlap=1.5)
