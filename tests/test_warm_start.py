"""init_from: a new run starts from another run's actor, critic and value normaliser (a warm
start, e.g. to go on from a long run with another curriculum); everything else starts fresh."""
import pytest
import torch
import yaml
from run_compare import same_tree
from test_faults_records import PER_ITER, _tiny

from dualcl.cli import main
from dualcl.train.checkpoint import load_checkpoint


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    d = tmp_path_factory.mktemp("warm")
    cfg = d / "c.yaml"
    cfg.write_text(yaml.safe_dump(_tiny(frames=2 * PER_ITER)))
    assert main(["train", "--config", str(cfg), "--run-dir", str(d / "a"), "--no-progress"]) == 0
    return d / "a", cfg


def test_new_run_starts_from_the_source_weights_with_fresh_counters(source, tmp_path):
    from dualcl.train.trainer import Trainer, load_config
    run, cfg = source
    src, _ = load_checkpoint(run)
    t = Trainer(load_config(cfg, {"init_from": str(run), "seed": 9}), tmp_path / "b", progress=False)
    for part in ("actor", "critic", "value_norm"):
        mine = getattr(t.learner, part).state_dict()
        assert same_tree(mine, src["learner"][part]), part
    assert t.counters["frames"] == 0 and t.counters["updates"] == 0
    fresh = Trainer(load_config(cfg, {"seed": 9}), tmp_path / "c", progress=False)
    assert not same_tree(fresh.learner.actor.state_dict(), src["learner"]["actor"])  # it is not the default init
    # the optimizer starts fresh: no Adam moments yet
    assert t.learner.optimizer.state_dict()["state"] == {}
    t.release_lock(), fresh.release_lock()


def test_warm_started_run_trains_and_records_its_source(source, tmp_path):
    run, cfg = source
    b = tmp_path / "b"
    assert main(["train", "--config", str(cfg), "--run-dir", str(b), "--set", f"init_from={run}",
                 "--no-progress"]) == 0
    _, meta = load_checkpoint(b)
    assert meta["config"]["init_from"] == str(run) and meta["counters"]["frames"] == 2 * PER_ITER


def test_init_from_refuses_other_networks_and_missing_runs(source, tmp_path, capsys):
    run, cfg = source
    assert main(["train", "--config", str(cfg), "--run-dir", str(tmp_path / "x"), "--set",
                 "ppo.actor_hidden=[16, 16]", "--set", f"init_from={run}", "--no-progress"]) == 2
    assert "init_from" in capsys.readouterr().err and not (tmp_path / "x" / "checkpoint.pt").exists()
    assert main(["train", "--config", str(cfg), "--run-dir", str(tmp_path / "y"), "--set",
                 f"init_from={tmp_path / 'nope'}", "--no-progress"]) == 2
    assert "no such run folder or checkpoint" in capsys.readouterr().err
