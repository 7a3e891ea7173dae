"""Task metrics in every adapter (dualcl.adapters), per finished episode and in the form each library
logs, on hand-made tasks whose outcome is known: the evader spawns inside the catch radius of drone 0
(captured at step 1), or a hovering team with a still evader far from every drone (not captured:
capture_step = T, no collision, closest approach = the spawn's distance). Each test is skipped,
naming the extra, where its library is not installed."""
import math

import numpy as np
import pytest
import torch

from dualcl.adapters.native import EPISODE_KEYS
from dualcl.env.task import TaskBatch

T = 12
DRONES = [[-0.4, -0.4, 0.6], [-0.4, 0.4, 0.6], [0.4, -0.4, 0.6], [0.4, 0.4, 0.6]]
SPAWN_GAP = math.hypot(0.4, 0.4)  # the far evader (at the centre) to every drone
CASES = {
    # 0.1 m above drone 0, catch radius 0.3: inside from the first step
    "near": TaskBatch.single(DRONES, [-0.4, -0.4, 0.7], catch_radius=0.3, evader_speed=0.0),
    # at the centre, 0.57 m from every drone, catch radius 0.12, still
    "far": TaskBatch.single(DRONES, [0.0, 0.0, 0.6], catch_radius=0.12, evader_speed=0.0),
}


def need(lib: str, extra: str | None = None):
    return pytest.importorskip(lib, reason=f"{lib} is not installed (pip install 'dualcl[{extra or lib}]')")


class Fixed:
    """A task sampler that always draws the same tasks: ``cases`` in turn over the copies."""

    def __init__(self, *cases):
        self.cases = cases

    def sample(self, n, generator=None):
        return TaskBatch.cat([CASES[self.cases[i % len(self.cases)]] for i in range(n)])


def hover(native, num_envs=None) -> torch.Tensor:
    """[E, 4, 4] the nominal hover command: zero rates, the thrust that carries the weight."""
    a = torch.zeros(num_envs or native.num_envs, native.num_drones, 4)
    a[..., 3] = native.dynamics.hover_thrust_action
    return a


def check(stats: dict, case: str):
    """One finished episode's metrics (scalars) against what the hand-made case must give."""
    assert set(EPISODE_KEYS) <= set(stats)
    if case == "near":
        assert bool(stats["captured"]) and int(stats["capture_step"]) == 1
        assert float(stats["min_distance"]) < 0.3
    else:
        assert not bool(stats["captured"]) and int(stats["capture_step"]) == T
        # the min over T = 12 steps of hover: the drones settle and sway by millimetres (physics, not arithmetic)
        assert float(stats["min_distance"]) == pytest.approx(SPAWN_GAP, abs=0.02)
        assert float(stats["return"]) == 0.0
    assert float(stats["collisions"]) == 0 and not bool(stats["out_of_arena"])


KW = dict(episode_length=T)


# ---------------------------------------------------------------------- Gymnasium
@pytest.mark.parametrize("case", ["near", "far"])
def test_gymnasium_single_env_reports_the_task_metrics_beside_record_episode_statistics(case):
    gym = need("gymnasium")
    from dualcl.adapters.gymnasium import PursuitEvasionGymEnv
    env = PursuitEvasionGymEnv(task_sampler=Fixed(case), **KW)
    wrapped = gym.wrappers.RecordEpisodeStatistics(env)
    wrapped.reset(seed=0)
    a = hover(env.env)[0].reshape(-1).numpy()
    for k in range(T):
        _, _, term, trunc, info = wrapped.step(a)
        assert ("episode_stats" in info) == (k == T - 1) == trunc
    check(info["episode_stats"], case)
    assert info["episode"]["l"] == T  # RecordEpisodeStatistics' own entry is untouched


def test_gymnasium_vector_env_reports_the_task_metrics_as_record_episode_statistics_does():
    gym = need("gymnasium")
    from dualcl.adapters.gymnasium import PursuitEvasionVectorEnv
    envs = PursuitEvasionVectorEnv(2, task_sampler=Fixed("near", "far"), **KW)
    wrapped = gym.wrappers.vector.RecordEpisodeStatistics(envs)
    wrapped.reset(seed=0)
    a = hover(envs.env).reshape(2, -1).numpy()
    for k in range(T):
        _, _, _, trunc, info = wrapped.step(a)
        assert ("episode_stats" in info) == (k == T - 1)
    assert trunc.all() and info["_episode_stats"].tolist() == [True, True]
    stats = info["episode_stats"]
    assert all(v.shape == (2,) for v in stats.values())
    for i, case in enumerate(("near", "far")):
        check({k: v[i] for k, v in stats.items()}, case)
    assert info["episode"]["l"].tolist() == [T, T] and info["_episode"].all()


# ---------------------------------------------------------------------- PettingZoo
@pytest.mark.parametrize("case", ["near", "far"])
def test_pettingzoo_reports_the_task_metrics_in_every_agents_infos(case):
    need("pettingzoo")
    from dualcl.adapters.pettingzoo import PursuitEvasionParallelEnv
    env = PursuitEvasionParallelEnv(task_sampler=Fixed(case), **KW)
    env.reset(seed=0)
    a = hover(env.env)[0].numpy()
    for k in range(T):
        _, _, _, trunc, infos = env.step({n: a[i] for i, n in enumerate(env.agents)})
        assert all(("episode_stats" in infos[n]) == (k == T - 1) for n in infos)
        assert all(infos[n]["captured"] == (case == "near") for n in infos)  # the per-step flag
    assert set(infos) == set(env.possible_agents) and all(trunc.values())
    for n in infos:
        check(infos[n]["episode_stats"], case)


# ---------------------------------------------------------------------- TorchRL
def test_torchrl_carries_the_task_metrics_as_stats_keys():
    need("torchrl")
    from dualcl.adapters.torchrl import PursuitEvasionTorchRLEnv
    env = PursuitEvasionTorchRLEnv(num_envs=2, task_sampler=Fixed("near", "far"), **KW)
    assert set(env.observation_spec["stats"].keys()) == set(EPISODE_KEYS)
    a = hover(env.env)
    steps = T + 3  # past the episode end: the stats restart with the next episode
    td = env.rollout(steps, policy=lambda td: td.set(("agents", "action"), a), break_when_any_done=False)
    stats, nxt = td["stats"], td["next", "stats"]
    assert stats["capture_step"].shape == (2, steps, 1) and stats["captured"].dtype == torch.float32
    # an episode's start: not captured, capture_step = T, the spawn's distance
    assert stats["captured"][:, 0].tolist() == [[0.0], [0.0]] and stats["capture_step"][:, 0].tolist() == [[T], [T]]
    # the spawn's float32 distance to 0.57 m (an ulp is 6e-8) against the float64 hypot; 1e-4 is loose on it
    assert stats["min_distance"][1, 0].item() == pytest.approx(SPAWN_GAP, abs=1e-4)
    assert nxt["captured"][0, 0].item() == 1.0 and nxt["capture_step"][0, 0].item() == 1.0  # captured at step 1
    done = td["next", "done"].squeeze(-1)
    assert done.sum(1).tolist() == [1, 1] and done[:, T - 1].all()
    finished = nxt[done]  # the finished episodes' metrics, as a user reads them
    for i, case in enumerate(("near", "far")):
        check({k: finished[k][i].item() for k in EPISODE_KEYS}, case)
    # the next episode's first step (root) starts over; its first step captures again (near)
    assert stats["capture_step"][:, T].squeeze(-1).tolist() == [T, T]
    assert nxt["capture_step"][:, T].squeeze(-1).tolist() == [1.0, T]


# ---------------------------------------------------------------------- Stable-Baselines3
def test_sb3_reports_the_task_metrics_in_monitor_style_episode_infos():
    need("stable_baselines3", "sb3")
    from dualcl.adapters.sb3 import PursuitEvasionVecEnv
    env = PursuitEvasionVecEnv(2, task_sampler=Fixed("near", "far"), **KW)
    env.reset()
    a = hover(env.env).reshape(2, -1).numpy()
    total = np.zeros(2)
    for k in range(T):
        _, rew, dones, infos = env.step(a)
        total += rew
        assert all(("episode" in info) == (k == T - 1) for info in infos)
    assert dones.all()
    for i, case in enumerate(("near", "far")):
        ep = infos[i]["episode"]
        check(ep, case)
        # Monitor's keys; r and total both sum the same float32 step rewards in float64: default rel 1e-6
        assert ep["l"] == T and ep["r"] == pytest.approx(total[i]) and ep["t"] >= 0
        assert infos[i]["is_success"] is (case == "near")  # SB3's success_rate = the capture rate
