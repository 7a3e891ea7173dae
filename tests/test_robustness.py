"""`dualcl experiment robustness` (dualcl/eval/robustness.py): one perturbation per row, the
same tasks in each, the 50 Hz row keeping the episode's duration, records that say what ran."""
import json
import time
from pathlib import Path

import pytest

from dualcl.cli import main
from dualcl.env.profiles import WorldConfig
from dualcl.env.pursuit import EnvConfig
from dualcl.eval.robustness import PERTURBATIONS, perturbed_config

SHIPPED = Path(__file__).parents[1] / "docs" / "results" / "mappo-runs" / "fast-paper-bf16-s0"


def test_the_perturbations_are_the_asked_ones_one_field_each():
    worlds = [w for _, w in PERTURBATIONS]
    assert worlds[0] == {} and all(len(w) == 1 for w in worlds[1:])
    got = sorted((k, v) for w in worlds[1:] for k, v in w.items())
    asked = sorted([("mass_scale", v) for v in (0.8, 0.9, 1.1, 1.2)] + [("thrust_scale", 0.9), ("thrust_scale", 1.1)]
                   + [("rotor_tau_scale", 0.5), ("rotor_tau_scale", 2.0)]
                   + [("action_latency", k) for k in (1, 2, 3)] + [("pos_noise", v) for v in (0.01, 0.02, 0.05)]
                   + [("dt", 0.02)])
    assert got == asked


def test_a_new_dt_keeps_the_duration_and_the_rest_of_the_world():
    base = EnvConfig(episode_length=800, world=WorldConfig("paper", downwash=0.1))
    c = perturbed_config(base, {"dt": 0.02})
    assert (c.dt, c.world.dt, c.episode_length) == (0.02, 0.02, 640)  # 800 x 0.016 = 640 x 0.02 = 12.8 s
    assert c.world.profile == "paper" and c.world.downwash == 0.1 and c.rewards == base.rewards
    c = perturbed_config(base, {"mass_scale": 1.1})
    assert (c.dt, c.episode_length, c.world.mass_scale) == (0.016, 800, [1.1, 1.1])
    assert base.world.mass_scale == [1.0, 1.0]  # the base is not touched


def test_the_command_writes_the_table_with_its_command_cpu_and_date(tmp_path, capsys):
    """The shipped policy in its own world (paper) and task (read from its checkpoint: Empty,
    d_c 0.3, v_e 1.0), 2 episodes x 10 steps per row: the records say what ran."""
    rc = main(["experiment", "robustness", "--methods", str(SHIPPED), "--profile", "paper", "--episodes", "2",
               "--seeds", "0", "--steps", "10", "--threads", "1", "--no-progress", "--out", str(tmp_path)])
    assert rc == 0
    data = json.loads((tmp_path / "robustness.json").read_text())
    assert data["task"] == {"scenario": "empty", "catch_radius": 0.3, "evader_speed": 1.0,
                            "trained_on": ["empty", 0.3, 1.0]}
    assert [r["label"] for r in data["rows"]] == [label for label, _ in PERTURBATIONS]
    by_label = {r["label"]: r for r in data["rows"]}
    fifty = by_label["50 Hz control (dt 0.02 s)"]
    assert (fifty["dt"], fifty["episode_length"]) == (0.02, 8)  # 10 x 0.016 s = 8 x 0.02 s
    assert fifty["env_config"]["world"]["dt"] == 0.02 and fifty["env_config"]["world"]["profile"] == "paper"
    assert by_label["action latency 2 steps"]["env_config"]["world"]["action_latency"] == [2, 2]
    md = (tmp_path / "robustness.md").read_text()
    assert data["command"] in md and data["command"].startswith("dualcl experiment robustness --methods")
    assert data["device_name"] in md and time.strftime("%Y-%m-%d") in md
    for row in data["rows"]:  # each row's cell is its JSON summary
        r = row["results"][str(SHIPPED)]
        assert f"| {row['label']} |" in md and r["summary"]["capture_rate"]["text"] in md
        # capture time in seconds: the capture timestep (steps) x that row's dt (float64 through JSON: default rel)
        assert r["capture_time_s"]["mean"] == pytest.approx(r["summary"]["capture_timestep"]["mean"] * row["dt"])


def test_a_policy_without_a_training_task_needs_the_task_and_other_experiments_refuse_it(tmp_path, capsys):
    assert main(["experiment", "robustness", "--methods", "hover", "--episodes", "1", "--seeds", "0",
                 "--steps", "2", "--out", str(tmp_path)]) == 2
    assert "records no training task: give --scenarios NAME, --catch-radius and --evader-speed" in capsys.readouterr().err
    assert main(["experiment", "table", "--methods", "hover", "--catch-radius", "0.3", "--episodes", "1",
                 "--steps", "2", "--out", str(tmp_path)]) == 2
    assert "--catch-radius / --evader-speed apply to `experiment robustness` only" in capsys.readouterr().err
    assert main(["experiment", "robustness", "--methods", "hover", "--scenarios", "empty", "1-central-tower",
                 "--out", str(tmp_path)]) == 2
    assert "robustness plays one scenario, got 2" in capsys.readouterr().err
