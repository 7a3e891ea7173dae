"""The `dualcl` command end to end on tiny settings."""
import json

import pytest

from dualcl.cli import main


def test_render_writes_png_gif_and_metrics(tmp_path, capsys):
    rc = main(["render", "--scenario", "3-central-tower", "--policy", "hover", "--steps", "40",
               "--out", str(tmp_path), "--seed", "3"])
    assert rc == 0
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["scenario"] == "3-central-tower" and m["policy"] == "hover" and m["seed"] == 3
    # A hovering swarm spawned on free cells: no drone starts within d_c (cells are 0.15 m apart,
    # d_c = 0.12) and the evader flees, so there is no capture in 40 steps.
    assert m["captured"] is False and m["capture_step"] == 40
    assert (tmp_path / "3-central-tower-hover.png").stat().st_size > 10_000
    assert (tmp_path / "3-central-tower-hover.gif").exists()
    assert "not captured in 40 steps" in capsys.readouterr().out


@pytest.mark.parametrize("argv,message", [
    (["render", "--policy", "nope"], "unknown policy 'nope'; built-in policies:"),
    (["render", "--scenario", "nope"], "unknown scenario 'nope'; valid names: empty"),
    (["render", "--policy", "runs/missing-run"], "no such run folder or checkpoint"),
])
def test_bad_names_are_listed(argv, message, tmp_path, capsys):
    assert main(argv + ["--out", str(tmp_path), "--steps", "5", "--video", "none"]) == 2
    assert message in capsys.readouterr().err


def test_bench_sim_runs_and_writes_json(tmp_path):
    out = tmp_path / "bench.json"
    assert main(["bench", "sim", "--envs", "8", "--steps", "5", "--loop-envs", "2", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    rows = [r for r in data["rows"] if r["envs"] == 8]
    assert rows and rows[0]["env_steps_per_s"] > 0
    assert data["reset"]["sample_and_reset_ms_median"] > 0
