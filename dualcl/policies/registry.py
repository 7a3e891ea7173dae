"""Turn a policy spec from the command line into a callable obs [E, N, OBS_DIM] -> actions [E, N, 4].

A spec is either a built-in name (scripted policies, heuristics) or a path to a trained run
folder / checkpoint file. Built-ins register here; trained policies load through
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


def resolve_policy(spec: str, device: torch.device | str = "cpu", deterministic: bool = False, **kwargs):
    """A built-in policy by name, or a trained policy from a run folder or checkpoint path (its
    sampled actions, or with ``deterministic`` the mean)."""
    if spec in BUILTIN_POLICIES:
        return BUILTIN_POLICIES[spec](**kwargs)
    path = Path(spec)
    if path.exists():
        from dualcl.train.checkpoint import load_policy
        return load_policy(path, device=device, deterministic=deterministic)
    if "/" in spec or spec.endswith((".pt", ".safetensors", ".json")):
        raise FileNotFoundError(f"policy {spec!r}: no such run folder or checkpoint")
    raise ValueError(f"unknown policy {spec!r}; built-in policies: {', '.join(sorted(BUILTIN_POLICIES))}, "
                     "or give a run folder / checkpoint path")
