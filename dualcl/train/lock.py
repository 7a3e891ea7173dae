"""One owner per run folder: an exclusive OS lock on ``RUN_DIR/.lock``.

Training (a new run or ``--resume``) holds it for its whole life in rank 0, so two processes
never write one run folder (interleaved checkpoints, metrics rows from two runs, a resume
overwriting a live run). The lock is ``fcntl.flock`` on the open file: the kernel drops it when
the process ends in any way, kill -9 included, so a dead owner never leaves a stale lock and
there is nothing to clean up. The file stays (it is never deleted: deleting a lock file lets a
second process lock a fresh inode while the first still holds the old one); while held it holds
``PID WHAT`` of the owner, which a refused process reads for its message. Readers (eval, render,
``--policy RUN``) take no lock: checkpoints are safe to read while they are written
(dualcl.train.checkpoint).
"""
from __future__ import annotations

import errno
import fcntl
import os
import time
from pathlib import Path

LOCK_NAME = ".lock"


def _owner(f) -> str:
    """``PID (what)`` of the holder as its lock file says, waiting briefly for a holder that has
    the lock but not yet written its PID."""
    text = ""
    for _ in range(20):
        f.seek(0)
        text = f.read().strip()
        if text:
            break
        time.sleep(0.05)
    pid, _, what = text.partition(" ")
    return f"{pid or 'unknown'}" + (f" ({what})" if what else "")


class RunLock:
    """The held lock of one run folder; ``release()`` (or the process's end) frees it."""

    def __init__(self, run_dir: Path, file):
        self.run_dir, self._file = Path(run_dir), file

    @property
    def held(self) -> bool:
        return self._file is not None

    def release(self) -> None:
        f, self._file = self._file, None
        if f is None:
            return
        try:
            f.truncate(0)
            f.flush()
        finally:
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)
            f.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()


def acquire(run_dir: str | Path, what: str = "dualcl train", create: bool = True) -> RunLock:
    """Lock ``run_dir`` (created if missing and ``create``) for this process, or raise ValueError
    naming the folder and the owner's PID if another process (or another lock in this one) holds it."""
    run_dir = Path(run_dir)
    if create:
        run_dir.mkdir(parents=True, exist_ok=True)
    elif not run_dir.is_dir():
        raise FileNotFoundError(f"run folder {run_dir} does not exist")
    f = open(run_dir / LOCK_NAME, "a+")
    try:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as e:
        if e.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
            f.close()
            raise
        owner = _owner(f)
        f.close()
        raise ValueError(f"run folder {run_dir} is in use by process {owner}; wait for it or choose "
                         "another --run-dir") from None
    f.seek(0)
    f.truncate(0)
    f.write(f"{os.getpid()} {what}\n")
    f.flush()
    return RunLock(run_dir, f)



#: Files whose presence makes a folder a run folder: a new run must not start over them.
RUN_FILES = ("config.yaml", "checkpoint.pt", "checkpoint.json", "checkpoint.pt.next", "metrics.csv")


def refuse_used_folder(run_dir: str | Path) -> None:
    """ValueError if ``run_dir`` already holds a run (a new run would overwrite its config and
    mix its metrics into another run's): an empty folder, or none, is fine."""
    run_dir = Path(run_dir)
    found = [name for name in RUN_FILES if (run_dir / name).exists()]
    if found:
        raise ValueError(f"run folder {run_dir} already holds a run ({', '.join(found)}); a new run there would "
                         f"overwrite it: continue it with --resume {run_dir}, or choose another --run-dir")
