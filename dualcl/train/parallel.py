"""Synchronous data parallelism over processes on one machine: one process per core.

Why: on a small CPU, torch's second intra-op thread buys little for this workload (the env
step is many small ops; a compiled PPO minibatch step gained 1.0-1.5x from a second thread),
while two single-threaded processes each run at nearly full speed. So ``workers: N`` runs N
processes; each steps its own ``num_envs / N`` environments and holds an identical copy of the
networks. In the update every process takes its share of each minibatch, and the gradients are
averaged before every optimiser step, so the copies stay identical and each step is the step a
single learner would take on the union of the shares (a stratified random minibatch).

Communication is shared memory and a barrier (``multiprocessing``), no network stack:
``all_reduce_sum`` writes this rank's row of a shared float64 buffer, waits at the barrier and sums
the rows (float64 sums of 2-8 float32 numbers are exact or rounded the same on every rank, so the
copies do not drift and the result does not depend on process timing). Two buffers alternate, so
one barrier per reduction suffices: a rank can only come back to a buffer after every rank has
passed the next barrier, i.e. has finished reading it.

Rank 0 is the calling process (it owns the run folder, the progress bar and the signals); ranks
1..N-1 are spawned children. A child that fails aborts the barrier, so rank 0 raises instead of
waiting forever; a child whose parent disappears exits.
"""
from __future__ import annotations

import io
import os
import signal
import threading
import traceback

import torch
import torch.multiprocessing as mp


class World:
    """A single process: every collective is the identity."""

    rank, size = 0, 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    def all_reduce_sum(self, t: torch.Tensor) -> torch.Tensor:
        return t

    def gather(self, obj) -> list | None:
        """Rank 0 gets [obj of rank 0, obj of rank 1, ...]; the others get None."""
        return [obj]

    def barrier(self) -> None:
        pass


SOLO = World()


class WorkerFailed(RuntimeError):
    pass


class SharedMemoryWorld(World):
    def __init__(self, rank: int, size: int, buffers: torch.Tensor, barrier, queue):
        self.rank, self.size = rank, size
        self._buffers, self._barrier, self._queue = buffers, barrier, queue
        self._turn = 0

    def _wait(self) -> None:
        try:
            self._barrier.wait()
        except threading.BrokenBarrierError:
            raise WorkerFailed("another training process failed or was killed (a traceback above, if it raised)") from None

    def all_reduce_sum(self, t: torch.Tensor) -> torch.Tensor:
        buf = self._buffers[self._turn]
        self._turn ^= 1
        n = t.numel()
        if n > buf.shape[1]:
            raise ValueError(f"all_reduce_sum of {n} numbers: the shared buffer holds {buf.shape[1]}")
        buf[self.rank, :n].copy_(t.detach().reshape(-1))
        self._wait()
        return buf[:, :n].sum(0).to(t.dtype).reshape(t.shape)

    def gather(self, obj) -> list | None:
        if self.rank == 0:
            got = {0: obj}
            for _ in range(self.size - 1):
                r, data = self._queue.get()
                got[r] = torch.load(io.BytesIO(data), weights_only=False)
            self._wait()
            return [got[r] for r in range(self.size)]
        f = io.BytesIO()
        torch.save(obj, f)
        self._queue.put((self.rank, f.getvalue()))
        self._wait()
        return None

    def barrier(self) -> None:
        self._wait()


def _watch_parent(parent: int) -> None:
    while True:
        if os.getppid() != parent:
            os._exit(1)
        threading.Event().wait(2.0)


def _child(rank, size, buffers, barrier, queue, parent, fn, args):
    # rank 0 decides when to stop (Ctrl-C reaches the whole process group; rank 0 turns it into a
    # clean stop at the next iteration and tells the others through the per-iteration flags)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True).start()
    world = SharedMemoryWorld(rank, size, buffers, barrier, queue)
    try:
        fn(world, *args)
    except WorkerFailed:
        os._exit(1)
    except BaseException:
        traceback.print_exc()
        barrier.abort()
        os._exit(1)


def launch(fn, size: int, args: tuple = (), capacity: int = 1 << 20):
    """Run ``fn(world, *args)`` in ``size`` processes (rank 0 here); return rank 0's result.

    ``capacity``: the most numbers one ``all_reduce_sum`` may carry (the gradient of both
    networks, with room to spare). ``fn`` and ``args`` must be picklable (children are spawned).
    """
    if size < 1:
        raise ValueError(f"workers must be >= 1, got {size}")
    if size == 1:
        return fn(SOLO, *args)
    ctx = mp.get_context("spawn")
    buffers = torch.zeros(2, size, capacity, dtype=torch.float64).share_memory_()
    barrier, queue = ctx.Barrier(size), ctx.Queue()
    procs = [ctx.Process(target=_child, args=(r, size, buffers, barrier, queue, os.getpid(), fn, args), daemon=True)
             for r in range(1, size)]
    for p in procs:
        p.start()
    stop = threading.Event()

    def monitor():  # a child killed outright (no traceback) must not leave rank 0 waiting
        while not stop.wait(1.0):
            if any(p.exitcode not in (None, 0) for p in procs):
                barrier.abort()
                return

    threading.Thread(target=monitor, daemon=True).start()
    world = SharedMemoryWorld(0, size, buffers, barrier, queue)
    try:
        result = fn(world, *args)
    except BaseException:
        barrier.abort()
        raise
    finally:
        stop.set()
        for p in procs:
            p.join(timeout=60)
            if p.is_alive():
                p.terminate()
    bad = [(i + 1, p.exitcode) for i, p in enumerate(procs) if p.exitcode not in (0, None)]
    if bad:
        raise WorkerFailed(f"training processes exited with errors (rank, exit code): {bad}")
    return result


__all__ = ["World", "SOLO", "SharedMemoryWorld", "WorkerFailed", "launch"]
