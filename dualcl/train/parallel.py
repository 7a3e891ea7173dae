"""Synchronous data parallelism: one process per core (``workers: N``), now on torch.distributed.

Why processes: on a small CPU, torch's second intra-op thread buys little for this workload (the
env step is many small ops; a compiled PPO minibatch step gained 1.0-1.5x from a second thread),
while two single-threaded processes each run at nearly full speed. So ``workers: N`` runs N
processes; each steps its own ``num_envs / N`` environments and holds an identical copy of the
networks. In the update every process takes its share of each minibatch, and the gradients are
averaged before every optimiser step, so the copies stay identical and each step is the step a
single learner would take on the union of the shares (a stratified random minibatch).

The collectives live in dualcl.train.world (gloo over loopback for local processes, torchrun for
one or many machines). This module keeps the names the rest of the code imports. The hand-written
shared-memory world it held before (commit 0ceff13) was measured against gloo side by side, 2
processes on a 2-core Xeon shared with a training run, interleaved rounds: the all-reduce of the
paper's 152,713-number gradient took 0.79 / 0.68 ms (gloo / shared memory, median of medians;
back-to-back 1.41 / 0.88 ms), i.e. gloo costs up to ~0.5 ms more per all-reduce, 64 all-reduces
= ~30 ms of a ~5 s iteration; end-to-end training (configs/mappo.yaml, 256 envs) ran at 3159 / 3212
env-steps/s (0.98x, round-to-round spread +-4 %; an earlier, more loaded run gave 1541 / 1159). So
one implementation is kept, the one that also leaves the machine. Runs the old world started
resume on gloo bit for bit (2 workers: a float32 sum of two numbers is correctly rounded either way;
checked on configs/mappo.yaml).
"""
from dualcl.train.world import SOLO, DistWorld, WorkerFailed, World, launch

__all__ = ["World", "SOLO", "DistWorld", "WorkerFailed", "launch"]
