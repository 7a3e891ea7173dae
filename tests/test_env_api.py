"""The env's ecosystem-facing API: action casting, reset(seed=...), spaces, terminated/truncated, render."""
import numpy as np
import pytest
import torch

from dualcl import Box, EnvConfig, PursuitEvasionEnv, TrainingTaskSampler
from dualcl.env.profiles import WorldConfig
from dualcl.env.task import TaskBatch

PROFILES = {"release": EnvConfig(), "paper": EnvConfig(world=WorldConfig("paper"))}


def make_env(n=4, config=None, seed=0):
    return PursuitEvasionEnv(n, config, task_sampler=TrainingTaskSampler(), seed=seed)


def assert_tasks_equal(a: TaskBatch, b: TaskBatch):
    for name in a.__dataclass_fields__:
        assert torch.equal(getattr(a, name), getattr(b, name)), name


@pytest.mark.parametrize("kind", ["torch64", "numpy64"])
def test_float64_and_numpy_actions_are_cast_and_leave_the_state_float32(kind):
    g = torch.Generator().manual_seed(0)
    acts = [torch.rand(4, 4, 4, generator=g, dtype=torch.float64) * 2.4 - 1.2 for _ in range(5)]
    ref, env = make_env(), make_env()
    ref.reset(seed=1)
    env.reset(seed=1)
    for a in acts:
        want = ref.step(a.float())
        got = env.step(a if kind == "torch64" else a.numpy())
        for x in (got.obs, got.state, got.reward, env.drones.pos, env.drones.vel, env.evader_pos):
            assert x.dtype == torch.float32
        assert torch.equal(got.obs, want.obs) and torch.equal(got.state, want.state)
        assert torch.equal(got.reward, want.reward)


def test_int_and_nan_actions_are_still_refused():
    env = make_env(2)
    env.reset(seed=0)
    with pytest.raises(TypeError, match="int64"):
        env.step(np.zeros((2, 4, 4), dtype=np.int64))
    with pytest.raises(TypeError, match="int32"):
        env.step(torch.zeros(2, 4, 4, dtype=torch.int32))
    bad = np.zeros((2, 4, 4))
    bad[1, 3, 0] = np.nan
    with pytest.raises(ValueError, match=r"nan at \[env, drone, channel\] = \[1, 3, 0\]"):
        env.step(bad)
    with pytest.raises(TypeError, match="numpy array"):
        env.step([[0.0] * 4] * 4)


def test_reset_seed_reseeds_the_task_draws():
    a, b, c = make_env(6, seed=10), make_env(6, seed=20), make_env(6, seed=30)
    a.reset(seed=5)
    b.reset(seed=5)
    c.reset(seed=6)
    assert_tasks_equal(a.tasks, b.tasks)
    assert not torch.equal(a.tasks.drone_pos, c.tasks.drone_pos)
    # after stepping (and automatic resets, which draw from the generator), reset(seed=s) is a
    # fresh env's reset(seed=s), and the runs go on equal
    d = make_env(6, EnvConfig(episode_length=3), seed=1)
    d.reset()
    for _ in range(7):
        d.step(torch.zeros(6, 4, 4))
    d.reset(seed=9)
    fresh = make_env(6, EnvConfig(episode_length=3), seed=123)
    fresh.reset(seed=9)
    assert_tasks_equal(d.tasks, fresh.tasks)
    for _ in range(4):  # crosses an automatic reset
        x, y = d.step(torch.zeros(6, 4, 4)), fresh.step(torch.zeros(6, 4, 4))
        assert torch.equal(x.obs, y.obs)
    assert_tasks_equal(d.tasks, fresh.tasks)
    with pytest.raises(TypeError, match="seed must be an int"):
        d.reset(seed=1.5)


def test_reset_seed_with_explicit_tasks_reseeds_later_automatic_resets():
    a, b = make_env(3, EnvConfig(episode_length=2), seed=1), make_env(3, EnvConfig(episode_length=2), seed=2)
    tasks = make_env(3).task_sampler.sample(3, torch.Generator().manual_seed(0))
    a.reset(tasks, seed=4)
    b.reset(tasks, seed=4)
    for _ in range(2):
        a.step(torch.zeros(3, 4, 4))
        b.step(torch.zeros(3, 4, 4))
    assert_tasks_equal(a.tasks, b.tasks)


def test_spaces_have_the_layout_shapes_and_bounds():
    env = make_env(3)
    obs_s, st_s, act_s = env.observation_space, env.state_space, env.action_space
    assert isinstance(obs_s, Box) and obs_s.shape == (3, 4, 70) and st_s.shape == (3, 124)
    assert act_s.shape == (3, 4, 4) and obs_s.dtype == torch.float32
    assert torch.equal(act_s.low, -torch.ones(3, 4, 4)) and torch.equal(act_s.high, torch.ones(3, 4, 4))
    assert act_s.contains(act_s.sample(torch.Generator().manual_seed(0)))
    assert obs_s.contains(obs_s.sample()) and st_s.contains(st_s.sample())
    assert not act_s.contains(torch.full((3, 4, 4), 1.5))
    assert not act_s.contains(torch.zeros(3, 4, 3))
    assert not act_s.contains(torch.full((3, 4, 4), float("nan")))
    paper = PursuitEvasionEnv(1, PROFILES["paper"]).observation_space
    from dualcl.env.pursuit import OBS_LAYOUT
    pos, vel, rates = OBS_LAYOUT["pos"], OBS_LAYOUT["vel"], OBS_LAYOUT["ang_vel_body"]
    assert paper.high[0, 0, pos].tolist() == pytest.approx([0.9, 0.9, 1.2])  # solid arena (float32 of the text)
    assert paper.high[0, 0, vel].tolist() == [1.0] * 3  # v_p, no contacts
    assert torch.isinf(paper.high[0, 0, rates]).all()
    assert (env.observation_space.high[0, 0, pos] > 0.9).all()  # open arena (release)
    assert env.observation_space.high[0, 0, vel].tolist() == [2.0] * 3  # sqrt(4) v_p with contacts


@pytest.mark.slow
@pytest.mark.parametrize("profile", ["release", "paper"])
def test_random_steps_stay_inside_the_spaces(profile):
    cfg = PROFILES[profile]
    env = PursuitEvasionEnv(8, EnvConfig(world=cfg.world, episode_length=60), task_sampler=TrainingTaskSampler(),
                            seed=2)
    obs, state = env.reset()
    obs_s, st_s = env.observation_space, env.state_space
    assert obs_s.contains(obs) and st_s.contains(state)
    g = torch.Generator().manual_seed(3)
    for k in range(200):
        # wider than [-1, 1]: the release accepts them, the paper clips them
        out = env.step(torch.rand(8, 4, 4, generator=g) * 3 - 1.5)
        assert obs_s.contains(out.obs), k
        assert st_s.contains(out.state), k
        if "final_obs" in out.info:
            assert obs_s.contains(out.info["final_obs"]) and st_s.contains(out.info["final_state"])


def test_terminated_is_never_and_truncated_is_the_time_limit():
    env = make_env(3, EnvConfig(episode_length=5))
    env.reset(seed=0)
    for k in range(1, 12):
        out = env.step(torch.zeros(3, 4, 4))
        assert out.terminated.dtype == torch.bool and not out.terminated.any()
        assert torch.equal(out.truncated, torch.full((3,), k % 5 == 0))
        assert torch.equal(out.done, out.terminated | out.truncated)


def test_terminated_stays_false_on_capture():
    # the evader spawned next to a drone: captured from the first step on, the episode runs on
    tasks = TaskBatch.single([[0.0, 0.0, 0.5], [0.5, 0.0, 0.5], [-0.5, 0.0, 0.5], [0.0, 0.5, 0.5]],
                             [0.05, 0.0, 0.5], evader_speed=0.0)
    env = PursuitEvasionEnv(1, EnvConfig(episode_length=10))
    env.reset(tasks)
    out = env.step(torch.zeros(1, 4, 4))
    assert bool(out.info["captured"][0]) and not out.terminated.any() and not out.truncated.any()


@pytest.mark.parametrize("profile", ["release", "paper"])
def test_render_is_a_top_view_image_that_follows_the_state(profile):
    env = PursuitEvasionEnv(2, PROFILES[profile], task_sampler=TrainingTaskSampler(), seed=4)
    env.reset()
    first = env.render(env_index=1)
    assert env.render().shape == first.shape  # env 0 by default
    assert first.dtype == np.uint8 and first.ndim == 3 and first.shape[2] == 3 and first.shape[0] > 100
    assert len(np.unique(first.reshape(-1, 3), axis=0)) > 8  # white, black, drones, evader, ...
    for _ in range(20):
        env.step(torch.rand(2, 4, 4) * 2 - 1)
    later = env.render(env_index=1)
    assert later.shape == first.shape and not np.array_equal(later, first)
    with pytest.raises(ValueError, match="rgb_array"):
        env.render(mode="human")
    with pytest.raises(IndexError):
        env.render(env_index=2)


def test_per_env_seeds_seed_each_copy_on_its_own():
    """reset(seed=[s_0, ..., s_{E-1}]): copy i's task is the sampler's draw from seed s_i alone (the
    other copies' seeds do not matter), the whole reset is reproducible, bad lists are refused."""
    from dualcl.env.task import TaskBatch
    a, b = make_env(4), make_env(4)
    a.reset(seed=[11, 12, 13, 14])
    b.reset(seed=[21, 12, 23, 14])
    for name in ("drone_pos", "evader_pos", "obstacle_xy", "obstacle_active"):
        x, y = getattr(a.tasks, name), getattr(b.tasks, name)
        assert torch.equal(x[1], y[1]) and torch.equal(x[3], y[3]), name
    assert not torch.equal(a.tasks.drone_pos[0], b.tasks.drone_pos[0])
    one = TrainingTaskSampler().sample(1, torch.Generator().manual_seed(12))
    assert torch.equal(a.tasks.drone_pos[1:2], one.drone_pos) and torch.equal(a.tasks.evader_pos[1:2], one.evader_pos)
    # the same list replays the same run, automatic resets included (the env's generator is seeded too)
    c, d = make_env(4, EnvConfig(episode_length=3)), make_env(4, EnvConfig(episode_length=3), seed=99)
    outs = []
    for env in (c, d):
        env.reset(seed=[1, 2, 3, 4])
        for _ in range(7):
            out = env.step(torch.zeros(4, 4, 4))
        outs.append(out.obs)
    assert torch.equal(outs[0], outs[1])
    for bad, err, msg in (([1, 2], ValueError, "2 per-env seeds for 4 envs"), ([1, 2, 3, -4], ValueError, "-4"),
                          ([1, 2, 3, 4.5], ValueError, "4.5"), ("7", TypeError, "seed must be an int"),
                          (-3, ValueError, "seed must be >= 0")):
        with pytest.raises(err, match=msg):
            c.reset(seed=bad)
