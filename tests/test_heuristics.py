"""Heuristic baselines: desired velocities on hand-computed cases, batching, weights files."""
import math

import pytest
import torch
import yaml

from dualcl.env.pursuit import OBS_LAYOUT, PursuitEvasionEnv
from dualcl.env.scenarios import TrainingTaskSampler, get_scenario
from dualcl.env.task import TaskBatch
from dualcl.policies.heuristics import (HEURISTIC_CLASSES, AngelaniPolicy, APFPolicy, JanosovPolicy,
                                        make_heuristic)
from dualcl.policies.registry import BUILTIN_POLICIES, resolve_policy
from dualcl.sim.dynamics import DT

Z = 0.6


def observe(drones, evader, obstacles=()):
    env = PursuitEvasionEnv(1)
    obs, _ = env.reset(TaskBatch.single(drones, evader, obstacles, evader_speed=0.0))
    return obs


def unit(*v):
    n = math.sqrt(sum(c * c for c in v))
    return [c / n for c in v]


def v_of(policy, obs, drone=0):
    return policy.desired_velocity(obs)[0, drone].tolist()


# ---------------------------------------------------------------------- chase
@pytest.mark.parametrize("cls", [JanosovPolicy, AngelaniPolicy, APFPolicy])
def test_pursuer_and_evader_on_the_x_axis_gives_plus_x(cls):
    # Other drones mirror-symmetric about the x axis (their y pushes cancel) or exactly at
    # d = 2 lambda = r_inter = 0.4 behind (no APF / Janosov term; Angelani pushes along +x).
    drones = [[-0.3, 0.0, Z], [-0.3, 0.5, Z], [-0.3, -0.5, Z], [-0.7, 0.0, Z]]
    v = v_of(cls(), observe(drones, [0.3, 0.0, Z]))  # (here and below) float32 unit vectors, ulps 6e-8: 1e-5 is loose
    assert v == pytest.approx([1.0, 0.0, 0.0], abs=1e-5)


# ---------------------------------------------------------------------- inter-drone terms
FAR = [[-0.5, 0.5, Z], [-0.5, -0.5, Z]]  # > 0.6 m from the pair below and clear of the wall


@pytest.mark.parametrize("d", [0.1, 0.2, 0.3])
def test_janosov_pair_closer_than_r_inter_repels_with_length_c_inter(d):
    # chase from (0, -d/2) to (0.5, 0) plus C_inter (0.5) * unit(away from the neighbour) = (0, -0.5)
    obs = observe([[0.0, -d / 2, Z], [0.0, d / 2, Z]] + FAR, [0.5, 0.0, Z])
    chase = unit(0.5, d / 2, 0.0)
    expected = unit(chase[0], chase[1] - 0.5, 0.0)  # float32 unit vectors (ulps 6e-8): 1e-5 is loose
    assert v_of(JanosovPolicy(), obs) == pytest.approx(expected, abs=1e-5)
    # symmetric for the partner
    assert v_of(JanosovPolicy(), obs, 1) == pytest.approx([expected[0], -expected[1], 0.0], abs=1e-5)
    # the normalised repulsion has length C_inter whatever the distance: doubling C_inter doubles it
    expected2 = unit(chase[0], chase[1] - 1.0, 0.0)
    assert v_of(JanosovPolicy(c_inter=1.0), obs) == pytest.approx(expected2, abs=1e-5)


def test_janosov_pair_beyond_r_inter_does_not_interact():
    obs = observe([[0.0, -0.25, Z], [0.0, 0.25, Z]] + FAR, [0.5, 0.0, Z])  # d = 0.5 > 0.4
    assert v_of(JanosovPolicy(), obs) == pytest.approx(unit(0.5, 0.25, 0.0), abs=1e-5)


def test_angelani_fermi_repulsion_magnitude():
    # r_f = d = 0.2 -> F = 1/2; sharp sigma so the far drones (>= 0.6 m) add ~exp(-40) only.
    obs = observe([[0.0, -0.1, Z], [0.0, 0.1, Z]] + FAR, [0.5, 0.0, Z])
    policy = AngelaniPolicy(r_f=0.2, sigma=0.01, repulsion_weight=0.25)
    chase = unit(0.5, 0.1, 0.0)  # float32 unit vector (ulps 6e-8): 1e-5 is loose
    assert v_of(policy, obs) == pytest.approx(unit(chase[0], chase[1] - 0.25 * 0.5, 0.0), abs=1e-5)
    # the documented Fermi shape with the reference sigma: F(0.2) = 1 / (1 + exp(-0.2 / 0.5))
    fermi = 1 / (1 + math.exp((0.2 - 0.4) / 0.5))
    two = observe([[0.0, -0.1, Z], [0.0, 0.1, Z], [-0.6, 0.55, 0.3], [-0.6, -0.55, 0.3]], [0.5, 0.0, Z])
    policy = AngelaniPolicy(sigma=0.5)
    v = v_of(policy, two)
    # the two far drones (mirror images about y = 0 at z = 0.3) push drone 0 along +x, +y and +z;
    # compute that push by hand too
    push = [0.0, -0.25 * fermi, 0.0]
    for other in ([-0.6, 0.55, 0.3], [-0.6, -0.55, 0.3]):
        rel = [0.0 - other[0], -0.1 - other[1], Z - other[2]]
        d = math.sqrt(sum(c * c for c in rel))
        f = 0.25 / (1 + math.exp((d - 0.4) / 0.5))
        push = [p + f * c / d for p, c in zip(push, rel)]
    assert v == pytest.approx(unit(*(c + p for c, p in zip(chase, push))), abs=1e-5)  # float32 unit vector


@pytest.mark.parametrize("d", [0.3, 0.4, 0.5])
def test_apf_interaction_sign_flips_at_two_lambda(d):
    # drone 0 chases straight along +x; only its partner at distance d (along +y) interacts
    lam = 0.2
    obs = observe([[-0.2, -d / 2, Z], [-0.2, d / 2, Z], [-0.6, -0.5, 0.2], [-0.6, 0.5, 1.0]],
                  [0.5, -d / 2, Z])
    policy = APFPolicy(lam=lam, inter_range=d + 0.01)
    k = 0.5 - lam / d  # along unit(x_1 - x_0) = +y: repulsion below 2 lambda, attraction above
    v = v_of(policy, obs)
    assert v == pytest.approx(unit(1.0, k, 0.0), abs=1e-5)
    assert math.copysign(1, v[1]) == math.copysign(1, d - 2 * lam) or d == 2 * lam


# ---------------------------------------------------------------------- boundaries
def test_wall_repulsion_points_inwards():
    # drone 0.1 m from the wall on +x, evader straight "up" the wall: chase (0, 1, 0),
    # wall push 2 * (0.15 - 0.1) / 0.15 along -x (a 0.05 m gap from float32 coordinates ~0.8, ulp 6e-8, over 0.15:
    # ~1e-6 relative; 1e-4 is loose)
    obs = observe([[0.8, 0.0, Z], [-0.5, 0.0, Z], [-0.2, -0.5, Z], [-0.2, 0.5, Z]], [0.8, 0.38, Z])
    v = v_of(JanosovPolicy(), obs)
    assert v == pytest.approx(unit(-2 * 0.05 / 0.15, 1.0, 0.0), abs=1e-4)


def test_obstacle_side_repulsion_points_away_from_the_axis():
    # tall tower at the origin (r 0.3); drone 0.1 m from its side on +x; push 2 * 0.1/0.2 = 1 along +x
    obs = observe([[0.4, 0.0, Z], [-0.6, 0.0, Z], [0.0, -0.6, Z], [0.0, 0.7, 0.3]], [0.4, 0.5, Z],
                  [(0.0, 0.0, 1.2)])
    for cls in (JanosovPolicy, AngelaniPolicy):  # float32 unit vectors (ulps 6e-8): 1e-5 is loose
        assert v_of(cls(repulsion_weight=0.0) if cls is AngelaniPolicy else cls(c_inter=0.0), obs) == \
            pytest.approx(unit(1.0, 1.0, 0.0), abs=1e-5)
    # APF's obstacle weight is mu
    assert v_of(APFPolicy(mu=4.0, inter_range=0.01), obs) == pytest.approx(unit(2.0, 1.0, 0.0), abs=1e-5)


def test_low_obstacle_top_repulsion_points_up():
    # drone 0.1 m above the top of a low obstacle (0.6 m): push 1 along +z; chase along -x
    obs = observe([[0.6, 0.0, 0.7], [-0.6, 0.0, Z], [0.0, -0.6, Z], [0.0, 0.6, Z]], [0.1, 0.0, 0.7],
                  [(0.6, 0.0, 0.6)])
    assert v_of(JanosovPolicy(c_inter=0.0), obs) == pytest.approx(unit(-1.0, 0.0, 1.0), abs=1e-5)


def test_floor_and_ceiling_repulsion():
    obs = observe([[0.0, 0.0, 0.05], [0.3, 0.0, 1.15], [-0.5, -0.3, Z], [-0.5, 0.3, Z]], [0.3, 0.0, 0.05])
    p = JanosovPolicy(c_inter=0.0)
    # floor: up (the push's 0.05 m gap from float32 heights, over 0.15: ~1e-6 relative; 1e-4 is loose)
    assert v_of(p, obs, 0) == pytest.approx(unit(1.0, 0.0, 2 * 0.10 / 0.15), abs=1e-4)
    # drone 1 at 0.05 below the ceiling chases straight down (1.1 m to go): ceiling push adds -z
    v1 = v_of(p, obs, 1)
    assert v1 == pytest.approx([0.0, 0.0, -1.0], abs=1e-5)


# ---------------------------------------------------------------------- batch properties
@pytest.mark.parametrize("name", sorted(HEURISTIC_CLASSES))
def test_outputs_finite_unit_speed_and_batch_consistent(name):
    g = torch.Generator().manual_seed(0)
    tasks = TaskBatch.cat([TrainingTaskSampler().sample(24, g), get_scenario("5-central-tower").sample(8, g)])
    env = PursuitEvasionEnv(tasks.num_envs)
    obs, _ = env.reset(tasks)
    obs[0, 0, OBS_LAYOUT["evader_rel_pos"]] = 0.0  # degenerate: on top of the evader
    obs[1, 1, OBS_LAYOUT["others_rel_pos"].start:OBS_LAYOUT["others_rel_pos"].start + 3] = 0.0  # on a teammate
    policy = make_heuristic(name, weights_file=None)
    v = policy.desired_velocity(obs)
    assert torch.isfinite(v).all()
    speed = torch.linalg.vector_norm(v, dim=-1)
    # float32 unit speeds: a few ulps of 1 (1.2e-7); 1e-5 is loose
    assert torch.allclose(speed[2:], torch.ones_like(speed[2:]), atol=1e-5)
    # batched = one env at a time (no coupling across envs); another batch size may round elementwise ops
    # differently (vector lanes vs the scalar tail): a few ulps of a unit vector, atol 1e-6 + rtol 1e-5
    for e in (3, 17, 30):
        assert torch.allclose(v[e:e + 1], policy.desired_velocity(obs[e:e + 1]), atol=1e-6)
    a = policy(obs)
    assert a.shape == (tasks.num_envs, 4, 4) and torch.isfinite(a).all() and a.abs().max() <= 1


def test_angelani_alignment_follows_the_neighbours_estimated_velocity():
    obs = observe([[0.0, -0.1, Z], [0.0, 0.1, Z], [-0.1, 0.0, Z], [0.5, 0.5, Z]], [0.0, 0.6, Z])
    p = AngelaniPolicy(repulsion_weight=0.0, alignment_weight=0.5, alignment_range=0.3)
    first = v_of(p, obs)  # no previous observation: the neighbours move as drone 0 does (at rest)
    assert first == pytest.approx(unit(0.0, 0.7, 0.0), abs=1e-5)
    nxt = obs.clone()
    s = OBS_LAYOUT["others_rel_pos"].start
    nxt[0, 0, s:s + 9:3] += 1.0 * DT  # every other drone moved +x at 1 m/s relative to drone 0
    nxt[0, :, OBS_LAYOUT["time_fraction"]] += 1 / 800
    # the neighbours' velocity: float32 differences of positions <= 0.6 m (ulp 6e-8) over DT = 0.016, ~4e-6: 1e-4
    assert v_of(p, nxt) == pytest.approx(unit(0.5, 1.0, 0.0), abs=1e-4)
    # a new episode (time fraction falls) forgets the previous observation
    assert v_of(p, obs) == pytest.approx(unit(0.0, 1.0, 0.0), abs=1e-5)


# ---------------------------------------------------------------------- registry and weights
def test_registered_and_weights_are_documented_fields():
    for name in ("angelani", "janosov", "apf"):
        assert name in BUILTIN_POLICIES
        policy = resolve_policy(name, weights_file=None)
        assert type(policy) is HEURISTIC_CLASSES[name]
        docs = type(policy).weight_docs()
        assert set(docs) == set(policy.weights()) and all(docs.values()), docs
    assert JanosovPolicy().c_inter == 0.5 and JanosovPolicy().r_inter == 0.4
    a = AngelaniPolicy()
    assert (a.r_f, a.sigma, a.repulsion_weight, a.alignment_weight) == (0.4, 0.5, 0.25, 0.0)
    assert APFPolicy().lam == 0.2


def test_weights_file_then_overrides(tmp_path):
    path = tmp_path / "h.yaml"
    path.write_text(yaml.safe_dump({"janosov": {"weights": {"c_inter": 0.3, "r_inter": 0.6},
                                                "tuning": {"capture_rate": 0.5}}}))
    p = make_heuristic("janosov", weights_file=path, r_inter=0.2)
    assert (p.c_inter, p.r_inter) == (0.3, 0.2)
    assert make_heuristic("apf", weights_file=path).lam == 0.2  # not in the file: default
    with pytest.raises(ValueError, match="no weight 'bogus'.*c_inter"):
        make_heuristic("janosov", weights_file=None, bogus=1.0)
    path.write_text(yaml.safe_dump({"janosov": {"weights": {"nope": 1}}}))
    with pytest.raises(ValueError, match="no weight 'nope'"):
        make_heuristic("janosov", weights_file=path)
    with pytest.raises(ValueError, match="must be >= 0"):
        JanosovPolicy(c_inter=-1.0)
