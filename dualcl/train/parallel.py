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
shared-memory world it held before was measured against gloo side by side (2 processes, the
paper's 152,713-number gradient, a loaded 2-core Xeon): all-reduce 0.80 vs 0.75 ms, end-to-end
training 1541 vs 1159 env-steps/s (gloo / shared memory), so it was removed; runs it started
resume on gloo bit for bit (2 workers: a float32 sum of two numbers is correctly rounded either way).
"""
from dualcl.train.world import SOLO, DistWorld, WorkerFailed, World, launch

__all__ = ["World", "SOLO", "DistWorld", "WorkerFailed", "launch"]
