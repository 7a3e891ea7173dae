"""`dualcl experiment` keeps each finished cell (policy x scenario / sweep point) on disk at once and
reuses it on a rerun only when nothing that decides its episodes changed (dualcl/eval/cells.py)."""
import json

import pytest

import dualcl.eval.experiments as experiments
from dualcl.cli import main
from dualcl.eval.cells import cell_key, policy_identity

TABLE = ["experiment", "table", "--methods", "hover", "chase", "--scenarios", "empty", "1-central-tower",
         "--episodes", "3", "--steps", "5", "--seeds", "0", "--no-progress"]


@pytest.fixture
def played(monkeypatch):
    """The labels of the cells that were really played (evaluate called), in order."""
    calls = []
    real = experiments.evaluate

    def counting(policy, sampler, episodes, seeds, device, config, progress, label="eval", compile_env=False):
        calls.append(label)
        return real(policy, sampler, episodes, seeds, device, config, progress, label=label,
                    compile_env=compile_env)
    monkeypatch.setattr(experiments, "evaluate", counting)
    return calls


def test_a_rerun_reuses_every_finished_cell_and_writes_the_same_table(tmp_path, played):
    out = tmp_path / "r"
    assert main([*TABLE, "--out", str(out)]) == 0
    assert len(played) == 4  # 2 methods x 2 scenarios
    cells = json.loads((out / "table.cells.json").read_text())["cells"]
    assert sorted(c["label"] for c in cells.values()) == sorted(played)
    first = json.loads((out / "table.json").read_text())
    assert first["cells"]["reused"] == []

    assert main([*TABLE, "--out", str(out)]) == 0
    assert len(played) == 4  # nothing played again
    second = json.loads((out / "table.json").read_text())
    assert second["results"] == first["results"] and second["per_seed"] == first["per_seed"]
    assert len(second["cells"]["reused"]) == 4
    assert "4 cells were played by an earlier run" in (out / "table.md").read_text()

    assert main([*TABLE, "--out", str(out), "--fresh"]) == 0  # --fresh plays them all again
    assert len(played) == 8


def test_a_changed_episode_count_seed_or_world_plays_the_cell_again(tmp_path, played):
    out = tmp_path / "r"
    base = ["experiment", "table", "--methods", "hover", "--scenarios", "empty", "--steps", "5",
            "--no-progress", "--out", str(out)]
    assert main([*base, "--episodes", "3", "--seeds", "0"]) == 0
    for changed in (["--episodes", "4", "--seeds", "0"], ["--episodes", "3", "--seeds", "1"],
                    ["--episodes", "3", "--seeds", "0", "--profile", "paper"]):
        n = len(played)
        assert main([*base, *changed]) == 0
        assert len(played) == n + 1, changed
    # the episode length is part of the world's config: 6 steps is another cell than 5
    n = len(played)
    assert main([*base[:-5], "--steps", "6", "--no-progress", "--out", str(out), "--episodes", "3",
                 "--seeds", "0"]) == 0
    assert len(played) == n + 1


def test_an_interrupted_sweep_goes_on_from_the_cells_it_finished(tmp_path, monkeypatch):
    out = tmp_path / "r"
    cmd = ["experiment", "sweep-radius", "--methods", "hover", "--values", "0.5", "0.3", "0.12",
           "--episodes", "2", "--steps", "4", "--seeds", "0", "--no-progress", "--out", str(out)]
    real, played, stop_at = experiments.evaluate, [], [2]

    def evaluate(*args, label="eval", **kwargs):
        played.append(label)
        if len(played) - 1 == stop_at[0]:
            raise KeyboardInterrupt  # Ctrl-C (or the session's end) during the third point
        return real(*args, label=label, **kwargs)
    monkeypatch.setattr(experiments, "evaluate", evaluate)
    with pytest.raises(KeyboardInterrupt):
        main(cmd)
    assert len(played) == 3
    kept = json.loads((out / "sweep-radius.cells.json").read_text())["cells"]
    assert len(kept) == 2 and not (out / "sweep-radius.json").exists()

    stop_at[0] = None
    assert main(cmd) == 0
    assert played[3:] == ["hover d_c=0.12 v_e=2.4"]  # only the point that had not finished
    result = json.loads((out / "sweep-radius.json").read_text())
    assert [p["catch_radius"] for p in result["results"]["hover"]] == [0.5, 0.3, 0.12]


def test_a_checkpoint_is_known_by_its_content_not_its_path(tmp_path):
    a, b, c = (tmp_path / n for n in "abc")
    for folder, content in ((a, b"weights one"), (b, b"weights one"), (c, b"weights two")):
        folder.mkdir()
        (folder / "checkpoint.pt").write_bytes(content)

    def info(path, frames):
        return {"spec": str(path), "kind": "checkpoint", "class": "GaussianPolicy", "path": str(path),
                "actions": "sampled", "frames": frames}
    # a kept run and its copy in runs/ (another path, another checkpoint age field) are the same policy
    assert policy_identity(info(a, 10)) == policy_identity(info(b, 99))
    assert policy_identity(info(a, 10)) != policy_identity(info(c, 10))  # retrained: other weights
    key = lambda i: cell_key(i, {"scenario": "empty"}, 3, [0], {"x": 1}, False, "cpu")
    assert key(info(a, 1)) == key(info(b, 2)) != key(info(c, 1))
    assert key(dict(info(a, 1), actions="mean")) != key(info(a, 1))


def test_a_broken_cell_file_is_refused_with_its_name(tmp_path):
    out = tmp_path / "r"
    out.mkdir()
    (out / "table.cells.json").write_text("{not json")
    with pytest.raises(ValueError, match="table.cells.json"):
        from dualcl.eval.cells import CellStore
        CellStore(out / "table.cells.json")
