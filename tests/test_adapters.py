"""The ecosystem adapters (dualcl.adapters): each library's own checker, and rollouts that must equal
the native env's, step for step, under the same seed and actions. Each test is skipped, naming the
extra, where its library is not installed."""
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from dualcl import OBS_LAYOUT, EnvConfig, PursuitEvasionEnv, TrainingTaskSampler

ROOT = Path(__file__).resolve().parents[1]
TIME = OBS_LAYOUT["time_fraction"].start  # t / T in each drone's observation
# a capture radius large enough that random flight captures often (capture reward 10 per step)
# and the release's -100 out-of-arena penalties show up: the rewards the checks compare are not all 0
KW = dict(catch_radius=0.8, evader_speed=1.0)


def need(lib: str, extra: str | None = None):
    return pytest.importorskip(lib, reason=f"{lib} is not installed (pip install 'dualcl[{extra or lib}]')")


def native(num_envs, episode_length, seed=0):
    return PursuitEvasionEnv(num_envs, EnvConfig(episode_length=episode_length), task_sampler=TrainingTaskSampler(**KW),
                             seed=seed)


def random_actions(steps, num_envs, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(steps, num_envs, 4, 4, generator=g) * 2.4 - 1.2  # past [-1, 1]: the release accepts it


# ---------------------------------------------------------------------- PettingZoo
@pytest.mark.slow
def test_pettingzoo_passes_its_api_seed_and_state_tests():
    need("pettingzoo")
    from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test
    from pettingzoo.test.state_test import state_test
    from pettingzoo.utils.conversions import parallel_to_aec

    from dualcl.adapters.pettingzoo import parallel_env
    make = lambda: parallel_env(episode_length=25, **KW)  # noqa: E731
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        parallel_api_test(make(), num_cycles=60)  # two episodes to their end
        parallel_seed_test(make)
        api_test(parallel_to_aec(make()), num_cycles=60)
        state_test(parallel_to_aec(make()), make())
    # the only complaints allowed: the state's infinite bounds (body rates and the evader's
    # velocity have none, see PursuitEvasionEnv.observation_space)
    other = [str(w.message) for w in caught if "infinity" not in str(w.message)
             and "pettingzoo" in w.filename]
    assert other == []


def test_pettingzoo_rollout_is_the_native_rollout():
    need("pettingzoo")
    from dualcl.adapters.pettingzoo import PursuitEvasionParallelEnv
    T, steps = 8, 16
    env = PursuitEvasionParallelEnv(episode_length=T, seed=0, **KW)
    ref = native(1, T)
    acts = random_actions(steps, 1, seed=1)
    obs, infos = env.reset(seed=7)
    ref_obs, ref_state = ref.reset(seed=7)
    agents = [f"drone_{i}" for i in range(4)]
    assert env.agents == agents and set(infos) == set(agents)
    rewards_seen = []
    for k in range(steps):
        for i, a in enumerate(agents):
            assert np.array_equal(obs[a], ref_obs[0, i].numpy())
            assert env.observation_space(a).contains(obs[a])
        assert np.array_equal(env.state(), ref_state[0].numpy()) and env.state_space.contains(env.state())
        obs, rew, term, trunc, infos = env.step({a: acts[k, 0, i].numpy() for i, a in enumerate(agents)})
        out = ref.step(acts[k])
        rewards_seen += list(rew.values())
        assert [rew[a] for a in agents] == out.reward[0].tolist()
        end = (k + 1) % T == 0
        assert all(v is False for v in term.values()) and all(v is end for v in trunc.values())
        if end:  # the last step's observation, not the restarted copy's; the team is done
            ref_obs, ref_state = out.info["final_obs"], out.info["final_state"]
            assert env.agents == []
            # the same float32 return read through two paths; approx's default rel 1e-6 is ~8 float32 ulps
            assert infos["drone_0"]["episode_stats"]["return"] == pytest.approx(float(out.info["episode"]["return"][0]))
            for i, a in enumerate(agents):
                assert np.array_equal(obs[a], ref_obs[0, i].numpy())
            assert obs["drone_0"][TIME] == 1.0
            with pytest.raises(RuntimeError, match="call reset"):
                env.step({a: acts[k, 0, i].numpy() for i, a in enumerate(agents)})
            obs, _ = env.reset()  # continues the generator as the native automatic reset did
            ref_obs, ref_state = out.obs, out.state
            assert obs["drone_0"][TIME] == 0.0
        else:
            ref_obs, ref_state = out.obs, out.state
    assert any(r != 0 for r in rewards_seen)  # the comparison saw real rewards
    with pytest.raises(ValueError, match="drone_3"):
        env.step({a: np.zeros(4, np.float32) for a in agents[:3]})


# ---------------------------------------------------------------------- Gymnasium
def test_gymnasium_single_env_passes_check_env():
    gym = need("gymnasium")
    from gymnasium.utils.env_checker import check_env

    import dualcl.adapters.gymnasium as G
    env = gym.make(G.ENV_ID, episode_length=30, **KW)
    assert isinstance(env.unwrapped, G.PursuitEvasionGymEnv)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)  # includes the rgb_array render through the registered spec
    other = [str(w.message) for w in caught if "infinity" not in str(w.message)]
    assert other == []
    assert env.observation_space.shape == (280,) and env.action_space.shape == (16,)
    # the single-env RecordEpisodeStatistics over one episode: length T, return the team rewards' sum
    env = gym.wrappers.RecordEpisodeStatistics(gym.make(G.ENV_ID, episode_length=5, **KW))
    env.reset(seed=1)
    env.action_space.seed(1)
    total, trunc = 0.0, False
    for _ in range(5):
        _, r, term, trunc, info = env.step(env.action_space.sample())
        total += r
        assert not term
    # float32 rewards summed over 5 steps in float32 vs float64: 5 * 6e-8 relative, inside the default rel 1e-6;
    # 4 x the per-drone mean vs the sum of 4 drones: ~10 float32 roundings (6e-7), bound 1e-5
    assert trunc and info["episode"]["l"] == 5 and info["episode"]["r"] == pytest.approx(total)
    assert info["episode"]["r"] == pytest.approx(4 * info["episode_stats"]["return"], rel=1e-5)


def test_gymnasium_vector_env_with_record_episode_statistics_is_the_native_rollout():
    gym = need("gymnasium")
    import dualcl.adapters.gymnasium as G
    E, T, steps = 4, 6, 13
    envs = gym.make_vec(G.ENV_ID, num_envs=E, episode_length=T, seed=0, **KW)
    assert isinstance(envs, G.PursuitEvasionVectorEnv)  # the batch itself, not a SyncVectorEnv of copies
    envs = gym.wrappers.vector.RecordEpisodeStatistics(envs)
    ref = native(E, T)
    acts = random_actions(steps, E, seed=2)
    obs, _ = envs.reset(seed=5)
    ref_obs, _ = ref.reset(seed=5)
    finished, team_returns, nonzero = 0, np.zeros(E), False
    for k in range(steps):
        assert np.array_equal(obs, ref_obs.reshape(E, -1).numpy()) and envs.observation_space.contains(obs)
        obs, rew, term, trunc, info = envs.step(acts[k].reshape(E, -1).numpy())
        out = ref.step(acts[k])
        assert np.array_equal(rew, out.reward.sum(-1).numpy())  # the team's reward: the drones' sum
        team_returns += rew
        nonzero |= bool((rew != 0).any())
        assert not term.any() and np.array_equal(trunc, out.truncated.numpy())
        if "episode" in info:  # RecordEpisodeStatistics saw the episodes end
            finished += 1
            assert info["_episode"].all() and (info["episode"]["l"] == T).all()
            # its return = the sum of the team rewards = N x the native per-drone-mean return (float32 over
            # T = 6 steps: 6 * 6e-8 < rtol 1e-6; 4 x the per-drone mean adds a rounding per drone and step: 1e-5)
            np.testing.assert_allclose(info["episode"]["r"], team_returns, rtol=1e-6)
            np.testing.assert_allclose(info["episode"]["r"], 4 * out.info["episode"]["return"].numpy(), rtol=1e-5)
            assert np.array_equal(np.stack(info["final_obs"]), out.info["final_obs"].reshape(E, -1).numpy())
            assert np.array_equal(info["final_info"]["captured"], out.info["episode"]["captured"].numpy())
            assert (obs.reshape(E, 4, -1)[:, :, TIME] == 0).all()  # same-step reset: the next episode's first
            team_returns[:] = 0
        ref_obs = out.obs
    assert nonzero  # the comparison saw real rewards
    assert finished == steps // T
    assert envs.unwrapped.render() is None  # no render_mode asked
    # per-copy seeds, as Gymnasium's vector envs take them: copy i's start depends on seed i alone
    a, _ = envs.reset(seed=[1, 2, 3, 4][:E] + [5] * (E - 4))
    b, _ = envs.reset(seed=[9, 2, 8, 7][:E] + [6] * (E - 4))
    assert np.array_equal(a[1], b[1]) and not np.array_equal(a[0], b[0])
    with pytest.raises(ValueError, match="per-env seeds for"):
        envs.reset(seed=[1, 2])


def test_gymnasium_vector_render_gives_one_frame_per_copy():
    need("gymnasium")
    from dualcl.adapters.gymnasium import PursuitEvasionVectorEnv
    envs = PursuitEvasionVectorEnv(2, render_mode="rgb_array", episode_length=10)
    envs.reset(seed=0)
    frames = envs.render()
    assert len(frames) == 2 and frames[0].dtype == np.uint8 and frames[0].ndim == 3
    assert not np.array_equal(frames[0], frames[1])  # two different tasks


# ---------------------------------------------------------------------- TorchRL
@pytest.mark.slow
def test_torchrl_passes_check_env_specs():
    need("torchrl")
    from torchrl.envs.utils import check_env_specs

    from dualcl.adapters.torchrl import PursuitEvasionTorchRLEnv
    env = PursuitEvasionTorchRLEnv(num_envs=3, episode_length=2, **KW)  # 3-step rollouts cross an episode end
    check_env_specs(env, seed=0)
    check_env_specs(env, break_when_any_done="both")
    assert env.action_keys == [("agents", "action")] and env.reward_keys == [("agents", "reward")]
    assert set(env.done_keys) == {"done", "terminated", "truncated"}
    assert env.observation_spec["agents", "observation"].shape == (3, 4, 70)
    assert env.observation_spec["state"].shape == (3, 124)


def test_torchrl_rollout_is_the_native_rollout():
    need("torchrl")
    from dualcl.adapters.torchrl import PursuitEvasionTorchRLEnv
    E, T, steps = 3, 5, 12
    env = PursuitEvasionTorchRLEnv(num_envs=E, episode_length=T, **KW)
    env.set_seed(11)
    acts = random_actions(steps, E, seed=3)
    it = iter(acts)
    td = env.rollout(steps, policy=lambda td: td.set(("agents", "action"), next(it)), break_when_any_done=False)
    ref = native(E, T)
    ref_obs, ref_state = ref.reset(seed=11)
    space = ref.observation_space
    for k in range(steps):
        assert torch.equal(td[:, k]["agents", "observation"], ref_obs) and torch.equal(td[:, k]["state"], ref_state)
        out = ref.step(acts[k])
        nxt = td[:, k]["next"]
        assert torch.equal(nxt["agents", "reward"].squeeze(-1), out.reward)
        assert torch.equal(nxt["done"].squeeze(-1), out.done) and not nxt["terminated"].any()
        final = "final_obs" in out.info
        want = out.info["final_obs"] if final else out.obs
        assert torch.equal(nxt["agents", "observation"], want) and space.contains(want)
        assert bool((nxt["agents", "observation"][..., TIME] == 1).all()) == final
        ref_obs, ref_state = out.obs, out.state  # after the reset: the restarted copies' first
    assert td["next", "done"].sum() == E * (steps // T)
    assert (td["next", "agents", "reward"] != 0).any()


def test_torchrl_partial_reset_restarts_only_the_asked_copy():
    need("torchrl")
    from dualcl.adapters.torchrl import PursuitEvasionTorchRLEnv
    env = PursuitEvasionTorchRLEnv(num_envs=3, episode_length=5, **KW)
    td = env.reset()
    for _ in range(2):
        td = env.rand_step(td)
        td = td["next"]
    before = td["agents", "observation"].clone()
    mask = torch.tensor([[False], [True], [False]])
    td = env.reset(td.clone().set("_reset", mask))  # TorchRL's contract: the input holds what is not reset
    frac = td["agents", "observation"][:, 0, TIME]
    # t/T = 2/5 for the others, 0 for the restarted copy (float32 t/T: one rounding, 3e-8 of 0.4 < default rel 1e-6)
    assert frac.tolist() == pytest.approx([0.4, 0.0, 0.4])
    assert torch.equal(td["agents", "observation"][[0, 2]], before[[0, 2]])
    dones = []
    for k in range(5):  # copies 0 and 2 end at their 5th step (k = 2), copy 1 two steps later
        full, td = env.step_and_maybe_reset(env.rand_action(td))
        dones.append(full["next", "done"].squeeze(-1).tolist())
        if k == 2:  # float32 t/T: one rounding, inside the default rel 1e-6
            assert td["agents", "observation"][:, 0, TIME].tolist() == pytest.approx([0.0, 0.6, 0.0])
    assert dones == [[False] * 3, [False] * 3, [True, False, True], [False] * 3, [False, True, False]]


# ---------------------------------------------------------------------- bench
@pytest.mark.slow
def test_bench_sim_prints_the_adapters_beside_the_native_step():
    r = subprocess.run([sys.executable, "-m", "dualcl.cli", "bench", "sim", "--envs", "4", "--steps", "3",
                        "--loop-envs", "1", "--profiles", "release", "--adapters"], cwd=ROOT,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    rows = [line.split("|")[1:-1] for line in r.stdout.splitlines() if line.startswith("| ")]
    table = {(c[0].strip(), c[1].strip()): c for c in rows if c[0].strip() in
             ("native", "pettingzoo", "gymnasium", "torchrl", "sb3")}
    assert set(table) == {("native", "1"), ("pettingzoo", "1"), ("native", "4"), ("gymnasium", "4"), ("torchrl", "4"),
                          ("sb3", "4")}
    assert table["native", "4"][3].strip() == "1.00"
    import importlib.util
    for name, n, module in (("pettingzoo", "1", "pettingzoo"), ("gymnasium", "4", "gymnasium"),
                            ("torchrl", "4", "torchrl"), ("sb3", "4", "stable_baselines3")):
        cell = table[name, n][2]
        if importlib.util.find_spec(module) is None:
            assert "not installed" in cell and f"dualcl[{name}]" in cell  # names the extra
        else:
            assert float(cell.replace(",", "")) > 0
