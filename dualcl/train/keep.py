"""``dualcl keep RUN DEST``: a run's resumable state, copied to a folder that can be committed.

A session's checkout may be fresh (``runs/`` is not committed), so a training run that spans
sessions lives on as a kept copy: the checkpoint (read verified against its SHA-256, so a save in
flight is never copied half-way), checkpoint.json and every other top-level file of the run folder
(config, metrics / eval / curriculum CSVs, curve, precision, changes, warm-start chain). Left out:
``tb/`` (TensorBoard events, rebuilt from the CSVs on resume) and ``phases/`` (one checkpoint per
passed phase and per best evaluation, ~6 MB each; they are restart points, not needed to resume).
DEST is itself a run folder: ``dualcl train --resume DEST`` continues it, or copy it back to
``runs/`` first (``make resume``). It is replaced whole: written beside it, then swapped in.
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path

from dualcl.train.checkpoint import CHECKPOINT_NAME, META_NAME, STAGED_NAME, read_verified
from dualcl.train.lock import LOCK_NAME

SKIPPED = {LOCK_NAME, CHECKPOINT_NAME, STAGED_NAME, META_NAME}


def keep_run(run: str | Path, dest: str | Path) -> dict:
    """Copy ``run``'s resumable state to ``dest`` (replacing it); returns what was kept."""
    run, dest = Path(run), Path(dest)
    if not run.is_dir():
        raise FileNotFoundError(f"run folder {run} does not exist")
    if dest.resolve() == run.resolve() or run.resolve() in dest.resolve().parents:
        raise ValueError(f"keep destination {dest} is the run folder {run} or inside it")
    meta_text = (run / META_NAME).read_text() if (run / META_NAME).exists() else None
    data, _ = read_verified(run)  # FileNotFoundError / ValueError name a missing or corrupt checkpoint
    for _ in range(5):  # a save may commit between reading checkpoint.json and the checkpoint
        now = (run / META_NAME).read_text()
        if now == meta_text:
            break
        meta_text = now
        data, _ = read_verified(run)
    else:
        raise RuntimeError(f"run folder {run} kept saving checkpoints while it was copied; try again")
    staging = dest.with_name(dest.name + ".keeping")
    if staging.exists():
        shutil.rmtree(staging)
    staging.mkdir(parents=True)
    kept = []
    for f in sorted(run.iterdir()):
        if f.is_file() and f.name not in SKIPPED:
            shutil.copy2(f, staging / f.name)
            kept.append(f.name)
    (staging / CHECKPOINT_NAME).write_bytes(data)
    (staging / META_NAME).write_text(meta_text)
    read_verified(staging)  # the copy is what checkpoint.json records
    old = dest.with_name(dest.name + ".old")
    if dest.exists():
        if old.exists():
            shutil.rmtree(old)
        dest.rename(old)
    staging.rename(dest)
    if old.exists():
        shutil.rmtree(old)
    meta = json.loads(meta_text)
    return {"dest": str(dest), "frames": meta.get("counters", {}).get("frames"), "bytes": len(data),
            "files": [CHECKPOINT_NAME, META_NAME] + kept}


def register(subparsers) -> None:
    k = subparsers.add_parser(
        "keep", help="copy a run's resumable state (verified checkpoint, CSVs, config) to a folder to commit",
        description=__doc__.split("\n\n", 1)[1])
    k.add_argument("run", help="run folder (e.g. runs/dualcl-paper-s0)")
    k.add_argument("dest", help="destination folder, replaced whole (e.g. runs-kept/dualcl-paper-s0)")
    k.set_defaults(fn=_main)


def _main(args) -> int:
    out = keep_run(args.run, args.dest)
    print(f"kept {args.run} at {out['frames']} frames in {out['dest']} ({out['bytes'] / 1e6:.1f} MB checkpoint, "
          f"{len(out['files'])} files); continue it with: dualcl train --resume {out['dest']}")
    return 0
