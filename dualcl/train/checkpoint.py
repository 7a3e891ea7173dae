"""Checkpoints: written atomically, checked on load, and the trained policy behind `--policy RUN`.

A run folder holds ``checkpoint.pt`` (tensors and plain containers only, saved with torch.save
and read back with ``torch.load(weights_only=True)``: no pickled code runs on load) and
``checkpoint.json`` (the same metadata for people and tools: format version, config, observation
layout, counters, the SHA-256 of checkpoint.pt). Both are written to a temporary file in the
same folder, fsynced, then moved over the old one with os.replace, so a run killed at any
moment leaves the previous complete checkpoint or the new one, never a torn file. The .pt file
carries its own copy of the metadata, so it alone is enough to resume or to load the policy.
"""
from __future__ import annotations

import hashlib
import io
import json
import os
import tempfile
from pathlib import Path

import torch

from dualcl.env.pursuit import OBS_DIM, OBS_LAYOUT, STATE_DIM

FORMAT = "dualcl-mappo-checkpoint"
VERSION = 1
CHECKPOINT_NAME, META_NAME = "checkpoint.pt", "checkpoint.json"


def obs_layout() -> dict:
    return {"obs_dim": OBS_DIM, "state_dim": STATE_DIM,
            "obs_layout": {k: [s.start, s.stop] for k, s in OBS_LAYOUT.items()}}


def atomic_write_bytes(path: Path, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def save_checkpoint(run_dir: Path, tensors: dict, meta: dict) -> Path:
    """Write ``checkpoint.pt`` (tensors + meta) then ``checkpoint.json`` (meta + hash), atomically."""
    run_dir = Path(run_dir)
    meta = {"format": FORMAT, "version": VERSION, **obs_layout(), **meta}
    buf = io.BytesIO()
    torch.save({"meta": json.dumps(meta), "state": tensors}, buf)
    data = buf.getvalue()
    atomic_write_bytes(run_dir / CHECKPOINT_NAME, data)
    side = dict(meta, sha256=hashlib.sha256(data).hexdigest(), bytes=len(data))
    atomic_write_bytes(run_dir / META_NAME, (json.dumps(side, indent=2) + "\n").encode())
    return run_dir / CHECKPOINT_NAME


def checkpoint_path(path: Path) -> Path:
    """The checkpoint file of a run folder or a checkpoint path; FileNotFoundError names what is missing."""
    path = Path(path)
    if path.is_dir():
        p = path / CHECKPOINT_NAME
        if not p.exists():
            raise FileNotFoundError(f"run folder {path} has no {CHECKPOINT_NAME} (no checkpoint was written "
                                    "there yet, or it is not a training run folder)")
        return p
    if path.suffix == ".json":
        path = path.with_name(CHECKPOINT_NAME)
    if not path.exists():
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    return path


def load_checkpoint(path: Path, device="cpu") -> tuple[dict, dict]:
    """(tensors, meta) of a run folder / checkpoint file; ValueError names a corrupt or foreign file."""
    p = checkpoint_path(path)
    try:
        blob = torch.load(p, map_location=device, weights_only=True)
    except Exception as e:  # truncated, not a torch file, or holding code objects
        raise ValueError(f"checkpoint {p} is corrupt or not a dualcl checkpoint: {type(e).__name__}: "
                         f"{str(e).splitlines()[0] if str(e) else ''}") from None
    if not isinstance(blob, dict) or "meta" not in blob or "state" not in blob:
        raise ValueError(f"checkpoint {p} is not a dualcl checkpoint (no meta/state entries)")
    try:
        meta = json.loads(blob["meta"])
    except (TypeError, json.JSONDecodeError):
        raise ValueError(f"checkpoint {p}: its metadata is not valid JSON") from None
    if meta.get("format") != FORMAT:
        raise ValueError(f"checkpoint {p} has format {meta.get('format')!r}, expected {FORMAT!r}")
    if meta.get("version") != VERSION:
        raise ValueError(f"checkpoint {p} has format version {meta.get('version')}, this dualcl reads {VERSION}")
    mine = obs_layout()
    for k in ("obs_dim", "state_dim", "obs_layout"):
        if meta.get(k) != mine[k]:
            raise ValueError(f"checkpoint {p} was trained with a different observation layout ({k}: "
                             f"{meta.get(k)} here {mine[k]}); it cannot drive this environment")
    return blob["state"], meta


def load_policy(path, device="cpu", deterministic: bool = False, seed: int = 0):
    """The trained policy of a run folder or checkpoint file: sampled actions from a generator
    seeded with ``seed`` (default), or the mean with ``deterministic=True``."""
    from dualcl.policies.networks import Actor, TrainedPolicy
    from dualcl.train.mappo import MAPPOConfig, from_dict

    tensors, meta = load_checkpoint(Path(path), device)
    ppo = from_dict(MAPPOConfig, meta["config"]["ppo"], "ppo.")
    actor = Actor(OBS_DIM, 4, ppo.actor_hidden, ppo.layernorm, ppo.init_log_std, None, ppo.obs_norm)
    try:
        actor.load_state_dict(tensors["learner"]["actor"])
    except (KeyError, RuntimeError) as e:
        raise ValueError(f"checkpoint {path}: actor weights do not match its config: {e}") from None
    return TrainedPolicy(actor.to(device), meta, deterministic=deterministic, seed=seed)
