"""Checkpoints: written atomically, verified on every load, and the trained policy behind `--policy RUN`.

A run folder holds ``checkpoint.pt`` (tensors and plain containers only, saved with torch.save
and read back with ``torch.load(weights_only=True)``: no pickled code runs on load) and
``checkpoint.json`` (the same metadata for people and tools: format version, config, observation
layout, counters, and ``sha256`` / ``bytes`` of the checkpoint.pt it belongs to). The .pt file
carries its own copy of the metadata, so it alone is enough to resume or to load the policy.

Every load verifies: the SHA-256 of the bytes read must equal the digest in checkpoint.json, and
the tensors are unpickled from exactly those bytes (hashed and loaded in one read, so nothing can
change in between). A mismatch is a ValueError naming the file as corrupt. A checkpoint.pt with no
checkpoint.json beside it (runs older than the digest, or a copied file) still loads, with a warning.

Saving, correct under kill -9 at any moment. Each file is written to a temporary name in the same
folder, fsynced and renamed (os.replace: atomic), so no reader ever sees a torn file. Two files
cannot be renamed in one step, so checkpoint.json is the commit record and the weights are staged:

  1. the new weights go to ``checkpoint.pt.next``;
  2. the new checkpoint.json (digest of those bytes) replaces the old one: THE commit point;
  3. checkpoint.pt.next is renamed over checkpoint.pt.

A load takes the file whose digest checkpoint.json records: checkpoint.pt.next if present and
matching (killed between 2 and 3: the committed checkpoint is the staged one), else checkpoint.pt.
Killed before 2: checkpoint.json and checkpoint.pt are still the previous pair and a leftover
checkpoint.pt.next matches nothing, so it is ignored. Killed after 2: the new pair. The digest
is thus never stale against the weights it is read with, and no state loses the last committed
checkpoint. The next save first finishes such an interrupted step 3 (or drops an uncommitted
staged file) and removes temporaries of killed writes; only the run folder's owner saves
(dualcl.train.lock). A reader running beside a saving trainer reads checkpoint.json, then .next,
then .pt, and rereads checkpoint.json: if that changed (a save committed meanwhile) it tries
again, so a live run's checkpoint is never reported corrupt by a concurrent eval.
"""
from __future__ import annotations

import hashlib
import io
import json
import os
import tempfile
import time
import warnings
from pathlib import Path

import torch

from dualcl.env.pursuit import OBS_DIM, OBS_LAYOUT, STATE_DIM

FORMAT = "dualcl-mappo-checkpoint"
VERSION = 1
CHECKPOINT_NAME, META_NAME = "checkpoint.pt", "checkpoint.json"
STAGED_NAME = CHECKPOINT_NAME + ".next"  # the new weights between steps 1 and 3 (see above)


def obs_layout() -> dict:
    return {"obs_dim": OBS_DIM, "state_dim": STATE_DIM,
            "obs_layout": {k: [s.start, s.stop] for k, s in OBS_LAYOUT.items()}}


def _fsync_dir(folder: Path) -> None:
    """Make renames in ``folder`` durable (a no-op where directories cannot be opened)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        # the mode the file would have had when written directly, as every other output (mkstemp gives
        # 0600): an existing file's, else 0666 less the umask (0644 under the usual 022)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, path.stat().st_mode & 0o7777 if path.exists() else 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    _fsync_dir(path.parent)


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _read(path: Path) -> bytes | None:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        return None


def _recorded(side: Path) -> dict | None:
    """checkpoint.json as a dict, None where there is none; ValueError if it is not a JSON object."""
    data = _read(side)
    if data is None:
        return None
    try:
        rec = json.loads(data)
    except (UnicodeDecodeError, json.JSONDecodeError):
        rec = None
    if not isinstance(rec, dict):
        raise ValueError(f"checkpoint {side} is corrupt: not a JSON object, so the checkpoint beside it "
                         "cannot be verified")
    return rec


def _settle(run_dir: Path) -> None:
    """Before a save (owner only): finish a step 3 a killed save left undone, drop an uncommitted
    staged file and the temporaries of killed writes."""
    staged, side = run_dir / STAGED_NAME, run_dir / META_NAME
    data = _read(staged)
    if data is not None:
        rec = _recorded(side)
        if rec is not None and rec.get("sha256") == _sha256(data):
            os.replace(staged, run_dir / CHECKPOINT_NAME)  # committed: put it in place
        else:
            staged.unlink()  # never committed: the previous pair is the checkpoint
        _fsync_dir(run_dir)
    for name in (CHECKPOINT_NAME, META_NAME, STAGED_NAME):
        for tmp in run_dir.glob(f".{name}.*.tmp"):
            tmp.unlink(missing_ok=True)


def save_checkpoint(run_dir: Path, tensors: dict, meta: dict) -> Path:
    """Stage ``checkpoint.pt.next``, commit ``checkpoint.json`` (meta + its digest), rename the
    staged file to ``checkpoint.pt`` (see the module docstring); only the run folder's owner calls it."""
    run_dir = Path(run_dir)
    meta = {"format": FORMAT, "version": VERSION, **obs_layout(), **meta}
    buf = io.BytesIO()
    torch.save({"meta": json.dumps(meta), "state": tensors}, buf)
    data = buf.getvalue()
    run_dir.mkdir(parents=True, exist_ok=True)
    _settle(run_dir)
    side = dict(meta, sha256=_sha256(data), bytes=len(data))
    atomic_write_bytes(run_dir / STAGED_NAME, data)  # 1. stage
    atomic_write_bytes(run_dir / META_NAME, (json.dumps(side, indent=2) + "\n").encode())  # 2. commit
    os.replace(run_dir / STAGED_NAME, run_dir / CHECKPOINT_NAME)  # 3. in place
    _fsync_dir(run_dir)
    return run_dir / CHECKPOINT_NAME


def checkpoint_path(path: Path) -> Path:
    """The checkpoint file of a run folder or a checkpoint path; FileNotFoundError names what is missing."""
    path = Path(path)
    if path.is_dir():
        p = path / CHECKPOINT_NAME
        if not p.exists() and not (path / STAGED_NAME).exists():
            raise FileNotFoundError(f"run folder {path} has no {CHECKPOINT_NAME} (no checkpoint was written "
                                    "there yet, or it is not a training run folder)")
        return p
    if path.suffix == ".json":
        path = path.with_name(CHECKPOINT_NAME)
    if not path.exists() and not (path.name == CHECKPOINT_NAME and path.with_name(STAGED_NAME).exists()):
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    return path


def read_verified(path: Path) -> tuple[bytes, Path]:
    """(bytes, file) of the checkpoint of a run folder / checkpoint path, checked against the SHA-256
    in checkpoint.json; ValueError names a corrupt file. Unverified, with a warning, where no
    checkpoint.json lies beside it."""
    p = checkpoint_path(path)
    if p.name != CHECKPOINT_NAME:  # a renamed copy: no sidecar of its own
        warnings.warn(f"checkpoint {p}: not named {CHECKPOINT_NAME}, so there is no {META_NAME} to verify it "
                      "against; loading it unverified", stacklevel=3)
        return p.read_bytes(), p
    side, staged = p.with_name(META_NAME), p.with_name(STAGED_NAME)
    rec = _recorded(side)
    for attempt in range(6):
        if rec is None or not rec.get("sha256"):
            data = _read(p)
            if data is None:
                raise FileNotFoundError(f"checkpoint {p} does not exist")
            warnings.warn(f"checkpoint {p}: no {META_NAME} with a SHA-256 beside it (a run older than the "
                          "digest check, or a copied file); loading it unverified", stacklevel=3)
            return data, p
        want = rec["sha256"]
        data = _read(staged)  # killed between commit and rename, or a save in flight: it may be the committed one
        if data is not None and _sha256(data) == want:
            return data, staged
        data = _read(p)
        if data is not None and _sha256(data) == want:
            return data, p
        again = _recorded(side)
        if again is not None and again.get("sha256") == want and attempt >= 2:
            break  # nothing is committing: the file itself differs from what was saved
        if again is None or again.get("sha256") == want:
            time.sleep(0.2)  # a writer of an older dualcl (checkpoint.pt first, then checkpoint.json) mid-save
        rec = again
    if data is None:
        raise ValueError(f"checkpoint {p} is missing while {side} records a checkpoint of {rec.get('bytes')} bytes "
                         f"(SHA-256 {want[:16]}...): the run folder is damaged")
    size = "" if len(data) == rec.get("bytes") else f", {len(data)} bytes where {rec.get('bytes')} were saved"
    raise ValueError(f"checkpoint {p} is corrupt: its SHA-256 {_sha256(data)[:16]}... does not match {side} "
                     f"({want[:16]}...{size}); it changed after it was saved (disk, copy or edit). Restore it "
                     f"from a copy (or, only if you trust the .pt more than its record, move {META_NAME} away "
                     "to load it unverified)")


def load_checkpoint(path: Path, device="cpu") -> tuple[dict, dict]:
    """(tensors, meta) of a run folder / checkpoint file, verified against the SHA-256 in
    checkpoint.json; ValueError names a corrupt or foreign file."""
    data, p = read_verified(path)
    try:
        blob = torch.load(io.BytesIO(data), map_location=device, weights_only=True)
    except Exception as e:  # truncated, not a torch file, or holding code objects
        # torch's own text for a file the safe unpickler refuses advises weights_only=False, i.e. running
        # the file's pickled code: never passed on (a dualcl checkpoint holds tensors and plain containers)
        why = str(e).splitlines()[0] if str(e) else ""
        why = "" if "weights" in why.lower() or "pickl" in why.lower() else f"; {type(e).__name__}: {why}"
        raise ValueError(f"{p} is not a dualcl checkpoint, or a corrupt one: not a torch file, truncated, or "
                         f"holding objects other than tensors{why} (a dualcl checkpoint is a run folder's "
                         "checkpoint.pt, written by dualcl train or distill); it is not loaded") from None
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
    from dualcl.policies.networks import TrainedPolicy, make_actor
    from dualcl.train.mappo import MAPPOConfig, from_dict

    tensors, meta = load_checkpoint(Path(path), device)
    from dualcl.policies.dacoop import is_dacoop_meta, policy_from_checkpoint
    if is_dacoop_meta(meta):  # an APF whose weights a categorical actor picks (dualcl.policies.dacoop)
        from dualcl.env.profiles import WorldConfig
        world = WorldConfig(**(meta["config"].get("world") or {"profile": "paper"}))
        return policy_from_checkpoint(tensors, meta, device, world, deterministic=deterministic, seed=seed)
    ppo = from_dict(MAPPOConfig, meta["config"]["ppo"], "ppo.")  # a run from before ppo.model: "mlp"
    actor = make_actor(ppo.model, OBS_DIM, 4, ppo.actor_hidden, ppo.layernorm, ppo.init_log_std, None, ppo.obs_norm)
    try:
        actor.load_state_dict(tensors["learner"]["actor"])
    except (KeyError, RuntimeError) as e:
        raise ValueError(f"checkpoint {path}: actor weights do not match its config: {e}") from None
    return TrainedPolicy(actor.to(device), meta, deterministic=deterministic, seed=seed)
