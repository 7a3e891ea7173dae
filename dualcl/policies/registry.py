"""Turn a policy spec from the command line into a callable obs [E, N, OBS_DIM] -> actions [E, N, 4].

A spec is either a built-in name (scripted policies, heuristics), the name of a trained policy
shipped in docs/results/ (``dualcl``, ``dualcl-posts``, ``dualcl-assigned``, ``dualcl-lid``) or of a kept baseline run in runs-kept/ (``mappo-target``,
``mappo-external``, ``mappo-intrinsic``, ``dacoop``), or a path to a trained run folder / checkpoint file. Built-ins register here; trained policies load through
``dualcl.train.checkpoint.load_policy`` (which checks the checkpoint against the observation
layout).
"""
from __future__ import annotations

from pathlib import Path

import torch

from dualcl.policies.scripted import POLICIES as SCRIPTED

# name -> factory(**kwargs); heuristics add themselves to this table.
BUILTIN_POLICIES = dict(SCRIPTED)
from dualcl.policies.heuristics import HEURISTICS; BUILTIN_POLICIES.update(HEURISTICS)  # noqa: E402,E702


#: Trained policies that ship with the source tree, by name (``--policy dualcl``): name -> folder
#: under docs/results/ (each has a README with its training command, seed, frames and machine).
SHIPPED_DIR = Path(__file__).resolve().parents[2] / "docs" / "results"
#: ``dualcl-posts``: DualCL with a demonstration (`make dualcl-posts`; the open-arena skill distilled
#: from the posts team, then PPO; not the paper's method, docs/results/dualcl.md).
#: ``dualcl-assigned``: the same with two more demonstrations (`make dualcl-assigned`: the cage round a
#: lone central tower, the posts with stable roles, obstacles labelled by dualcl-posts at d_c 0.198 and 0.12).
#: ``dualcl-lid``: the run that reached the target phase (`make dualcl-lid`: dualcl-assigned taught the lid
#: in the open arena and over a lone low central cylinder, then phase 19's judge passed at 0.995; what
#: `make run` plays).
SHIPPED_POLICIES = {"dualcl": "dualcl-policy", "dualcl-posts": "dualcl-posts-policy",
                    "dualcl-assigned": "dualcl-assigned-policy", "dualcl-lid": "dualcl-lid-policy"}
#: The comparison's learned baselines (issue 10), by name: name -> their kept run folder under
#: runs-kept/ (each with its README: command, seed, frames, machine), trained in the paper world as
#: the DualCL run; `make baseline-NAME` trains the ones not kept yet.
KEPT_DIR = SHIPPED_DIR.parents[1] / "runs-kept"
BASELINE_POLICIES = {"mappo-target": "mappo-target-paper-s0", "mappo-external": "mappo-external-paper-s0",
                     "mappo-intrinsic": "mappo-intrinsic-paper-s0", "dacoop": "dacoop-paper-s0"}


def shipped_path(spec: str) -> str:
    """The run folder of a shipped policy's or a kept baseline's name; any other spec unchanged.
    FileNotFoundError when the folder is missing (an installation without the source tree, or a
    baseline not trained yet)."""
    if spec in BASELINE_POLICIES:
        path = KEPT_DIR / BASELINE_POLICIES[spec]
        if not (path / "checkpoint.pt").exists():
            raise FileNotFoundError(f"baseline {spec!r}: {path} is missing (not trained and kept yet: "
                                    f"`make baseline-{spec}`, then `make keep RUN=runs/{path.name}`)")
        return str(path)
    if spec not in SHIPPED_POLICIES:
        return spec
    path = SHIPPED_DIR / SHIPPED_POLICIES[spec]
    if not (path / "checkpoint.pt").exists():
        raise FileNotFoundError(f"shipped policy {spec!r}: {path} is missing (shipped policies come with a "
                                "source checkout, installed with `pip install -e .`)")
    return str(path)


def resolve_policy(spec: str, device: torch.device | str = "cpu", deterministic: bool = False, **kwargs):
    """A built-in policy by name, a shipped trained policy by name (SHIPPED_POLICIES), or a trained
    policy from a run folder or checkpoint path (its sampled actions, or with ``deterministic`` the mean)."""
    if spec in BUILTIN_POLICIES:
        return BUILTIN_POLICIES[spec](**kwargs)
    path = Path(shipped_path(spec))
    if path.exists():
        from dualcl.train.checkpoint import load_policy
        return load_policy(path, device=device, deterministic=deterministic)
    if "/" in spec or spec.endswith((".pt", ".safetensors", ".json")):
        raise FileNotFoundError(f"policy {spec!r}: no such run folder or checkpoint")
    raise ValueError(f"unknown policy {spec!r}; built-in policies: {', '.join(sorted(BUILTIN_POLICIES))}; "
                     f"shipped: {', '.join(sorted(SHIPPED_POLICIES))}; kept baselines: "
                     f"{', '.join(sorted(BASELINE_POLICIES))}; or give a run folder / checkpoint path")
