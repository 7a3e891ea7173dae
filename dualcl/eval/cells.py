"""Finished evaluation cells of an experiment, kept on disk as they are produced.

A *cell* is one policy played on one task distribution (a table's scenario, a sweep's point) for
``episodes x seeds`` episodes. `dualcl experiment` writes each finished cell to ``<out>/<name>.cells.json``
at once, so an interrupted experiment loses at most the cell it was playing, and a rerun plays only
the cells whose result is not there yet. Because a comparison's methods finish training at different
times, this also lets the finished methods be evaluated early: the rerun with every method reuses
their cells and plays the new one.

A cell is reused only when everything that decides its episodes is the same, which its key holds:
the policy (a heuristic's class and weights; a trained policy's checkpoint file by content hash and
whether it plays its mean), the task (scenario, d_c, v_e), episodes, seeds, the whole EnvConfig
(world profile included), --compile, the device, torch's version, and a hash of the source files
that run an episode (simulator, environment, policies, the evaluation loop). Any change to one of
those plays the cell again. A cell does not depend on the cells played before it in the process: a
sampled policy's noise restarts from each evaluation seed (dualcl.eval.evaluate.run_seed), so a rerun
that reuses some cells plays the others as an uninterrupted run would. Not in the key: the CPU model (another CPU's float kernels can round
differently, which changes episodes but not their statistics) and the torch thread count (an
episode's figures do not depend on it; the check is in lab/dualcl.md, "Evidence moved out of the
code"); each cell records where and with how many threads it was played, and the experiment's page
names those machines.
"""
from __future__ import annotations

import functools
import hashlib
import json
import time
from pathlib import Path

import torch

from dualcl.files import atomic_write_text

PACKAGE = Path(__file__).resolve().parents[1]
#: The source that decides what an evaluation episode does; a change in any of it invalidates cells.
EPISODE_SOURCES = ("sim", "env", "policies", "eval/evaluate.py", "eval/rollout.py", "train/checkpoint.py")


@functools.lru_cache(maxsize=1)
def source_fingerprint() -> str:
    """sha256 (16 hex digits) over the EPISODE_SOURCES .py files, names and contents, in sorted order
    (once per process: the code that runs is the code that was imported)."""
    h = hashlib.sha256()
    files = []
    for part in EPISODE_SOURCES:
        p = PACKAGE / part
        files += sorted(p.rglob("*.py")) if p.is_dir() else [p] if p.exists() else []
    for f in sorted(files):
        h.update(str(f.relative_to(PACKAGE)).encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def policy_identity(info: dict) -> dict:
    """What makes two policy descriptions (load_policy_spec's) play the same actions: for a
    checkpoint its file's content hash instead of its path and age; for the rest, the description
    as it is (class, weights, overrides)."""
    if info.get("kind") != "checkpoint":
        return {k: v for k, v in info.items() if k != "weights_file"}
    path = Path(info["path"])
    if not path.is_absolute():
        path = PACKAGE.parent / path
    if (path / "policy.json").is_file() and not (path / "checkpoint.pt").exists():
        # a shipped policy's package data: the actor of the checkpoint its policy.json names (its
        # digest is checked on load), so cells of that checkpoint stay valid
        sha = json.loads((path / "policy.json").read_text())["source"]["checkpoint_sha256"]
    else:
        sha = file_sha256(path / "checkpoint.pt" if path.is_dir() else path)
    return {"kind": "checkpoint", "class": info.get("class"), "actions": info.get("actions"),
            "checkpoint_sha256": sha, "dacoop_grid": info.get("dacoop_grid"),
            "apf_weights": info.get("apf_weights")}


def cell_key(policy_info: dict, task: dict, episodes: int, seeds, env_config: dict, compile_env: bool,
             device) -> str:
    """A hex digest of everything that decides the cell's episodes (the module docstring's list)."""
    key = {"policy": policy_identity(policy_info), "task": task, "episodes": int(episodes),
           "seeds": [int(s) for s in seeds], "env_config": env_config, "compile_env": bool(compile_env),
           "device": str(torch.device(device)), "torch": torch.__version__, "source": source_fingerprint()}
    return hashlib.sha256(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()


class CellStore:
    """The cells of one experiment's output, ``<out>/<name>.cells.json``: {key: {label, result}}.

    ``fresh=True`` ignores what is there (and overwrites it as cells finish). ``machine`` (e.g. the
    CPU's name) is written beside each new cell, so reused figures keep where they were measured."""

    def __init__(self, path: str | Path, fresh: bool = False, machine: str = ""):
        self.path = Path(path)
        self.machine = machine
        self.cells: dict[str, dict] = {}
        self.reused: dict[str, str] = {}  # key -> label of the cells taken from the file in this run
        if self.path.exists() and not fresh:
            try:
                data = json.loads(self.path.read_text())
            except json.JSONDecodeError as e:
                raise ValueError(f"{self.path}: not a JSON cell file ({e}); delete it or pass --fresh") from None
            if not isinstance(data, dict) or not isinstance(data.get("cells"), dict):
                raise ValueError(f"{self.path}: no 'cells' object; delete it or pass --fresh")
            self.cells = data["cells"]

    def get(self, key: str, label: str) -> dict | None:
        hit = self.cells.get(key)
        if hit is None:
            return None
        self.reused[key] = label
        return hit["result"]

    def put(self, key: str, label: str, result: dict) -> None:
        """Record a finished cell and write the file at once (atomically)."""
        self.cells[key] = {"label": label, "played_on": self.machine, "threads": torch.get_num_threads(),
                           "played_at": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()), "result": result}
        atomic_write_text(self.path, json.dumps({"about": "finished cells of `dualcl experiment` "
                                                 "(dualcl/eval/cells.py); a rerun reuses those whose key matches",
                                                 "cells": self.cells}, indent=1, allow_nan=False,
                                                default=str))

    def reused_wall_s(self) -> float:
        """Seconds the reused cells took when they were played (their own wall_s)."""
        return sum(float(self.cells[k]["result"].get("wall_s", 0.0)) for k in self.reused)

    def reused_machines(self) -> list[str]:
        return sorted({self.cells[k].get("played_on") or "?" for k in self.reused})
