"""The posts, cage and lid teachers (dualcl.policies.scripted.WallPostsPolicy, CentralCagePolicy,
LidPolicy) and `dualcl distill` (DAgger)."""
import math
from pathlib import Path

import pytest
import torch

from dualcl.env.profiles import WorldConfig
from dualcl.env.pursuit import OBS_LAYOUT, EnvConfig, PursuitEvasionEnv
from dualcl.env.task import TaskBatch
from dualcl.eval.evaluate import evaluate
from dualcl.env.scenarios import sampler_for
from dualcl.policies.registry import SHIPPED_DIR, SHIPPED_POLICIES, resolve_policy
from dualcl.policies.scripted import CentralCagePolicy, LidPolicy, WallPostsPolicy
from dualcl.sim.geometry import ARENA_RADIUS
from dualcl.policies.checkpoint import load_checkpoint, load_policy
from dualcl.train.distill import (CSV_NAME, DistillConfig, MixedTeacher, SharedSampler, build_sampler, build_teacher,
                                  central_tower_layout, distill, low_central_sampler, open_layout)

Z = 0.6
SHIPPED = SHIPPED_DIR / SHIPPED_POLICIES["dualcl"]


def observe(drones, evader, obstacles=()):
    env = PursuitEvasionEnv(1, EnvConfig(world=WorldConfig("paper")))
    obs, _ = env.reset(TaskBatch.single(drones, evader, obstacles, evader_speed=0.0))
    return obs


def test_posts_roles_chaser_is_nearest_and_each_post_is_held_once():
    # Posts (100 deg spacing, ring 0.65 m) at azimuths 0, 100, 200 deg. Drone 2 is nearest the evader
    # (0.1 m); drone 0 sits on post 0 (0.65, 0), drone 1 near post 1, drone 3 near post 2, so the
    # cheapest assignment is the obvious one whatever order the drones are listed in.
    ring = ARENA_RADIUS - 0.25
    post = [(ring * math.cos(math.radians(a)), ring * math.sin(math.radians(a))) for a in (0, 100, 200)]
    drones = [[post[0][0], post[0][1], Z], [post[1][0] + 0.05, post[1][1], Z], [0.1, -0.5, Z],
              [post[2][0], post[2][1] - 0.05, Z]]
    is_chaser, target = WallPostsPolicy().roles(observe(drones, [0.2, -0.5, Z]))
    assert is_chaser[0].tolist() == [False, False, True, False]
    for drone, k in ((0, 0), (1, 1), (3, 2)):  # float32 post positions ~1 m (ulp 1.2e-7): 1e-5 is loose
        assert target[0, drone].tolist() == pytest.approx(list(post[k]), abs=1e-5)


def test_posts_policy_flies_to_its_post_and_the_chaser_to_the_evader():
    policy = WallPostsPolicy()
    drones = [[0.0, 0.0, Z], [-0.3, 0.3, Z], [0.4, -0.4, Z], [-0.3, -0.3, Z]]
    obs = observe(drones, [0.5, -0.5, Z])
    is_chaser, target = policy.roles(obs)
    assert is_chaser[0].tolist() == [False, False, True, False]
    # the chaser flies straight at the evader (no obstacle, and over 0.15 m from the wall: no push)
    v = policy.chase.desired_velocity(obs)[0, 2]  # a float32 unit vector (ulp 6e-8 of 1): 1e-4 is loose
    assert v.tolist() == pytest.approx([1 / math.sqrt(2), -1 / math.sqrt(2), 0.0], abs=1e-4)
    # the three post holders' posts are distinct
    held = {tuple(round(c, 4) for c in target[0, d].tolist()) for d in (0, 1, 3)}
    assert len(held) == 3


def test_assigned_posts_keep_their_holders_when_the_evader_comes_near_one():
    # Drones 0, 1, 3 on posts 0, 1, 2; drone 2 off every post at the centre. The evader is 0.1 m from
    # drone 0 (on post 0): "nearest" makes drone 0 the chaser (its post is left open), "unassigned"
    # keeps drone 0 on post 0 and sends drone 2, the one no post goes to, after the evader.
    ring = ARENA_RADIUS - 0.25
    post = [(ring * math.cos(math.radians(a)), ring * math.sin(math.radians(a))) for a in (0, 100, 200)]
    drones = [[post[0][0], post[0][1], Z], [post[1][0], post[1][1], Z], [0.0, 0.05, Z], [post[2][0], post[2][1], Z]]
    obs = observe(drones, [post[0][0] - 0.1, post[0][1], Z])
    assert WallPostsPolicy(chaser="nearest").roles(obs)[0][0].tolist() == [True, False, False, False]
    is_chaser, target = WallPostsPolicy(chaser="unassigned").roles(obs)
    assert is_chaser[0].tolist() == [False, False, True, False]
    for drone, k in ((0, 0), (1, 1), (3, 2)):  # float32 positions ~1 m, as above
        assert target[0, drone].tolist() == pytest.approx(list(post[k]), abs=1e-5)
    assert resolve_policy("posts-assigned").chaser_rule == "unassigned"
    with pytest.raises(ValueError, match="'closest'"):
        WallPostsPolicy(chaser="closest")


@pytest.mark.slow
def test_assigned_posts_catch_more_at_the_target_than_the_nearest_chaser_rule():
    # Measured (AMD EPYC, paper world, obstacle-free training layouts, d_c 0.12, v_e 2.4, seed 7):
    # "unassigned" 0.73 / "nearest" 0.28 over these 100 episodes (0.715 / 0.335 over 200); the
    # bounds are ~4 std (binomial, n = 100) from each.
    cfg = EnvConfig(world=WorldConfig("paper"))
    sampler = sampler_for("training:0", catch_radius=0.12, evader_speed=2.4, config=cfg)
    rate = {rule: evaluate(WallPostsPolicy(chaser=rule), sampler, episodes=100, seeds=(7,), config=cfg,
                           progress=False)["summary"]["capture_rate"]["mean"] for rule in ("nearest", "unassigned")}
    assert rate["unassigned"] >= 0.55
    assert rate["nearest"] <= 0.5


def test_posts_rejects_a_bad_geometry():
    with pytest.raises(ValueError, match="wall_gap"):
        WallPostsPolicy(wall_gap=-0.1)
    with pytest.raises(ValueError, match="spacing_deg"):
        WallPostsPolicy(spacing_deg=270)


@pytest.mark.slow
def test_posts_catches_in_the_open_arena_where_a_lone_chaser_does_not():
    # Measured (AMD EPYC, 200 episodes, seed 7, paper world, d_c 0.198, v_e 2.4): posts 0.890, and the
    # DualCL policy 0.160 / every heuristic ~0 there; 100 episodes here, so a margin of ~3 std.
    cfg = EnvConfig(world=WorldConfig("paper"))
    sampler = sampler_for("training:0", catch_radius=0.198, evader_speed=2.4, config=cfg)
    posts = evaluate(WallPostsPolicy(), sampler, episodes=100, seeds=(7,), config=cfg, progress=False)
    chase = evaluate(resolve_policy("chase"), sampler, episodes=100, seeds=(7,), config=cfg, progress=False)
    assert posts["summary"]["capture_rate"]["mean"] >= 0.75
    assert chase["summary"]["capture_rate"]["mean"] <= 0.2


def test_open_layout_reads_the_obstacle_slots():
    assert open_layout(observe([[0.5, 0, Z], [0, 0.5, Z], [-0.5, 0, Z], [0, -0.5, Z]], [0.3, 0.3, Z])).all()
    with_tower = observe([[0.5, 0, Z], [0, 0.5, Z], [-0.5, 0, Z], [0, -0.5, Z]], [0.3, 0.3, Z], [(0.0, 0.0, 1.2)])
    assert not open_layout(with_tower).any()


@pytest.mark.skipif(not (SHIPPED / "checkpoint.pt").exists(), reason="shipped DualCL policy missing")
def test_mixed_teacher_is_the_source_where_there_are_obstacles_and_posts_where_there_are_none():
    source = load_policy(SHIPPED, deterministic=True)
    teacher = MixedTeacher(WallPostsPolicy(), source.actor)
    drones = [[0.5, 0, Z], [0, 0.5, Z], [-0.5, 0, Z], [0, -0.5, Z]]
    obstacle = observe(drones, [0.3, 0.3, Z], [(0.0, 0.0, 1.2)])
    empty = observe(drones, [0.3, 0.3, Z])
    assert torch.equal(teacher(obstacle), source(obstacle))
    assert torch.equal(teacher(empty), WallPostsPolicy()(empty))


def test_distill_config_names_the_bad_value(tmp_path):
    with pytest.raises(ValueError, match="rounds must be >= 1, got 0"):
        distill(DistillConfig(source="dualcl", rounds=0), tmp_path / "d")
    with pytest.raises(ValueError, match="catch_radius .* got -0.1"):
        distill(DistillConfig(source="dualcl", catch_radius=-0.1), tmp_path / "d")
    with pytest.raises(ValueError, match="teacher 'nobody'"):
        distill(DistillConfig(source="dualcl", teacher="nobody"), tmp_path / "d")
    with pytest.raises(FileNotFoundError, match="no-such-run"):
        distill(DistillConfig(source=str(tmp_path / "no-such-run")), tmp_path / "d")


@pytest.mark.slow
@pytest.mark.skipif(not (SHIPPED / "checkpoint.pt").exists(), reason="shipped DualCL policy missing")
def test_distill_writes_a_checkpoint_per_round_that_eval_and_init_from_read(tmp_path):
    out = tmp_path / "distilled"
    cfg = DistillConfig(source="dualcl", rounds=2, envs=4, epochs=1, eval_episodes=4, sample_every=50)
    rows = distill(cfg, out, progress=False)
    assert [r["round"] for r in rows] == [0, 1]
    # 4 envs x 4 drones x (800 / 50) kept steps per round, aggregated
    assert [r["samples"] for r in rows] == [256, 512]
    assert (out / CSV_NAME).read_text().count("\n") == 3
    tensors, meta = load_checkpoint(out)
    source, _ = load_checkpoint(SHIPPED)
    assert meta["distilled"]["round"]["round"] == 1 and meta["config"] == _["config"]
    assert "optimizer" not in tensors["learner"]
    assert torch.equal(tensors["learner"]["critic"]["net.0.weight"], source["learner"]["critic"]["net.0.weight"])
    changed = tensors["learner"]["actor"]["net.0.weight"] - source["learner"]["actor"]["net.0.weight"]
    assert changed.abs().max() > 0
    assert torch.equal(tensors["learner"]["actor"]["log_std"], source["learner"]["actor"]["log_std"])  # only the mean is fitted
    assert load_policy(out)(observe([[0.5, 0, Z], [0, 0.5, Z], [-0.5, 0, Z], [0, -0.5, Z]], [0.3, 0.3, Z])).shape == (1, 4, 4)
    with pytest.raises(ValueError, match="already holds a checkpoint"):
        distill(cfg, out, progress=False)


def test_cage_roles_two_gates_and_the_drone_nearer_the_corner_blocks():
    # Evader at azimuth 0 (r 0.6, z 0.3: below mid-height, so the wall-floor corner). Drones at azimuths
    # -30 and -60 deg (ccw angles to the evader 30 and 60 deg: they come counter-clockwise) and +40, +90
    # deg (ccw angles 320, 270: clockwise). In each gate the one nearer the corner (r 0.9, z 0) blocks:
    # -30 deg at (0.8, 0.2) against -60 deg at (0.5, 0.9); +40 deg at (0.5, 1.0) against +90 at (0.85, 0.1).
    pol = lambda r, a, z: [r * math.cos(math.radians(a)), r * math.sin(math.radians(a)), z]  # noqa: E731
    drones = [pol(0.8, -30, 0.2), pol(0.5, -60, 0.9), pol(0.5, 40, 1.0), pol(0.85, 90, 0.1)]
    obs = observe(drones, pol(0.6, 0, 0.3), [(0.0, 0.0, 1.2)])
    ccw, blocker, lead_by = CentralCagePolicy().roles(obs)
    assert ccw[0].tolist() == [True, True, False, False]
    assert blocker[0].tolist() == [True, False, False, True]
    # the drone ahead in its gate leads its partner by the arc between them, measured at its own radius:
    # -30 deg leads -60 deg by 30 deg at r 0.8; +40 deg leads +90 deg by 50 deg at r 0.5 (float32 atan2 and
    # radii of ~1 m: a few ulps, 1e-7; 1e-4 is loose)
    assert lead_by[0].tolist() == pytest.approx([0.8 * math.radians(30), 0.0, 0.5 * math.radians(50), 0.0], abs=1e-4)


def test_cage_rejects_a_bad_value():
    for name in ("blocker_arc", "pusher_offset", "gain", "wait_arc"):
        with pytest.raises(ValueError, match=f"{name} must be > 0, got -1"):
            CentralCagePolicy(**{name: -1})


@pytest.mark.slow
def test_cage_catches_round_a_lone_central_tower_where_chase_and_posts_do_not():
    # Measured (AMD EPYC, paper world, 1-Central Tower, d_c 0.198, v_e 2.4): cage 0.998 (0.002) over
    # 3 x 500 episodes; chase 0.020, posts (6, 12) 0.035 (200 episodes, docs/results/central-tower-teams.json).
    cfg = EnvConfig(world=WorldConfig("paper"))
    sampler = sampler_for("1-central-tower", catch_radius=0.198, evader_speed=2.4, config=cfg)
    cage = evaluate(CentralCagePolicy(), sampler, episodes=60, seeds=(7,), config=cfg, progress=False)
    chase = evaluate(resolve_policy("chase"), sampler, episodes=60, seeds=(7,), config=cfg, progress=False)
    assert cage["summary"]["capture_rate"]["mean"] >= 0.9
    assert chase["summary"]["capture_rate"]["mean"] <= 0.2


def test_central_tower_layout_is_one_tall_cylinder_in_the_centre_alone():
    drones = [[0.5, 0.2, Z], [0.0, 0.5, Z], [-0.2, 0.3, Z], [0.0, -0.5, Z]]
    assert central_tower_layout(observe(drones, [0.6, 0.3, Z], [(0.0, 0.0, 1.2)])).all()
    assert not central_tower_layout(observe(drones, [0.6, 0.3, Z], [(0.0, 0.0, 0.6)])).any()  # low: flown over
    assert not central_tower_layout(observe([[0.2, -0.3, Z]] + drones[1:], [-0.3, 0.3, Z], [(0.6, 0.0, 1.2)])).any()
    assert not central_tower_layout(observe(drones, [0.6, 0.3, Z], [(0.0, 0.0, 1.2), (-0.6, 0.0, 1.2)])).any()
    assert not central_tower_layout(observe(drones, [0.6, 0.3, Z])).any()


@pytest.mark.skipif(not (SHIPPED / "checkpoint.pt").exists(), reason="shipped DualCL policy missing")
def test_mixed_teacher_takes_the_central_teacher_only_round_a_lone_central_tower():
    source = load_policy(SHIPPED, deterministic=True)
    teacher = MixedTeacher(WallPostsPolicy(), source.actor, central_teacher=CentralCagePolicy())
    drones = [[0.5, 0.2, Z], [0.0, 0.5, Z], [-0.2, 0.3, Z], [0.0, -0.5, Z]]
    central = observe(drones, [0.6, 0.3, Z], [(0.0, 0.0, 1.2)])
    two = observe(drones, [0.6, 0.3, Z], [(0.0, 0.0, 1.2), (-0.6, 0.0, 1.2)])
    empty = observe(drones, [0.6, 0.3, Z])
    assert torch.equal(teacher(central), CentralCagePolicy()(central))
    assert torch.equal(teacher(two), source(two))
    assert torch.equal(teacher(empty), WallPostsPolicy()(empty))


def test_shared_sampler_takes_its_share_from_the_extra_sampler():
    cfg = EnvConfig(world=WorldConfig("paper"))
    base = sampler_for("training:0", catch_radius=0.198, config=cfg)
    extra = sampler_for("1-central-tower", catch_radius=0.198, config=cfg)
    tasks = SharedSampler(base, extra, 0.25).sample(40, torch.Generator().manual_seed(0))
    active = tasks.obstacle_active.sum(-1)
    assert active[:30].tolist() == [0] * 30 and active[30:].tolist() == [1] * 10
    with pytest.raises(ValueError, match="central_share must be in \\[0, 1\\), got 1.5"):
        distill(DistillConfig(source="dualcl", central_teacher="cage", central_share=1.5), Path("unused"))
    with pytest.raises(ValueError, match="central_share = 0.25 would play .*'1-central-tower', a test scenario"):
        distill(DistillConfig(source="dualcl", central_teacher="cage", central_share=0.25), Path("unused"))
    with pytest.raises(ValueError, match="central_teacher 'nobody'"):
        distill(DistillConfig(source="dualcl", central_teacher="nobody"), Path("unused"))


def test_extra_radius_share_plays_part_of_the_training_tasks_at_the_second_radius():
    # 40 tasks from the training distribution, half of them (20) at the extra d_c 0.12 after the 20 at
    # 0.198; a central teacher adds no share of its own (1-Central Tower is a test scenario)
    cfg = DistillConfig(source="dualcl", central_teacher="cage", extra_catch_radius=0.12)
    tasks = build_sampler(cfg, EnvConfig(world=WorldConfig("paper"))).sample(40, torch.Generator().manual_seed(0))
    # float32 radii against the decimal text: one rounding (6e-8 relative), inside the default rel 1e-6
    assert tasks.catch_radius.tolist() == pytest.approx([0.198] * 20 + [0.12] * 20)
    with pytest.raises(ValueError, match="extra_catch_radius .* got -0.12"):
        distill(DistillConfig(source="dualcl", extra_catch_radius=-0.12), Path("unused"))
    with pytest.raises(ValueError, match="extra_radius_share must be in \\[0, 1\\], got 2"):
        distill(DistillConfig(source="dualcl", extra_radius_share=2), Path("unused"))


@pytest.mark.skipif(not all((SHIPPED_DIR / SHIPPED_POLICIES[n] / "checkpoint.pt").exists() for n in ("dualcl", "dualcl-posts")),
                    reason="shipped policies missing")
def test_obstacle_source_labels_the_layouts_with_obstacles():
    drones = [[0.5, 0.2, Z], [0.0, 0.5, Z], [-0.2, 0.3, Z], [0.0, -0.5, Z]]
    two = observe(drones, [0.6, 0.3, Z], [(0.0, 0.0, 1.2), (-0.6, 0.0, 1.2)])
    empty = observe(drones, [0.6, 0.3, Z])
    source, other = resolve_policy("dualcl"), resolve_policy("dualcl-posts")
    teacher = build_teacher(DistillConfig(source="dualcl", teacher="posts-assigned", obstacle_source="dualcl-posts"), source)
    assert torch.equal(teacher(two), other.actor.mean(two).float())
    assert not torch.equal(teacher(two), source.actor.mean(two).float())
    assert torch.equal(teacher(empty), WallPostsPolicy(chaser="unassigned")(empty))
    with pytest.raises(ValueError, match="obstacle_source 'chase' is not a trained MAPPO actor"):
        build_teacher(DistillConfig(source="dualcl", obstacle_source="chase"), source)


# ---------------------------------------------------------------------- the lid
LID_POSTS = [(0.8 * math.cos(math.radians(a)), 0.8 * math.sin(math.radians(a))) for a in (0, 120, 240)]


def test_lid_posts_fly_low_and_the_fourth_drone_climbs_then_comes_over_and_down_on_the_evader():
    # Drones 0, 1, 3 stand over the three posts (ring 0.8 m, azimuths 0 / 120 / 240 deg) at 0.25 m,
    # 0.05 m above the posts' 0.2 m: they descend at 0.05 / 0.1 x 1 m/s = 0.5 m/s. Drone 2 is off every
    # post, so it is the lid; the evader is at (0.3, 0, 0.6).
    policy, e = LidPolicy(), [0.3, 0.0, 0.6]
    posts = [[x, y, 0.25] for x, y in LID_POSTS]

    def lid_velocity(lid_pos):
        drones = [posts[0], posts[1], lid_pos, posts[2]]
        v = policy.desired_velocity(observe(drones, e))[0]  # float32 velocities <= 1 m/s: 1e-5 / 1e-4 are loose
        for d in (0, 1, 3):
            assert v[d].tolist() == pytest.approx([0.0, 0.0, -0.5], abs=1e-5)
        return v[2].tolist()

    # low (0.5 m < lid height 1.1 - 0.15) and not over the evader: straight up where it is, 1 m/s
    assert lid_velocity([0.0, 0.3, 0.5]) == pytest.approx([0.0, 0.0, 1.0], abs=1e-5)
    # high: to (evader xy, 1.1 m), from (0, 0.3, 1.0) along (0.3, -0.3, 0.1) / 0.436
    n = math.sqrt(0.3 ** 2 + 0.3 ** 2 + 0.1 ** 2)
    assert lid_velocity([0.0, 0.3, 1.0]) == pytest.approx([0.3 / n, -0.3 / n, 0.1 / n], abs=1e-4)
    # within 0.08 m of the evader's vertical: down on the evader, along (-0.02, 0, -0.4) / 0.4005
    n = math.hypot(0.02, 0.4)
    assert lid_velocity([0.32, 0.0, 1.0]) == pytest.approx([-0.02 / n, 0.0, -0.4 / n], abs=1e-4)


def test_lid_rejects_a_bad_geometry():
    with pytest.raises(ValueError, match="post_radius must be in \\(0, 0.9\\) m, got 1.2"):
        LidPolicy(post_radius=1.2)
    with pytest.raises(ValueError, match="lid_height"):
        LidPolicy(lid_height=1.5)
    with pytest.raises(ValueError, match="over must be > 0, got 0"):
        LidPolicy(over=0)


@pytest.mark.slow
def test_lid_catches_in_the_open_arena_at_the_target_more_than_posts_assigned():
    # Measured (AMD EPYC, paper world, obstacle-free training layouts, d_c 0.12, v_e 2.4, seed 7):
    # lid 0.983 over 300 episodes, posts-assigned 0.73 over these 100 (test above); bounds ~4 std away.
    cfg = EnvConfig(world=WorldConfig("paper"))
    sampler = sampler_for("training:0", catch_radius=0.12, evader_speed=2.4, config=cfg)
    rate = {name: evaluate(resolve_policy(name), sampler, episodes=100, seeds=(7,), config=cfg,
                           progress=False)["summary"]["capture_rate"]["mean"] for name in ("lid", "posts-assigned")}
    assert rate["lid"] >= 0.9
    assert rate["posts-assigned"] <= 0.88


@pytest.mark.slow
def test_lid_catches_over_a_lone_low_central_cylinder_where_the_cage_does_not():
    # Measured (AMD EPYC, paper world, one 0.6 m cylinder in the centre, d_c 0.198, v_e 2.4, seed 7):
    # lid 0.99 over 300 episodes; cage 0.041 (0.008) over 3 x 500 (CentralCagePolicy's docstring).
    cfg = EnvConfig(world=WorldConfig("paper"))
    sampler = low_central_sampler(0.198, 2.4)
    lid = evaluate(LidPolicy(), sampler, episodes=60, seeds=(7,), config=cfg, progress=False)
    cage = evaluate(CentralCagePolicy(), sampler, episodes=60, seeds=(7,), config=cfg, progress=False)
    assert lid["summary"]["capture_rate"]["mean"] >= 0.85
    assert cage["summary"]["capture_rate"]["mean"] <= 0.2


def test_low_central_layout_is_one_low_cylinder_in_the_centre_alone():
    drones = [[0.5, 0.2, Z], [0.0, 0.5, Z], [-0.2, 0.3, Z], [0.0, -0.5, Z]]
    low = lambda *obstacles: central_tower_layout(observe(drones, [0.6, 0.3, Z], obstacles), tall=False)  # noqa: E731
    assert low((0.0, 0.0, 0.6)).all()
    assert not low((0.0, 0.0, 1.2)).any()  # tall: the cage's layout
    assert not low((0.6, 0.0, 0.6)).any()  # low, but on a side cell
    assert not low((0.0, 0.0, 0.6), (-0.6, 0.0, 0.6)).any()
    assert not low().any()


@pytest.mark.skipif(not (SHIPPED / "checkpoint.pt").exists(), reason="shipped DualCL policy missing")
def test_mixed_teacher_takes_the_low_central_teacher_only_over_a_lone_low_central_cylinder():
    source = load_policy(SHIPPED, deterministic=True)
    teacher = MixedTeacher(WallPostsPolicy(), source.actor, central_teacher=CentralCagePolicy(),
                           low_central_teacher=LidPolicy())
    drones = [[0.5, 0.2, Z], [0.0, 0.5, Z], [-0.2, 0.3, Z], [0.0, -0.5, Z]]
    low = observe(drones, [0.6, 0.3, Z], [(0.0, 0.0, 0.6)])
    tall = observe(drones, [0.6, 0.3, Z], [(0.0, 0.0, 1.2)])
    side = observe(drones, [0.6, 0.3, Z], [(-0.6, 0.0, 0.6)])
    assert torch.equal(teacher(low), LidPolicy()(low))
    assert torch.equal(teacher(tall), CentralCagePolicy()(tall))
    assert torch.equal(teacher(side), source(side))


def test_low_central_share_is_of_the_whole_batch_and_the_shares_are_checked():
    # 40 tasks, low-central share 0.25: the last 10 over the low central cylinder, the 30 first from the
    # training distribution at d_c 0.198 (a central teacher adds no share: 1-Central Tower is a test scenario)
    cfg = DistillConfig(source="dualcl", central_teacher="cage", low_central_teacher="lid", low_central_share=0.25)
    tasks = build_sampler(cfg, EnvConfig(world=WorldConfig("paper"))).sample(40, torch.Generator().manual_seed(0))
    height = (tasks.obstacle_height * tasks.obstacle_active).amax(-1)
    assert tasks.obstacle_active[30:].sum(-1).tolist() == [1] * 10
    # float32 heights of the decimal text: one rounding, inside the default rel 1e-6
    assert height[30:].tolist() == pytest.approx([0.6] * 10)
    assert tasks.obstacle_xy[30:][tasks.obstacle_active[30:]].abs().max() == 0  # at the centre
    with pytest.raises(ValueError, match="low_central_share must be in \\[0, 1\\), got 1.0"):
        distill(DistillConfig(source="dualcl", low_central_share=1.0), Path("unused"))
    with pytest.raises(ValueError, match="low_central_teacher 'nobody'"):
        distill(DistillConfig(source="dualcl", low_central_teacher="nobody"), Path("unused"))


@pytest.mark.slow
def test_the_tight_cage_catches_round_the_lone_tower_at_the_target_where_the_default_does_not():
    # Measured (AMD EPYC, paper world, 1-Central Tower, d_c 0.12, v_e 2.4, seed 7): cage-tight 1.00 over
    # these 60 episodes (0.985 over 200), cage (blockers 0.2 m of arc short of the evader, beyond d_c)
    # 0.15 over these 60 (0.136 over 500 of seed 0)
    cfg = EnvConfig(world=WorldConfig("paper"))
    sampler = sampler_for("1-central-tower", catch_radius=0.12, evader_speed=2.4, config=cfg)
    rate = {name: evaluate(resolve_policy(name), sampler, episodes=60, seeds=(7,), config=cfg,
                           progress=False)["summary"]["capture_rate"]["mean"] for name in ("cage-tight", "cage")}
    assert rate["cage-tight"] >= 0.85
    assert rate["cage"] <= 0.4


def test_anchor_layouts_take_their_share_evenly_and_no_test_layout_is_taken(tmp_path):
    """Anchors are layout files of one's own: 50 tasks, anchor share 0.2: the last 10, 5 of a 4-obstacle
    file then 5 of a 5-obstacle one (counts the training distribution, 0-3 obstacles, never holds),
    all at catch_radius. A test scenario's name, or a file that repeats a test scenario's obstacles
    (here 5-Central Tower's in another order), is refused before any work."""
    from dualcl.env.scenario_specs import NAMED_SCENARIOS, Obstacle, ScenarioSpec, save_scenario_file
    from dualcl.sim.geometry import LOW_HEIGHT, TALL_HEIGHT
    four = ScenarioSpec("four-posts", tuple(Obstacle(x, y, LOW_HEIGHT) for x, y in
                                            ((0.6, 0.0), (-0.6, 0.0), (0.0, 0.6), (0.0, -0.6))))
    five = ScenarioSpec("five", four.obstacles + (Obstacle(0.0, 0.0, TALL_HEIGHT / 2),))
    copy = ScenarioSpec("my-layout", tuple(reversed(NAMED_SCENARIOS["5-central-tower"].obstacles)))
    for spec in (four, five, copy):
        save_scenario_file(spec, tmp_path / f"{spec.name}.yaml")
    files = (str(tmp_path / "four-posts.yaml"), str(tmp_path / "five.yaml"))
    cfg = DistillConfig(source="dualcl", anchor_scenarios=files, anchor_share=0.2)
    cfg.check()
    tasks = build_sampler(cfg, EnvConfig(world=WorldConfig("paper"))).sample(50, torch.Generator().manual_seed(0))
    count = tasks.obstacle_active.sum(-1)
    assert count[40:].tolist() == [4] * 5 + [5] * 5 and (count[:40] <= 3).all()
    assert tasks.catch_radius.tolist() == pytest.approx([0.198] * 50)  # float32 of 0.198: default rel 1e-6
    with pytest.raises(ValueError, match="anchor scenario '4-curve-search' is a test scenario"):
        distill(DistillConfig(source="dualcl", anchor_scenarios=("4-curve-search",)), Path("unused"))
    with pytest.raises(ValueError, match="my-layout.yaml repeats the test scenario '5-central-tower'"):
        distill(DistillConfig(source="dualcl", anchor_scenarios=(str(tmp_path / "my-layout.yaml"),)), Path("unused"))
    with pytest.raises(FileNotFoundError):
        distill(DistillConfig(source="dualcl", anchor_scenarios=("6-towers",)), Path("unused"))
    with pytest.raises(ValueError, match="anchor_share must be in \\[0, 1\\), got 1"):
        distill(DistillConfig(source="dualcl", anchor_scenarios=files, anchor_share=1), Path("unused"))