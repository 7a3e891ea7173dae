"""One options dataclass per curriculum kind (dualcl.curriculum.CURRICULA): every field of the run
config's flat ``curriculum`` section is owned by exactly one side (intrinsic, external) or common;
make_curriculum builds the same sampler from a kind's options as from the flat keywords; a new run
that sets a field its kind does not read is refused before training, naming the key and the kind,
while a resumed run and a saved config load as they were."""
from dataclasses import fields
from pathlib import Path

import pytest
import torch

from dualcl.cli import main
from dualcl.config import from_dict, to_dict
from dualcl.curriculum import (CURRICULA, KINDS, DualCLOptions, ExternalOptions, IntrinsicOptions,
                               NoCurriculumOptions, make_curriculum)
from dualcl.train.config import (CURRICULUM_COMMON, CurriculumConfig, TrainConfig, check_curriculum_kind,
                                 load_config, unread_curriculum_fields)

ROOT = Path(__file__).resolve().parents[1]


def names(cls) -> list[str]:
    return [f.name for f in fields(cls)]


def test_every_curriculum_field_has_exactly_one_owner():
    intrinsic, external, common = names(IntrinsicOptions), names(ExternalOptions), list(CURRICULUM_COMMON)
    owned = intrinsic + external + common
    assert len(owned) == len(set(owned)), "a field owned twice"
    assert sorted(owned) == sorted(names(CurriculumConfig)), "a field unowned, or an option not in the config"
    assert set(names(DualCLOptions)) == set(intrinsic + external) and names(NoCurriculumOptions) == []
    assert {k: t for k, (_, t) in CURRICULA.items()} == {"none": NoCurriculumOptions, "intrinsic": IntrinsicOptions,
                                                         "external": ExternalOptions, "dualcl": DualCLOptions}
    assert KINDS == tuple(CURRICULA)
    default = CurriculumConfig()  # an option's default is the config's (a YAML list reads as the tuple)
    for cls in (IntrinsicOptions, ExternalOptions):
        for f in fields(cls):
            want = getattr(default, f.name)
            assert getattr(cls(), f.name) == (tuple(want) if isinstance(want, list) and f.name == "min_step" else want), f


SET = {"mode": "release", "rows": [[0.4, 2.4], [0.3, 2.4], [0.2, 2.4]], "start_phase": 1, "threshold": 0.9,
       "adaptive_after": 2, "min_step": [0.01, 0.05], "grow_after": 3, "failing_class_share": 0.25,
       "p": 0.5, "capacity": 64, "replay_from": "spawn", "archive_score": "learnability", "archive_beta": 0.5,
       "archive_rho": 0.2}


@pytest.mark.parametrize("kind", ["none", "intrinsic", "external", "dualcl"])
def test_a_kind_builds_from_its_options_as_from_the_flat_keywords(kind):
    """The sampler of CurriculumConfig.options() is the one of the flat call build.py makes: the same
    state, stats and tasks, bit for bit (exact equality: the same draws in the same order)."""
    cc = from_dict(CurriculumConfig, {"kind": kind, **SET})
    flat = {k: getattr(cc, k) for k in ("start_phase", "threshold", "p", "capacity", "replay_from", "archive_score",
                                       "archive_beta", "archive_rho", "adaptive_after", "grow_after")}
    flat.update(schedule=cc.rows, min_step=tuple(cc.min_step))
    if kind in ("intrinsic", "dualcl"):
        flat["failing_class_share"] = cc.failing_class_share
    else:  # the flat call refuses the proposer's options for these kinds; the options hold none
        flat.update(adaptive_after=0, grow_after=0)
    a = make_curriculum(kind, cc.mode, cc.options())
    b = make_curriculum(kind, cc.mode, **flat)
    assert a.stats() == b.stats() and str(a.state_dict()) == str(b.state_dict())
    ta, tb = (c.sample(32, torch.Generator().manual_seed(7)) for c in (a, b))
    for f in fields(ta):
        assert torch.equal(getattr(ta, f.name), getattr(tb, f.name)), f.name
    assert (a.intrinsic is None) == (kind in ("none", "external"))
    assert (a.external is None) == (kind in ("none", "intrinsic"))
    if a.intrinsic is not None:
        assert a.intrinsic.mode == "custom" and a.intrinsic.phase == 1 and a.failing_class_share == 0.25
    if a.external is not None:
        assert (a.external.p, a.external.archive.capacity, a.external.archive_score) == (0.5, 64, "learnability")
    with pytest.raises(TypeError, match="takes"):
        make_curriculum(kind, options=DualCLOptions() if kind != "dualcl" else IntrinsicOptions())


def test_every_config_in_configs_sets_only_what_its_kind_reads():
    for path in sorted((ROOT / "configs").glob("*.yaml")):
        check_curriculum_kind(load_config(path).curriculum)  # raises naming the key otherwise


@pytest.mark.parametrize("kind, key, value, owner", [
    ("none", "p", 0.5, "external / dualcl"),
    ("intrinsic", "archive_score", "learnability", "external / dualcl"),
    ("external", "judge_by_count", True, "intrinsic / dualcl"),
    ("external", "rows", [[0.3, 2.4]], "intrinsic / dualcl")])
def test_a_new_run_setting_a_field_its_kind_does_not_read_is_refused(kind, key, value, owner, tmp_path, capsys,
                                                                    monkeypatch):
    import dualcl.train.trainer as trainer

    def never(*a, **k):
        raise AssertionError("training started")
    monkeypatch.setattr(trainer, "train", never)
    run = tmp_path / "run"
    rc = main(["train", "--run-dir", str(run), "--set", f"curriculum.kind={kind}", "--set",
               f"curriculum.{key}={value}", "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert f"curriculum.{key} = {value!r} is not read by curriculum.kind {kind!r} (read by kind {owner})" in err
    assert not run.exists()
    assert unread_curriculum_fields(from_dict(CurriculumConfig, {"kind": kind, key: value})) == [key]
    # the same value at its default is no setting at all
    check_curriculum_kind(from_dict(CurriculumConfig, {"kind": kind, key: getattr(CurriculumConfig(), key)}))
    with pytest.raises(ValueError, match=r"curriculum.kind = 'mixed': one of none, intrinsic, external, dualcl"):
        check_curriculum_kind(CurriculumConfig(kind="mixed"))


def test_a_resumed_run_and_a_saved_config_load_as_they_were(tmp_path, monkeypatch):
    """A run saved with a field its kind does not read (a config from before the check) loads and
    resumes: only a new run is refused."""
    import dualcl.train.trainer as trainer
    from dualcl.train.checkpoint import save_checkpoint
    saved = to_dict(from_dict(TrainConfig, {"curriculum": {"kind": "none", "p": 0.5}, "frames": 1000}))
    assert from_dict(TrainConfig, saved).curriculum.p == 0.5
    run = tmp_path / "run"
    save_checkpoint(run, {"w": torch.zeros(1)}, {"config": saved, "counters": {"frames": 0}})
    seen = {}

    def fake_train(cfg, run_dir, **kwargs):
        seen["cfg"], seen["resume"] = cfg, kwargs.get("resume")
        return {}
    monkeypatch.setattr(trainer, "train", fake_train)
    assert main(["train", "--resume", str(run), "--no-progress"]) == 0
    assert seen["resume"] is True and seen["cfg"].curriculum.p == 0.5
