"""dacoop.start: tuned (ours, not DACOOP's): a fresh DACOOP actor puts start_prob on the grid index of
the world profile's tuned APF, so its greedy choice flies that APF exactly; resume and init_from keep
their own actor; a grid without the tuned APF is refused before training; and after a short training
from that start the greedy chooser catches at least as often as the tuned APF on a fixed layout."""
import json
import math

import pytest
import torch
import yaml
from run_compare import same_tree

from dualcl.config import from_dict
from dualcl.env.profiles import WorldConfig
from dualcl.env.pursuit import OBS_DIM, STATE_DIM, EnvConfig, PursuitEvasionEnv
from dualcl.env.scenarios import TrainingTaskSampler
from dualcl.policies.checkpoint import load_checkpoint
from dualcl.policies.dacoop import DACOOPConfig, DACOOPPolicy, start_distribution, tuned_index
from dualcl.policies.heuristics import make_heuristic
from dualcl.train.config import DACOOPGridConfig, TrainConfig, load_config
from dualcl.train.mappo import MAPPO
from dualcl.train.trainer import Trainer

GRID = {"mu": [0.0, 0.5, 1.0], "lam": [0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.7, 1.0]}  # configs/dacoop.yaml's
TINY = {
    "seed": 3, "threads": 1, "episode_length": 24, "policy": "dacoop", "world": {"profile": "paper"},
    "dacoop": {**GRID, "start": "tuned", "start_prob": 0.9},
    "task": {"scenario": "train", "catch_radius": 0.3, "evader_speed": 1.0},
    "ppo": {"num_envs": 6, "rollout_steps": 10, "minibatches": 3, "epochs": 2, "actor_hidden": [32, 32],
            "critic_hidden": [32, 32], "action_type": "categorical", "num_actions": 24},
    "eval_every_frames": 0, "final_eval_episodes": 0, "checkpoint_minutes": 0.0,
}
PER_ITER = 60  # env-steps per update (6 envs x 10 steps)


def _cfg(**over):
    data = json.loads(json.dumps(TINY))
    for k, v in over.items():
        data[k] = {**data[k], **v} if isinstance(v, dict) and isinstance(data.get(k), dict) else v
    return from_dict(TrainConfig, data)


def _target(index: int, p: float = 0.9, n: int = 24) -> torch.Tensor:
    out = torch.full((n,), (1 - p) / (n - 1))
    out[index] = p
    return out


def _apf_observations(world, steps=30):
    """Observations of 16 training-distribution tasks (obstacles: mu matters) along the tuned APF's flight."""
    env = PursuitEvasionEnv(16, EnvConfig(episode_length=400, world=world), task_sampler=TrainingTaskSampler(0.12, 2.4))
    apf = make_heuristic("apf", world=world)
    obs, _ = env.reset()
    out = []
    for _ in range(steps):
        out.append(obs)
        obs = env.step(apf(obs)).obs
    return torch.cat(out)


def test_the_recipe_grid_holds_both_profiles_tuned_apf():
    """configs/dacoop.yaml's 3 x 8 grid: index i -> (mu[i // 8], lam[i % 8]); the paper world's tuned APF
    (0.5, 0.3) is index 1 x 8 + 3 = 11, the release world's (1.0, 0.3) is 2 x 8 + 3 = 19."""
    cfg = load_config("configs/dacoop.yaml")
    assert cfg.dacoop.mu == GRID["mu"] and cfg.dacoop.lam == GRID["lam"] and cfg.ppo.num_actions == 24
    assert cfg.dacoop.start == "tuned" and cfg.rewards.approach_weight == 1.0
    grid = cfg.dacoop.grid()
    assert tuned_index(grid, make_heuristic("apf", world=WorldConfig("paper"))) == 11
    assert tuned_index(grid, make_heuristic("apf", world=WorldConfig("release"))) == 19
    # a config without the new keys means what it meant: the release's 2 x 6 grid, the uniform start
    old = DACOOPGridConfig()
    assert old.grid() == DACOOPConfig() and old.start == "uniform" and old.start_probs(None) is None


@pytest.mark.parametrize("profile,index", [("paper", 11), ("release", 19)])
def test_fresh_tuned_actor_is_the_tuned_apf(tmp_path, profile, index):
    """The fresh actor's softmax is the target for every observation (random ones far from the data
    too): float32 log / exp rounding, a few ulps of 1 (tolerance 1e-6). Greedy, DACOOPPolicy flies
    exactly (bit for bit) the tuned APFPolicy's actions on the same observations."""
    world = WorldConfig(profile)
    t = Trainer(_cfg(world={"profile": profile}), tmp_path / "r", progress=False)
    actor = t.learner.actor
    rand = torch.randn(64, 4, OBS_DIM) * 5
    obs = _apf_observations(world)
    for o in (rand, obs):
        probs = torch.softmax(actor.logits(o), -1)
        assert torch.allclose(probs, _target(index).expand_as(probs), rtol=0, atol=1e-6)
    apf = make_heuristic("apf", world=world)
    greedy = DACOOPPolicy(actor, t.env.dacoop, make_heuristic("apf", world=world), deterministic=True)
    assert torch.equal(greedy.indices(obs), torch.full(obs.shape[:2], index))
    assert torch.equal(greedy(obs), apf(obs))
    # (the learner's own head is that actor: its first rollout samples from this distribution)
    assert t.learner.actor is actor and t.env.dacoop.weights(index) == (apf.mu, apf.lam)


def test_uniform_start_leaves_the_fresh_actor_as_built(tmp_path):
    """start: uniform (the default) is today's actor, bit for bit: the learner's own init from its seed."""
    cfg = _cfg(dacoop={"start": "uniform", "start_prob": None})
    t = Trainer(cfg, tmp_path / "r", progress=False)
    ref = MAPPO(cfg.ppo, OBS_DIM, STATE_DIM, 4, seed=cfg.seed)
    assert same_tree(t.learner.actor.state_dict(), ref.actor.state_dict())
    assert t.learner.actor.net[-1].weight.abs().max() > 0  # the orthogonal head, gain 0.01


def test_grid_without_the_tuned_apf_is_refused_before_training(tmp_path):
    """The release's 2 x 6 grid lacks the paper world's tuned (0.5, 0.3): refused naming both, before
    the run writes its config."""
    cfg = _cfg(dacoop={"mu": [0.0, 1.0], "lam": [0.1, 0.3, 0.5, 0.7, 1.0, 1.5]}, ppo={"num_actions": 12})
    with pytest.raises(ValueError, match=r"grid mu \[0.0, 1.0\] x lam \[0.1, 0.3, 0.5, 0.7, 1.0, 1.5\] does not "
                                         r"hold the tuned APF's \(mu, lam\) = \(0.5, 0.3\)"):
        Trainer(cfg, tmp_path / "r", progress=False)
    assert not (tmp_path / "r" / "config.yaml").exists()
    # the same grid is fine in the release world: its tuned (1.0, 0.3) is index 7
    Trainer(_cfg(dacoop=cfg.dacoop.__dict__, ppo={"num_actions": 12}, world={"profile": "release"}),
            tmp_path / "ok", progress=False)


@pytest.mark.parametrize("key,value,message", [
    ("start", "bc", "dacoop.start = 'bc': expected one of uniform, tuned"),
    ("start_prob", 1.0, r"dacoop.start_prob = 1.0: a probability in \(0, 1\)"),
    ("start_prob", 0.0, r"dacoop.start_prob = 0.0: a probability in \(0, 1\)"),
    ("start_prob", True, r"dacoop.start_prob = True: a probability in \(0, 1\)"),
])
def test_start_options_are_checked(key, value, message):
    with pytest.raises(ValueError, match=message):
        DACOOPGridConfig(**{**GRID, "start": "tuned", "start_prob": 0.9, key: value})
    # across the two keys: checked when a new run asks for its start (before its first env-step)
    apf = make_heuristic("apf", world=WorldConfig("paper"))
    with pytest.raises(ValueError, match="dacoop.start = 'tuned' with dacoop.start_prob = None: start tuned needs"):
        DACOOPGridConfig(**GRID, start="tuned").start_probs(apf)
    with pytest.raises(ValueError, match="start_prob = 0.9: .*start uniform takes none"):
        DACOOPGridConfig(**GRID, start_prob=0.9).start_probs(apf)  # (it would do nothing)


def test_start_prob_must_favour_the_tuned_index():
    """start_prob <= 1 / A would not make the tuned APF the greedy choice: refused, naming the bound."""
    grid, apf = DACOOPGridConfig(**GRID).grid(), make_heuristic("apf", world=WorldConfig("paper"))
    with pytest.raises(ValueError, match=r"dacoop.start_prob = 0.04: must lie in \(1 / 24, 1\)"):
        start_distribution(grid, apf, 0.04)
    p = start_distribution(grid, apf, 0.5)
    assert p[11] == 0.5 and torch.allclose(p.sum(), torch.tensor(1.0, dtype=torch.float64), atol=1e-15)


def test_resume_and_init_from_keep_their_actor(tmp_path):
    """On resume the checkpoint's actor goes on (a run interrupted after update 1 and resumed to 2 is
    bit for bit the straight run: the start is not applied again); init_from starts from the source's
    actor, not from the tuned start."""
    Trainer(_cfg(frames=2 * PER_ITER, rewards={"approach_weight": 1.0}), tmp_path / "a", progress=False).run()
    Trainer(_cfg(frames=PER_ITER, rewards={"approach_weight": 1.0}), tmp_path / "b", progress=False).run()
    Trainer(_cfg(frames=2 * PER_ITER, rewards={"approach_weight": 1.0}), tmp_path / "b", resume=True,
            progress=False).run()
    (ta, _), (tb, _) = load_checkpoint(tmp_path / "a"), load_checkpoint(tmp_path / "b")
    assert same_tree(ta, tb)
    src = tmp_path / "src"
    Trainer(_cfg(frames=PER_ITER, dacoop={"start": "uniform", "start_prob": None}), src, progress=False).run()
    warm = Trainer(_cfg(init_from=str(src)), tmp_path / "warm", progress=False)
    assert same_tree(warm.learner.actor.state_dict(), load_checkpoint(src)[0]["learner"]["actor"])


# A fixed layout that is not a test layout (one tall tower off centre, one low one), at d_c 0.2 and
# v_e 2.4 in the paper world, where the tuned APF catches about 0.6 in 200 steps.
LAYOUT = {"name": "dacoop-check", "obstacles": [{"x": 0.0, "y": 0.6, "height": 1.2}, {"x": -0.6, "y": 0.0,
                                                                                       "height": 0.6}]}
EPISODES = 200


@pytest.mark.slow
def test_short_training_from_the_tuned_start_keeps_the_apf_capture_rate(tmp_path):
    """4 PPO updates (16 envs x 50 steps each) from the tuned start with the approach term, on the fixed
    layout; then the greedy chooser (as `dualcl eval --deterministic` loads it) and the tuned APF play
    the same 200 tasks with the same env seed. Bound: the paired difference of two capture flags has
    variance at most 2 p (1 - p) <= 0.5 when the two rates are equal and the outcomes independent (the
    pairing only lowers it), so its mean's standard error is at most sqrt(0.5 / 200) = 0.05; the
    chooser must be no lower than the APF by more than 2 SE = 0.10."""
    from dualcl.env.scenario_specs import load_scenario_file, test_layout_of
    from dualcl.env.scenarios import get_scenario
    from dualcl.eval.evaluate import play_tasks
    from dualcl.eval.specs import load_policy_spec
    layout = tmp_path / "layout.yaml"
    layout.write_text(yaml.safe_dump(LAYOUT))
    assert test_layout_of(load_scenario_file(layout)) is None
    d_c, v_e, steps = 0.2, 2.4, 200
    cfg = _cfg(frames=4 * 16 * 50, episode_length=steps, rewards={"approach_weight": 1.0},
               task={"scenario": str(layout), "catch_radius": d_c, "evader_speed": v_e},
               ppo={"num_envs": 16, "rollout_steps": 50, "minibatches": 4, "actor_hidden": [64, 64],
                    "critic_hidden": [64, 64]})
    run = tmp_path / "run"
    Trainer(cfg, run, progress=False).run()
    tensors, meta = load_checkpoint(run)
    assert meta["counters"]["updates"] == 4
    world = WorldConfig("paper")
    env_cfg = EnvConfig(episode_length=steps, world=world)
    chooser, info = load_policy_spec(str(run), config=env_cfg, deterministic=True)
    assert info["actions"] == "most probable index"
    assert chooser.actor.net[-1].weight.abs().max() > 0  # PPO moved the head off its zeroed start
    tasks = get_scenario(layout, d_c, v_e).sample(EPISODES, torch.Generator().manual_seed(0))
    got = play_tasks(chooser, tasks, 0, config=env_cfg)["captured"].float()
    ref = play_tasks(make_heuristic("apf", world=world), tasks, 0, config=env_cfg)["captured"].float()
    assert 0.15 < ref.mean() < 0.85  # not a layout where any chooser ties the APF at 0 or 1
    bound = 2 * math.sqrt(0.5 / EPISODES)
    assert abs(bound - 0.10) < 1e-12
    assert got.mean() >= ref.mean() - bound, (got.mean(), ref.mean())
