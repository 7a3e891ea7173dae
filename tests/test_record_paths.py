"""Records are committed: a result JSON or an export's policy.json names a file of the checkout by its
repository-relative path (dualcl.files.display_path), never by this machine's absolute one, whatever
form of the path the command was given; the run metadata beside every result names no path at all."""
import json

from dualcl.deploy.export import export_actor
from dualcl.env.profiles import WorldConfig
from dualcl.env.pursuit import EnvConfig
from dualcl.eval.evaluate import run_metadata
from dualcl.eval.specs import load_policy_spec
from dualcl.files import REPO_ROOT

KEPT = "runs-kept/mappo-target-paper-s0"  # a kept run (committed), trained in the paper profile


def test_a_policy_given_by_its_absolute_path_is_recorded_by_its_repository_path():
    absolute = str(REPO_ROOT / KEPT)
    _, info = load_policy_spec(absolute, config=EnvConfig(world=WorldConfig(profile="paper")))
    assert info["kind"] == "checkpoint" and info["path"] == KEPT
    _, info = load_policy_spec(KEPT, config=EnvConfig(world=WorldConfig(profile="paper")))
    assert info["path"] == KEPT  # the relative spec gives the same record


def test_run_metadata_names_no_path_of_this_machine():
    text = json.dumps(run_metadata("cpu"))
    assert str(REPO_ROOT) not in text and "/work/" not in text


def test_an_export_of_a_kept_run_names_the_run_by_its_repository_path(tmp_path):
    md = export_actor(REPO_ROOT / KEPT, tmp_path / "out")
    assert md["source"]["run"] == KEPT
    side = json.loads((tmp_path / "out" / "policy.json").read_text())
    assert str(REPO_ROOT) not in json.dumps(side)
