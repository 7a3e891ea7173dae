"""Bad values give one line naming the value and exit code 2, before any episode is played; outputs
are written atomically (the project's reliability issue: errors, not tracebacks)."""
import json
import os

import pytest
import torch

import dualcl.eval.experiments as experiments
from dualcl.cli import build_parser, main
from dualcl.machine import pick_device

FAST = ["--episodes", "2", "--steps", "5", "--no-progress"]


@pytest.fixture
def no_episodes(monkeypatch):
    """Fail the test if any episode is played (evaluation, render, bench)."""
    def played(*a, **k):
        raise AssertionError("an episode was played before the bad value was refused")
    monkeypatch.setattr(experiments, "evaluate", played)
    import dualcl.eval.rollout as rollout
    monkeypatch.setattr(rollout, "record_episode", played)
    import dualcl.bench.sim as sim
    import dualcl.bench.train as btrain
    monkeypatch.setattr(sim, "bench_loop", played)
    monkeypatch.setattr(btrain, "bench_mode", played)


def assert_refused(capsys, argv, *needles):
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith(f"dualcl {argv[0]}: error: "), err
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


def no_files(folder):
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*")) == []


# ---------------------------------------------------------------------- row 1: methods and sweep values
@pytest.mark.parametrize("argv,needles", [
    (["experiment", "table", "--methods", "chase", "foo", "--scenarios", "empty"], ["--methods foo", "'foo'"]),
    (["experiment", "table", "--methods", "chase", "runs/no-such-run-xyz"], ["runs/no-such-run-xyz"]),
    (["experiment", "sweep-radius", "--methods", "chase", "--values", "0.2", "0"], ["--values 0", "d_c"]),
    (["experiment", "sweep-radius", "--methods", "chase", "--values", "nan"], ["--values nan"]),
    (["experiment", "sweep-speed", "--methods", "chase", "--values", "-1"], ["--values -1", "v_e"]),
    (["experiment", "sweep-speed", "--methods", "chase", "--values", "inf"], ["--values inf"]),
    (["experiment", "robustness", "--methods", "chase", "--fresh"], ["--fresh", "robustness"]),
])
def test_experiment_refuses_bad_methods_and_values_before_episodes(argv, needles, tmp_path, capsys, no_episodes):
    out = tmp_path / "out"
    assert_refused(capsys, argv + ["--out", str(out), *FAST], *needles)
    assert not out.exists()


def test_run_sweep_checks_values_first(no_episodes):
    with pytest.raises(ValueError, match="--values 0"):
        experiments.run_sweep("radius", ["chase"], [0.2, 0.0], episodes=2, seeds=(0,))


@pytest.mark.parametrize("argv,needles", [
    (["eval", "--policy", "chase", "--scenario", "empty", "--catch-radius", "0"], ["--catch-radius 0"]),
    (["eval", "--policy", "chase", "--scenario", "empty", "--evader-speed", "-0.5"], ["--evader-speed -0.5"]),
])
def test_eval_refuses_bad_task_values(argv, needles, capsys, no_episodes):
    assert_refused(capsys, argv + FAST, *needles)


# ---------------------------------------------------------------------- row 2: output paths, atomic writes
def _bad_out_paths(tmp_path):
    (tmp_path / "afile").write_text("x")
    (tmp_path / "adir").mkdir()
    return {"directory": (tmp_path / "adir", "is a folder"),
            "below a file": (tmp_path / "afile" / "out.json", "cannot write there"),
            "unwritable": ("/proc/dualcl-no-such/out.json", "cannot write there")}


@pytest.mark.parametrize("case", ["directory", "below a file", "unwritable"])
def test_eval_json_path_checked_before_work(case, tmp_path, capsys, no_episodes):
    path, msg = _bad_out_paths(tmp_path)[case]
    assert_refused(capsys, ["eval", "--policy", "chase", "--scenario", "empty", "--json", str(path), *FAST],
            "--json", str(path), msg)
    assert not list(tmp_path.rglob("*.tmp"))


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_eval_json_read_only_folder(tmp_path, capsys, no_episodes):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        assert_refused(capsys, ["eval", "--policy", "chase", "--scenario", "empty", "--json", str(ro / "x.json"), *FAST],
                "--json", "cannot write there")
    finally:
        ro.chmod(0o700)


def test_experiment_out_and_tune_paths_checked_before_work(tmp_path, capsys, no_episodes):
    (tmp_path / "afile").write_text("x")
    assert_refused(capsys, ["experiment", "table", "--methods", "chase", "--out", str(tmp_path / "afile"), *FAST],
            "--out", "is an existing file")
    assert_refused(capsys, ["experiment", "sweep-radius", "--methods", "chase", "--out", str(tmp_path / "afile" / "sub"),
                     *FAST], "--out", "cannot write there")
    assert_refused(capsys, ["tune", "--policy", "apf", "--grid", "lam=0.1", "--out", str(tmp_path),
                     "--record", str(tmp_path / "rec"), *FAST], "--out", "is a folder")
    assert_refused(capsys, ["tune", "--policy", "apf", "--grid", "lam=0.1", "--out", str(tmp_path / "w.yaml"),
                     "--record", str(tmp_path / "afile"), *FAST], "--record", "is an existing file")
    assert_refused(capsys, ["tune", "--policy", "apf", "--grid", "nope=0.1", "--out", str(tmp_path / "w.yaml"),
                     "--record", str(tmp_path / "rec"), *FAST], "--grid nope")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]  # the checks left nothing behind


def test_path_check_leaves_no_folders(tmp_path, capsys, no_episodes):
    deep = tmp_path / "a" / "b" / "out.json"
    assert_refused(capsys, ["eval", "--policy", "chase", "--scenario", "nope", "--json", str(deep), *FAST], "'nope'")
    from dualcl.cli.checks import check_out_file
    check_out_file(deep, "--json")
    assert not (tmp_path / "a").exists()


def test_eval_json_is_written_atomically(tmp_path, capsys, monkeypatch):
    path = tmp_path / "sub" / "r.json"
    assert main(["eval", "--policy", "chase", "--scenario", "empty", "--seeds", "0", "--json", str(path), *FAST]) == 0
    assert json.loads(path.read_text())["policy"]["spec"] == "chase"
    assert [p.name for p in path.parent.iterdir()] == ["r.json"]
    # a failure while writing leaves the old file and no temporary file
    def boom(*a, **k):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError):
        experiments.atomic_write_text(path, "new")
    assert json.loads(path.read_text())["policy"]["spec"] == "chase"
    assert [p.name for p in path.parent.iterdir()] == ["r.json"]


# ---------------------------------------------------------------------- row 3: seeds
@pytest.mark.parametrize("seeds,needles", [
    (["3", "3"], ["--seeds lists 3 twice: the std over seeds would be meaningless"]),
    (["99999999999999999999"], ["--seeds 99999999999999999999", "2**63-1"]),
    (["-1"], ["--seeds -1"]),
])
def test_bad_seeds(seeds, needles, capsys, no_episodes):
    assert_refused(capsys, ["eval", "--policy", "chase", "--scenario", "empty", "--seeds", *seeds, *FAST], *needles)


# ---------------------------------------------------------------------- row 4: counts >= 1
@pytest.mark.parametrize("argv,needle", [
    (["eval", "--policy", "chase", "--scenario", "empty", "--threads", "-2", *FAST], "--threads -2: must be >= 1"),
    (["eval", "--policy", "chase", "--scenario", "empty", "--threads", "0", *FAST], "--threads 0: must be >= 1"),
    (["eval", "--policy", "chase", "--scenario", "empty", "--no-progress", "--episodes", "0"],
     "--episodes 0: must be >= 1"),
    (["eval", "--policy", "chase", "--scenario", "empty", "--no-progress", "--steps", "0"], "--steps 0: must be >= 1"),
    (["experiment", "table", "--methods", "chase", "--episodes", "2", "--steps", "0"], "--steps 0: must be >= 1"),
    (["render", "--steps", "0"], "--steps 0: must be >= 1"),
    (["bench", "sim", "--steps", "0"], "--steps 0: must be >= 1"),
    (["bench", "train", "--iters", "0"], "--iters 0: must be >= 1"),
    (["bench", "sim", "--envs", "8", "0"], "--envs 0: must be >= 1"),
    (["bench", "train", "--threads", "0"], "--threads 0: must be >= 1"),
    (["bench", "train", "--hidden", "256,128,128", "64,0"], "--hidden 64,0: every layer width must be >= 1"),
    (["bench", "train", "--hidden", "256,x"], "--hidden 256,x: give layer widths as whole numbers"),
])
def test_counts_must_be_positive(argv, needle, tmp_path, capsys, no_episodes):
    assert_refused(capsys, argv, needle)


# ---------------------------------------------------------------------- row 5: devices
def test_unknown_device(capsys, no_episodes):
    assert_refused(capsys, ["eval", "--policy", "chase", "--scenario", "empty", "--device", "gpu", *FAST],
            "--device gpu: unknown device")
    assert_refused(capsys, ["bench", "train", "--device", "tpu"], "--device tpu")
    with pytest.raises(ValueError, match="--device cuda:x"):
        pick_device("cuda:x")


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")
def test_cuda_without_cuda_is_one_line(capsys, no_episodes):
    assert_refused(capsys, ["eval", "--policy", "chase", "--scenario", "empty", "--device", "cuda", *FAST],
            "--device cuda: CUDA is not available")
    assert_refused(capsys, ["render", "--device", "cuda:0"], "--device cuda:0")
    assert_refused(capsys, ["bench", "sim", "--device", "cuda"], "--device cuda")


# ---------------------------------------------------------------------- row 6: options that do not apply
def test_options_that_do_not_apply_are_refused(tmp_path, capsys, no_episodes):
    out = tmp_path / "o"
    assert_refused(capsys, ["experiment", "sweep-speed", "--methods", "chase", "--scenarios", "1-central-tower",
                     "--out", str(out), *FAST], "--scenarios applies to `experiment table` only")
    assert_refused(capsys, ["experiment", "table", "--methods", "chase", "--values", "1", "--out", str(out), *FAST],
            "--values applies to")
    assert_refused(capsys, ["experiment", "table", "--methods", "chase", "--scenarios", "nope", "--out", str(out), *FAST],
            "'nope'")
    assert not out.exists()


# ---------------------------------------------------------------------- row 7: one name for the training distribution
def test_training_distribution_has_both_names(capsys, monkeypatch):
    assert main(["eval", "--policy", "chase", "--scenario", "train", "--seeds", "0", *FAST]) == 0
    out = capsys.readouterr().out
    assert "training" in out
    assert "alias 'train'" in build_parser()._subparsers._group_actions[0].choices["eval"].format_help()
    train_help = build_parser()._subparsers._group_actions[0].choices["train"].format_help()
    assert "alias 'training'" in train_help
    seen = {}

    def fake_train(a):
        seen["task"] = a.task
        return 0
    parser = build_parser()
    parser._subparsers._group_actions[0].choices["train"].set_defaults(fn=fake_train)
    import dualcl.cli as cli
    monkeypatch.setattr(cli, "build_parser", lambda: parser)
    assert cli.main(["train", "--task", "training", "--run-dir", "unused"]) == 0
    assert seen["task"] == "train"


class _Drawn(Exception):
    """Raised once the command has its sampler: nothing is played."""


@pytest.mark.parametrize("command", [["eval", "--policy", "chase", *FAST], ["render", "--steps", "5"],
                                     ["replay", "--policy", "chase", "--steps", "5"]])
def test_every_command_resolves_scenario_names_through_sampler_for(command, capsys, monkeypatch, tmp_path,
                                                                    no_episodes):
    """eval, render and replay read a scenario name through the one dualcl.env.scenarios.sampler_for:
    both names of the training distribution (and their :K forms) give the training sampler, a test
    scenario its fixed tasks, and an unknown name is refused naming it before anything is played."""
    import dualcl.env.scenarios as scenarios
    from dualcl.cli.checks import scenario_name
    real, drawn = scenarios.sampler_for, []

    def spy(name, *a, **k):
        drawn.append(real(name, *a, **k))
        raise _Drawn
    monkeypatch.setattr(scenarios, "sampler_for", spy)
    out = {"eval": ["--json", str(tmp_path / "e.json")], "render": ["--out", str(tmp_path / "r")],
           "replay": ["--out", str(tmp_path / "r.html")]}[command[0]]
    for name, count in (("training", None), ("train", None), ("training:2", 2), ("train:2", 2)):
        with pytest.raises(_Drawn):
            main([*command, "--scenario", name, *out])
        assert isinstance(drawn[-1], scenarios.TrainingTaskSampler) and drawn[-1].obstacle_count == count, name
    assert [scenario_name(n) for n in ("training", "train", "train:2", "3-central-tower")] == [
        "training", "training", "train:2", "3-central-tower"]  # the name eval's record keeps
    with pytest.raises(_Drawn):
        main([*command, "--scenario", "3-central-tower", *out])
    assert not isinstance(drawn[-1], scenarios.TrainingTaskSampler)
    monkeypatch.setattr(scenarios, "sampler_for", real)
    assert_refused(capsys, [*command, "--scenario", "no-such-place", *out], "'no-such-place'")


# ---------------------------------------------------------------------- row 8: render
def test_render_mp4_without_ffmpeg(tmp_path, capsys, monkeypatch, no_episodes):
    import dualcl.eval.render as render

    def missing():
        raise RuntimeError("video='mp4' needs ffmpeg, which was not found")
    monkeypatch.setattr(render, "find_ffmpeg", missing)
    assert_refused(capsys, ["render", "--video", "mp4", "--steps", "5", "--out", str(tmp_path / "r")],
            "--video mp4", "ffmpeg")
    assert not (tmp_path / "r").exists()


def test_render_out_is_a_file(tmp_path, capsys, no_episodes):
    f = tmp_path / "f.png"
    f.write_text("x")
    assert_refused(capsys, ["render", "--steps", "5", "--video", "none", "--out", str(f)], f"--out {f}", "existing file")
    assert f.read_text() == "x"
