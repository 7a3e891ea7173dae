"""Rows 12 and 15 (train part) of the reliability issue: every bad `dualcl train` value is one line
naming it, exit 2, before any env-step and before the run folder is created."""
import pytest
import yaml

from dualcl.cli import main
from test_faults_records import _tiny  # tests/ is on sys.path (pytest rootdir-relative import)


@pytest.fixture
def no_training(monkeypatch):
    import dualcl.train.trainer as trainer

    def train(*a, **k):
        raise AssertionError("training started although a value was bad")
    monkeypatch.setattr(trainer, "train", train)


@pytest.mark.parametrize("extra,needle", [
    (["--set", "threads=-2"], "threads = -2: must be a number >= 0"),
    (["--device", "gpu"], "--device gpu: unknown device"),
    (["--set", "eval_every_frames=60", "--set", "eval_episodes=-1"], "eval_episodes = -1: must be a number >= 1"),
    (["--set", "final_eval_episodes=5", "--set", "final_eval_seeds=[]"], "final_eval_seeds = []:"),
    (["--set", "final_eval_episodes=5", "--set", "final_eval_seeds=[2,2]"], "final_eval_seeds lists 2 twice"),
    (["--set", "eval_every_frames=60", "--set", "eval_seeds=[1,1]"], "eval_seeds lists 1 twice"),
    (["--seed", "99999999999999999999"], "seed = 99999999999999999999: a seed must be an integer in 0 .. 2**63-1"),
    (["--seed", "-1"], "seed = -1:"),
    (["--frames", "0"], "frames = 0: must be a number >= 1"),
    (["--set", "checkpoint_minutes=-1"], "checkpoint_minutes = -1.0: must be a number >= 0"),
    (["--set", "max_minutes=-0.5"], "max_minutes = -0.5"),
    (["--set", "final_eval_episodes=-5"], "final_eval_episodes = -5"),
    (["--set", "eval_every_frames=-1"], "eval_every_frames = -1"),
    (["--catch-radius", "-1"], "--catch-radius -1: the catch radius d_c must be a finite number > 0"),
    (["--evader-speed", "nan"], "the evader speed v_e must be a finite number >= 0"),
    (["--task", "1-central-tower", "--evader-speed", "1e30"], "1e+30"),
    (["--set", "threads=abc"], "threads"),
])
def test_bad_train_values_exit_2_naming_the_value(extra, needle, tmp_path, capsys, no_training):
    cfg = tmp_path / "c.yaml"
    cfg.write_text(yaml.safe_dump(_tiny(frames=60)))
    run = tmp_path / "run"
    assert main(["train", "--config", str(cfg), "--run-dir", str(run), "--no-progress", *extra]) == 2
    err = capsys.readouterr().err
    assert err.startswith("dualcl train: error: ") and needle in err and err.count("\n") == 1, err
    assert not run.exists()


def test_curriculum_values_are_checked(tmp_path, capsys, no_training):
    cfg = tmp_path / "c.yaml"
    cfg.write_text(yaml.safe_dump(_tiny(frames=60, task={"scenario": "train", "catch_radius": 0.3,
                                                         "evader_speed": 1.0},
                                        curriculum={"kind": "intrinsic", "threshold": 1.5})))
    assert main(["train", "--config", str(cfg), "--run-dir", str(tmp_path / "r"), "--no-progress"]) == 2
    assert "curriculum.threshold = 1.5: a capture rate in (0, 1]" in capsys.readouterr().err


def test_resume_with_another_run_dir_is_refused(tmp_path, capsys, no_training):
    a, b = tmp_path / "a", tmp_path / "b"
    assert main(["train", "--resume", str(a), "--run-dir", str(b)]) == 2
    err = capsys.readouterr().err
    assert f"--resume {a} --run-dir {b}: a resumed run stays in its own folder" in err
    assert not b.exists()


def test_resume_with_its_own_run_dir_is_accepted(tmp_path, capsys):
    """--run-dir naming the same folder is harmless: it gets as far as reading the checkpoint."""
    a = tmp_path / "a"
    assert main(["train", "--resume", str(a), "--run-dir", str(a) + "/"]) == 2
    assert "resumed run stays" not in capsys.readouterr().err  # refused for the missing checkpoint instead
