"""The Stable-Baselines3 VecEnv over the native batch (dualcl.adapters.sb3): SB3's own env checker on
the single-copy Gymnasium view, the VecEnv contract against SB3's DummyVecEnv over single copies and
against the native env, and a short PPO run. Skipped, naming the extra, without stable_baselines3."""
import warnings

import numpy as np
import pytest
import torch

from dualcl import OBS_LAYOUT, EnvConfig, PursuitEvasionEnv, TrainingTaskSampler

TIME = OBS_LAYOUT["time_fraction"].start  # t / T in each drone's block of the team observation
KW = dict(catch_radius=0.8, evader_speed=1.0)  # captures and out-of-arena penalties: rewards are not all 0


def need_sb3():
    return pytest.importorskip("stable_baselines3", reason="stable_baselines3 is not installed "
                               "(pip install 'dualcl[sb3]')")


def test_sb3_check_env_passes_on_the_single_copy_view():
    need_sb3()
    from stable_baselines3.common.env_checker import check_env

    from dualcl.adapters.gymnasium import PursuitEvasionGymEnv
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(PursuitEvasionGymEnv(episode_length=30, **KW), warn=True)
    assert [str(w.message) for w in caught] == []


def test_sb3_vecenv_is_dummyvecenv_over_single_copies_and_the_native_batch():
    need_sb3()
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

    from dualcl.adapters.gymnasium import PursuitEvasionGymEnv
    from dualcl.adapters.sb3 import PursuitEvasionVecEnv
    E, T, steps = 4, 5, 12
    env = PursuitEvasionVecEnv(E, episode_length=T, **KW)
    dummy = DummyVecEnv([lambda: PursuitEvasionGymEnv(episode_length=T, **KW) for _ in range(E)])
    assert isinstance(env, VecEnv) and env.num_envs == E
    assert env.observation_space == dummy.observation_space and env.action_space == dummy.action_space
    assert env.observation_space.shape == (280,) and env.action_space.shape == (16,)
    assert env.seed(7) == dummy.seed(7) == [7, 8, 9, 10]
    obs, ref_obs = env.reset(), dummy.reset()
    # copy i from seed 7 + i alone: what DummyVecEnv's reset(seed=7 + i) of a single copy gives
    assert obs.shape == (E, 280) and obs.dtype == np.float32 and np.array_equal(obs, ref_obs)
    native = PursuitEvasionEnv(E, EnvConfig(episode_length=T), task_sampler=TrainingTaskSampler(**KW))
    nat_obs, _ = native.reset(seed=[7, 8, 9, 10])
    g = np.random.default_rng(0)
    finished = 0
    for k in range(steps):
        assert np.array_equal(obs, nat_obs.reshape(E, -1).numpy()) and env.observation_space.contains(obs[0])
        actions = g.uniform(-1, 1, (E, 16)).astype(np.float32)
        obs, rew, dones, infos = env.step(actions)
        out = native.step(torch.from_numpy(actions).reshape(E, 4, 4))
        assert rew.shape == (E,) and rew.dtype == np.float32 and dones.shape == (E,) and dones.dtype == bool
        assert isinstance(infos, list) and len(infos) == E and all(isinstance(i, dict) for i in infos)
        assert np.array_equal(rew, out.reward.sum(-1).numpy()) and np.array_equal(dones, out.done.numpy())
        if k < T:  # the first episode: the same as DummyVecEnv of single copies, step for step
            ref_obs, ref_rew, ref_dones, ref_infos = dummy.step(actions)
            assert np.array_equal(rew, ref_rew) and np.array_equal(dones, ref_dones)
            assert [i["TimeLimit.truncated"] for i in infos] == [i["TimeLimit.truncated"] for i in ref_infos]
            if not dones.any():
                assert np.array_equal(obs, ref_obs)
        end = (k + 1) % T == 0
        assert dones.tolist() == [end] * E
        if end:
            finished += 1
            final = out.info["final_obs"].reshape(E, -1).numpy()
            for i in range(E):
                term = infos[i]["terminal_observation"]
                # the finished episode's last observation (t = T), not the restarted copy's first
                assert np.array_equal(term, final[i]) and (term.reshape(4, -1)[:, TIME] == 1).all()
                assert infos[i]["TimeLimit.truncated"] is True
                if k < T:
                    assert np.array_equal(term, ref_infos[i]["terminal_observation"])
            assert (obs.reshape(E, 4, -1)[:, :, TIME] == 0).all()  # auto-reset in the same step
            # Monitor's float64 sum of team rewards vs 4 x the float32 per-drone-mean return: a float32 rounding
            # per drone and step (~T * 4 * 6e-8), bound 1e-5
            np.testing.assert_allclose([i["episode"]["r"] for i in infos], 4 * out.info["episode"]["return"].numpy(),
                                       rtol=1e-5)
        else:
            assert "terminal_observation" not in infos[0] and "episode" not in infos[0]
        nat_obs = out.obs
    assert finished == steps // T
    # the same seed replays the same starts; without one the generator goes on
    first = _reset_seeded(env, 7)
    assert np.array_equal(first, _reset_seeded(env, 7)) and not np.array_equal(env.reset(), first)
    # the VecEnv methods SB3 and its wrappers call
    assert env.get_attr("render_mode") == [None] * E and env.get_attr("num_drones", indices=[1]) == [4]
    assert env.has_attr("nope") is False and env.has_attr("task_sampler")  # (the native env's)
    assert env.env_is_wrapped(Monitor) == [True] * E and env.env_is_wrapped(DummyVecEnv, indices=0) == [False]
    env.set_attr("custom", 3)
    assert env.get_attr("custom", indices=[0, 2]) == [3, 3]
    with pytest.raises(ValueError, match="whole native batch"):
        env.set_attr("custom", 4, indices=[1])
    with pytest.raises(AttributeError, match="nope"):
        env.get_attr("nope")


def _reset_seeded(env, seed):
    env.seed(seed)
    return env.reset()


def test_sb3_vecenv_refuses_a_transposed_batch_and_renders_each_copy():
    need_sb3()
    from dualcl.adapters.sb3 import PursuitEvasionVecEnv
    from dualcl.env.task import TaskBatch
    env = PursuitEvasionVecEnv(4, render_mode="rgb_array", episode_length=10, **KW)
    env.reset()
    with pytest.raises(ValueError, match=r"shape \(16, 4\), expected \(4, 16\)"):
        env.step(np.zeros((16, 4), np.float32))  # the same 64 numbers, another meaning
    frames = env.env_method("render", indices=[0, 2])
    assert len(frames) == 2 and frames[0].dtype == np.uint8 and frames[0].ndim == 3
    assert env.render().shape[2] == 3  # SB3 tiles the four frames
    with pytest.raises(ValueError, match="render_mode"):
        PursuitEvasionVecEnv(2, render_mode="human")
    # set_options: tasks for every copy, used by the next reset only
    tasks = TrainingTaskSampler(**KW).sample(4, torch.Generator().manual_seed(3))
    ref = PursuitEvasionEnv(4, task_sampler=TrainingTaskSampler(**KW))
    env.set_options({"tasks": tasks})
    assert np.array_equal(env.reset(), ref.reset(tasks)[0].reshape(4, -1).numpy())
    env.set_options([{"tasks": tasks[i]} for i in range(4)])  # one-row batches, one per copy
    assert np.array_equal(env.reset(), ref.reset(TaskBatch.cat([tasks[i] for i in range(4)]))[0].reshape(4, -1).numpy())
    env.set_options({"spawn": 1})
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset()


@pytest.mark.slow
def test_sb3_ppo_trains_on_the_vecenv_and_logs_the_capture_rate():
    need_sb3()
    from stable_baselines3 import PPO
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.logger import KVWriter, Logger

    from dualcl.adapters.sb3 import PursuitEvasionVecEnv

    class Record(KVWriter):
        def __init__(self):
            self.rows = []

        def write(self, key_values, key_excluded, step=0):
            self.rows.append(dict(key_values))

    env = PursuitEvasionVecEnv(8, episode_length=50, **KW)
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=128, n_epochs=2, seed=0, device="cpu")
    record = Record()
    model.set_logger(Logger(None, [record]))
    model.learn(2048)  # 4 rollouts of 8 copies x 64 steps
    assert model.num_timesteps == 2048
    logged = {k for row in record.rows for k in row}
    assert {"rollout/ep_rew_mean", "rollout/ep_len_mean", "rollout/success_rate", "train/value_loss"} <= logged
    assert record.rows[-1]["rollout/ep_len_mean"] == 50
    assert 0.0 <= record.rows[-1]["rollout/success_rate"] <= 1.0
    episodes = list(model.ep_info_buffer)
    assert len(episodes) == 8 * (2048 // 8 // 50) and all({"r", "l", "captured", "min_distance"} <= set(e)
                                                          for e in episodes)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "not wrapped with a Monitor" warning: the infos are Monitor's
        rewards, lengths = evaluate_policy(model, env, n_eval_episodes=8, return_episode_rewards=True)
    assert lengths == [50] * 8 and all(np.isfinite(rewards))
