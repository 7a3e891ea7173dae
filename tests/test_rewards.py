"""The reward's closing-in term (rewards.approach_weight, DACOOP-A's r_app): w * (d_prev - d) / d_c
per drone per step, off by default."""
import pytest
import torch

from dualcl.env.profiles import WorldConfig
from dualcl.env.pursuit import EnvConfig, PursuitEvasionEnv
from dualcl.env.rewards import RewardConfig, step_reward
from dualcl.env.task import TaskBatch
from dualcl.policies.heuristics import make_heuristic
from dualcl.sim.geometry import Arena


def _step_reward(rw, captured, collision, dist, prev_dist, catch_radius):
    E, N = dist.shape
    zeros = torch.zeros(E, N)
    return step_reward(rw, 1.0, Arena(), True, captured, collision, zeros, (zeros, zeros, zeros),
                       (zeros, zeros, zeros), torch.zeros(E, N, dtype=torch.bool), dist, dist.min(-1).values,
                       prev_dist, catch_radius)


def test_approach_term_by_hand():
    """Two envs, d_c 0.25 and 0.5, weight 2 (dyadic numbers: every value below is exact in float32).
    Env 0: drone 0 closes from 0.75 to 0.5 (+2 x 0.25 / 0.25 = +2), drone 1 falls back from 0.5 to
    1.0 (2 x -0.5 / 0.25 = -4), drone 2 stays (0), drone 3 closes 0.25 in contact (+2 - 1 = +1).
    Env 1 (captured, d_c 0.5): drone 0 closes from 0.5 to 0.25 (+10 + 2 x 0.25 / 0.5 = +11), the
    others stay (+10)."""
    dist = torch.tensor([[0.5, 1.0, 0.75, 1.5], [0.25, 1.0, 1.0, 1.0]])
    prev = torch.tensor([[0.75, 0.5, 0.75, 1.75], [0.5, 1.0, 1.0, 1.0]])
    captured = torch.tensor([False, True])
    collision = torch.tensor([[False, False, False, True], [False] * 4])
    d_c = torch.tensor([0.25, 0.5])
    got = _step_reward(RewardConfig(approach_weight=2.0), captured, collision, dist, prev, d_c)
    assert torch.equal(got, torch.tensor([[2.0, -4.0, 0.0, 1.0], [11.0, 10.0, 10.0, 10.0]]))
    # off (the default, the DualCL paper's reward): the same step pays only capture and contact,
    # and needs no previous distance
    off = _step_reward(RewardConfig(), captured, collision, dist, None, None)
    assert torch.equal(off, torch.tensor([[0.0, 0.0, 0.0, -1.0], [10.0] * 4]))
    with pytest.raises(ValueError, match="approach_weight needs prev_dist"):
        _step_reward(RewardConfig(approach_weight=1.0), captured, collision, dist, None, d_c)


@pytest.mark.parametrize("weight", [-1.0, float("nan"), float("inf"), True, "1"])
def test_approach_weight_is_checked(weight):
    with pytest.raises(ValueError, match=f"rewards.approach_weight must be a finite number >= 0 .*got {weight!r}"):
        EnvConfig(rewards=RewardConfig(approach_weight=weight))


def test_env_pays_each_drone_its_own_closing_in_over_its_envs_d_c():
    """Two envs (d_c 0.15 and 0.3) of one task, the evader running at 2.4 m/s, the drones flying the
    tuned APF (paper world: no speed or arena penalties), episodes of 6 steps, 10 steps played. At
    every step that does not end an episode, each drone's reward is 10 x captured - contact +
    w (d_prev - d) / d_c with d_prev, d read from the env's positions before and after the step
    (the first step of the second episode: d_prev from the new spawn). The same steps with the
    term off give the same trajectory and the reward without the term. Tolerance 1e-5: the test's
    distance and the env's are the same float32 formula, up to summation order (~1e-7 m), over d_c
    >= 0.15."""
    paper = WorldConfig("paper")
    tasks = TaskBatch.cat([
        TaskBatch.single([[0.5, -0.6, 0.6], [-0.5, -0.6, 0.6], [0.0, -0.3, 0.9], [0.3, 0.3, 0.4]], [0.0, 0.4, 0.7],
                         [(0.0, 0.0, 1.2)], catch_radius=d_c, evader_speed=2.4) for d_c in (0.15, 0.3)])
    w = 1.5
    on = PursuitEvasionEnv(2, EnvConfig(episode_length=6, world=paper, rewards=RewardConfig(approach_weight=w)))
    off = PursuitEvasionEnv(2, EnvConfig(episode_length=6, world=paper))  # (no sampler: the same task again)
    apf = make_heuristic("apf", world=paper)
    obs, _ = on.reset(tasks)
    off.reset(tasks)
    d_c = torch.tensor([0.15, 0.3])
    checked = 0
    for step in range(10):
        before = torch.linalg.vector_norm(on.drones.pos - on.evader_pos[:, None], dim=-1)
        a = apf(obs)
        out, ref = on.step(a), off.step(a)
        obs = out.obs
        assert torch.equal(out.obs, ref.obs)  # the term changes the reward only
        if bool(out.done.any()):  # the env has reset: its positions are the next episode's spawn
            assert step == 5
            continue
        after = torch.linalg.vector_norm(on.drones.pos - on.evader_pos[:, None], dim=-1)
        base = 10.0 * out.info["captured"][:, None].float() - out.info["collision"].float()
        assert torch.allclose(ref.reward, base, atol=1e-6)
        assert torch.allclose(out.reward, base + w * (before - after) / d_c[:, None], atol=1e-5)
        assert (before - after).abs().max() > 0.01  # the drones and the evader moved
        checked += 1
    assert checked == 9
