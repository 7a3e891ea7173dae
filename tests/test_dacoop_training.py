"""DACOOP in the trainer: `policy: dacoop` wraps the env in DACOOPEnv, the storage holds one index per
drone, a run resumes bit for bit, and its checkpoint plays through `dualcl eval --policy RUN`."""
import json
from pathlib import Path

import pytest
import torch
import yaml
from run_compare import metric_rows, same_tree

from dualcl.env.pursuit import OBS_DIM
from dualcl.policies.dacoop import DACOOPConfig, DACOOPEnv, DACOOPPolicy, dacoop_actions, fixed_index_policy
from dualcl.policies.networks import CategoricalActor
from dualcl.policies.checkpoint import load_checkpoint
from dualcl.config import from_dict
from dualcl.train.config import TrainConfig, check_policy
from dualcl.train.trainer import Trainer

ROOT = Path(__file__).resolve().parents[1]
# the training distribution (obstacles: mu matters) at an easy task, tiny networks, 2 updates
TINY = {
    "seed": 5, "threads": 1, "episode_length": 24, "policy": "dacoop",
    "dacoop": {"mu": [0.0, 1.0], "lam": [0.1, 0.5, 1.5]},  # a 2 x 3 grid: the config's grid is used
    "task": {"scenario": "train", "catch_radius": 0.3, "evader_speed": 1.0},
    "ppo": {"num_envs": 6, "rollout_steps": 10, "minibatches": 3, "epochs": 2, "actor_hidden": [32, 32],
            "critic_hidden": [32, 32], "action_type": "categorical", "num_actions": 6},
    "eval_every_frames": 0, "final_eval_episodes": 0, "checkpoint_minutes": 0.0,
}
PER_ITER = 60


def _cfg(**over):
    data = json.loads(json.dumps(TINY))
    for k, v in over.items():
        if isinstance(v, dict):
            data[k] = {**data.get(k, {}), **v}
        else:
            data[k] = v
    return from_dict(TrainConfig, data)


def test_dacoop_config_is_checked_against_the_learner_head():
    with pytest.raises(ValueError, match="policy = dacoop needs ppo.action_type = categorical and ppo.num_actions = 6"):
        check_policy(_cfg(ppo={"action_type": "gaussian"}))
    with pytest.raises(ValueError, match="num_actions = 6 .*got 'categorical' and 12"):
        check_policy(_cfg(ppo={"num_actions": 12}))
    with pytest.raises(ValueError, match="needs a discrete-action env: set policy = dacoop"):
        check_policy(_cfg(policy="mappo"))
    with pytest.raises(ValueError, match="policy = 'dqn'"):
        check_policy(_cfg(policy="dqn"))
    check_policy(from_dict(TrainConfig, {}))  # the defaults: mappo + gaussian
    check_policy(from_dict(TrainConfig, yaml.safe_load((ROOT / "configs/dacoop.yaml").read_text())))


def test_dacoop_run_trains_on_indices_and_resumes_bitwise(tmp_path):
    full = _cfg(frames=2 * PER_ITER)
    a = Trainer(full, tmp_path / "a", progress=False)
    assert isinstance(a.env, DACOOPEnv) and a.env.dacoop == DACOOPConfig((0, 1), (0.1, 0.5, 1.5))
    assert isinstance(a.learner.actor, CategoricalActor) and a.learner.act_dim == 1
    assert a.storage.actions.shape == (10, 6, 4, 1)  # one float-encoded index per drone and step
    a.run()
    st = a.storage.actions
    assert torch.equal(st, st.round()) and st.min() >= 0 and st.max() <= 5 and len(torch.unique(st)) > 1
    # interrupted after update 1, resumed to 2: the same weights, Adam state, generators, metrics
    Trainer(_cfg(frames=PER_ITER), tmp_path / "b", progress=False).run()
    b = Trainer(full, tmp_path / "b", resume=True, progress=False)
    assert b.counters["updates"] == 1
    b.run()
    (ta, ma), (tb, mb) = load_checkpoint(tmp_path / "a"), load_checkpoint(tmp_path / "b")
    assert ma["counters"]["updates"] == mb["counters"]["updates"] == 2
    assert same_tree(ta, tb)
    assert metric_rows(tmp_path / "a") == metric_rows(tmp_path / "b")
    assert ma["config"]["policy"] == "dacoop" and ma["config"]["dacoop"]["lam"] == [0.1, 0.5, 1.5]


@pytest.fixture(scope="module")
def dacoop_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("dacoop") / "run"
    Trainer(_cfg(frames=2 * PER_ITER), run, progress=False).run()
    return run


def test_checkpoint_loads_as_the_apf_with_the_chosen_weights(dacoop_run):
    from dualcl.env.pursuit import EnvConfig
    from dualcl.eval.specs import load_policy_spec
    policy, info = load_policy_spec(str(dacoop_run), config=EnvConfig(), deterministic=True)
    assert isinstance(policy, DACOOPPolicy)
    assert info["dacoop_grid"] == {"mu": [0.0, 1.0], "lam": [0.1, 0.5, 1.5]}
    assert info["actions"] == "most probable index"
    tensors, _ = load_checkpoint(dacoop_run)
    assert same_tree(policy.actor.state_dict(), tensors["learner"]["actor"])
    # each drone flies exactly the APF of its most probable index: (mu, lam) from the run's grid
    obs = torch.randn(7, 4, OBS_DIM)
    idx = policy.actor.logits(obs).argmax(-1)
    out = policy(obs)
    assert out.shape == (7, 4, 4)
    assert torch.equal(out, dacoop_actions(obs, idx, policy.dacoop, policy.apf))
    for i in torch.unique(idx).tolist():
        m = idx == i
        assert torch.equal(out[m], fixed_index_policy(i, policy.dacoop)(obs)[m])
    # sampled (the default, as trained): indices from the actor's softmax, reproducible by seed
    sampled, _ = load_policy_spec(str(dacoop_run), config=EnvConfig())
    again, _ = load_policy_spec(str(dacoop_run), config=EnvConfig())
    assert info["class"] == "DACOOPPolicy" and not sampled.deterministic
    assert torch.equal(sampled(obs), again(obs))


def test_dualcl_eval_plays_the_dacoop_checkpoint(dacoop_run, tmp_path):
    from dualcl.cli import main
    from dualcl.env.pursuit import EnvConfig
    from dualcl.env.scenarios import get_scenario
    from dualcl.eval.evaluate import evaluate
    from dualcl.eval.specs import load_policy_spec
    out = tmp_path / "eval.json"
    assert main(["eval", "--policy", str(dacoop_run), "--scenario", "3-central-tower", "--catch-radius", "0.3",
                 "--evader-speed", "1.0", "--episodes", "3", "--seeds", "0", "--steps", "20", "--no-progress",
                 "--json", str(out)]) == 0
    record = json.loads(out.read_text())
    assert record["policy"]["class"] == "DACOOPPolicy" and record["policy"]["actions"] == "sampled index"
    got = record["results"]["3-central-tower"]["per_seed"][0]
    # the same numbers as playing the loaded policy directly (the CLI loads this policy, no other)
    policy, _ = load_policy_spec(str(dacoop_run), config=EnvConfig(episode_length=20))
    ref = evaluate(policy, get_scenario("3-central-tower", 0.3, 1.0), 3, (0,), config=EnvConfig(episode_length=20),
                   progress=False)["per_seed"][0]
    for k in ("capture_rate", "capture_timestep", "min_distance", "collisions"):
        assert got[k] == ref[k], k
    assert 0 < got["min_distance"] < 10  # the drones flew (a closest approach inside the arena)


def test_dualcl_eval_deterministic_plays_the_most_probable_index(dacoop_run, tmp_path):
    """`dualcl eval --deterministic` on a DACOOP run plays each drone's argmax index (DACOOP's own
    greedy evaluation, argmax Q): the numbers of the policy whose every drone flies the APF of
    ``argmax(logits)``, which differ from the sampled default's on the same seed."""
    from dualcl.cli import main
    from dualcl.env.pursuit import EnvConfig
    from dualcl.env.scenarios import get_scenario
    from dualcl.eval.evaluate import evaluate
    from dualcl.eval.specs import load_policy_spec
    out = tmp_path / "eval.json"
    args = ["eval", "--policy", str(dacoop_run), "--scenario", "3-central-tower", "--catch-radius", "0.3",
            "--evader-speed", "1.0", "--episodes", "3", "--seeds", "0", "--steps", "20", "--no-progress"]
    assert main(args + ["--deterministic", "--json", str(out)]) == 0
    record = json.loads(out.read_text())
    assert record["policy"]["actions"] == "most probable index"
    cfg = EnvConfig(episode_length=20)
    greedy, _ = load_policy_spec(str(dacoop_run), config=cfg)
    greedy.deterministic = True  # the sampled policy's actor, argmax instead of a draw
    obs = torch.randn(5, 4, OBS_DIM)
    assert torch.equal(greedy.indices(obs), greedy.actor.logits(obs).argmax(-1))
    sampler = get_scenario("3-central-tower", 0.3, 1.0)
    ref = evaluate(greedy, sampler, 3, (0,), config=cfg, progress=False)["per_seed"][0]
    got = record["results"]["3-central-tower"]["per_seed"][0]
    for k in ("capture_rate", "capture_timestep", "min_distance", "collisions"):
        assert got[k] == ref[k], k
    sampled, _ = load_policy_spec(str(dacoop_run), config=cfg)
    other = evaluate(sampled, sampler, 3, (0,), config=cfg, progress=False)["per_seed"][0]
    assert other["min_distance"] != ref["min_distance"]  # the flag changed what was played


def test_trainer_evaluates_dacoop_through_its_policy(tmp_path):
    """The trainer's periodic / final evaluation plays the DACOOP policy (CTBR from the indices)."""
    res = Trainer(_cfg(frames=PER_ITER, final_eval_episodes=2, final_eval_seeds=[0]), tmp_path / "r",
                  progress=False).run()
    assert 0 <= res["final_eval"]["capture_rate"]["mean"] <= 1
    assert json.loads((tmp_path / "r" / "final_eval.json").read_text())["summary"]["capture_rate"]["mean"] == \
        res["final_eval"]["capture_rate"]["mean"]


@pytest.mark.slow
def test_two_worker_dacoop_run_resumes_bitwise(tmp_path):
    """workers: 2 (as configs/dacoop.yaml): each worker wraps its own envs; resume is bitwise too."""
    from dualcl.train.trainer import train
    train(_cfg(frames=2 * PER_ITER, workers=2), tmp_path / "a", progress=False)
    train(_cfg(frames=PER_ITER, workers=2), tmp_path / "b", progress=False)
    train(_cfg(frames=2 * PER_ITER, workers=2), tmp_path / "b", resume=True, progress=False)
    (ta, ma), (tb, mb) = load_checkpoint(tmp_path / "a"), load_checkpoint(tmp_path / "b")
    assert len(ta["workers"]) == 2 and ma["counters"]["updates"] == mb["counters"]["updates"] == 2
    assert same_tree(ta, tb)
    assert not torch.equal(ta["workers"][0]["obs"], ta["workers"][1]["obs"])  # the workers' own envs


def test_direct_loaders_take_a_dacoop_run_and_export_refuses_it(dacoop_run, tmp_path):
    """checkpoint.load_policy / registry.resolve_policy give the same DACOOPPolicy as the CLI's loader;
    `dualcl export` (CTBR actors only) refuses the run with one line naming it."""
    from dualcl.cli import main
    from dualcl.env.pursuit import EnvConfig
    from dualcl.eval.specs import load_policy_spec
    from dualcl.policies.registry import resolve_policy
    from dualcl.policies.checkpoint import load_policy
    ref, _ = load_policy_spec(str(dacoop_run), config=EnvConfig(), deterministic=True)
    obs = torch.randn(5, 4, OBS_DIM)
    for policy in (load_policy(dacoop_run, deterministic=True), resolve_policy(str(dacoop_run), deterministic=True)):
        assert isinstance(policy, DACOOPPolicy)
        assert torch.equal(policy(obs), ref(obs))
    assert main(["export", str(dacoop_run), "--out", str(tmp_path / "x")]) == 2
    assert not (tmp_path / "x" / "policy.onnx").exists()
