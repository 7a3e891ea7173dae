"""`dualcl fly` flies a policy in the world `dualcl eval` plays it in: the profile it was trained in
and the game fields its run switched (dualcl.env.profiles.GAME_FIELDS, world.evader_law, read by
dualcl.policies.registry.trained_game_fields), in the simulated plant and the virtual evader alike,
and says so on eval's 'world profile' line."""
import argparse
from argparse import Namespace
from pathlib import Path

import pytest

from dualcl.cli import deploy as commands
from dualcl.cli.checks import world_config
from dualcl.policies.checkpoint import load_checkpoint
from dualcl.sim.evader import EVADER_LAW_FUNCTIONS
from dualcl.train.checkpoint import save_checkpoint

SOURCE = Path(__file__).resolve().parents[1] / "docs/results/mappo-runs/fast-paper-bf16-s0"  # paper profile


def fly_args(*argv):
    p = argparse.ArgumentParser(prog="dualcl")
    commands.register(p.add_subparsers(dest="command", required=True))
    return p.parse_args(["fly", *argv])


@pytest.fixture(scope="module")
def switched(tmp_path_factory):
    """A run folder whose run switched world.evader_law to baseline: the law of neither profile
    (release's is release, paper's is paper), so only the run's record can put it in a world."""
    if not (SOURCE / "checkpoint.pt").exists():
        pytest.skip(f"{SOURCE} is not in this checkout")
    tensors, meta = load_checkpoint(SOURCE)
    meta["config"]["world"] = {**(meta["config"].get("world") or {}), "profile": "paper", "evader_law": "baseline"}
    run = tmp_path_factory.mktemp("fly") / "switched"
    save_checkpoint(run, tensors, {k: v for k, v in meta.items() if k not in ("format", "version")})
    return run


@pytest.mark.parametrize("profile", [None, "release"])
def test_fly_plays_the_switched_evader_law_as_eval_does(switched, tmp_path, profile):
    said = []
    extra = [] if profile is None else ["--profile", profile, "--allow-profile-mismatch"]
    args = fly_args("--policy", str(switched), "--log", str(tmp_path / "f.jsonl"), "--virtual-time",
                    "--duration", "0.1", *extra)
    run, log = commands.build_flight(args, printer=said.append)
    log.close()
    eval_world = world_config(Namespace(policy=str(switched), methods=None, profile=profile, world=None,
                                        allow_profile_mismatch=True))
    assert (eval_world.profile, eval_world.evader_law) == (profile or "paper", "baseline")
    for world in (run.source.env.world, run.world.env.world):  # the plant, the virtual evader's world
        assert (world.profile, world.resolved().evader_law) == (eval_world.profile, "baseline")
    assert run.world._law is EVADER_LAW_FUNCTIONS["baseline"]
    why = "--profile" if profile else f"the world {switched} was trained in"
    assert f"world profile: {eval_world.profile} ({why}), evader_law baseline (as trained)" in said


def test_a_run_that_switched_nothing_flies_its_profile_and_says_no_game_field(tmp_path, capsys):
    said = []
    args = fly_args("--policy", str(SOURCE), "--log", str(tmp_path / "f.jsonl"), "--virtual-time", "--duration", "0.1")
    run, log = commands.build_flight(args, printer=said.append)
    log.close()
    assert run.source.env.world.resolved().evader_law == "paper"  # the paper profile's own law
    assert f"world profile: paper (the world {SOURCE} was trained in)" in said
