"""Choose the matmul precision by measuring it, not by assuming the CPU.

Where the CPU has bf16 matrix units (AMX), bf16 matmuls of the actor's shapes run several times
faster than fp32; where it has AVX2 only, bf16 is emulated and many times slower (the measured
figures of both: docs/results/train-bench.md, issue 9).
:func:`measure` times one minibatch-sized matmul of each of the network's layer shapes in both
precisions (a fraction of a second) and :func:`choose` takes bf16 only where it is clearly faster.
The trainer does this at start-up when ``auto_precision: true`` and records it in precision.json.
"""
from __future__ import annotations

import time

import torch

from dualcl.machine import machine_info

BF16_MIN_SPEEDUP = 1.5  # bf16 only when at least this much faster than fp32 (its cast costs too)


def layer_shapes(obs_dim: int, hidden: list[int], rows: int = 4096) -> list[tuple[int, int, int]]:
    dims = [obs_dim, *hidden]
    return [(rows, k, n) for k, n in zip(dims[:-1], dims[1:])]


def _seconds(f, reps: int) -> float:
    f()
    t = time.perf_counter()
    for _ in range(reps):
        f()
    return (time.perf_counter() - t) / reps


def measure(shapes: list[tuple[int, int, int]], device="cpu", reps: int = 10) -> dict:
    """GFLOP/s of the summed matmuls of ``shapes`` (rows, in, out) in fp32 and in bf16."""
    out = {}
    for name, dtype in (("fp32", torch.float32), ("bf16", torch.bfloat16)):
        mats = [(torch.randn(m, k, dtype=dtype, device=device), torch.randn(k, n, dtype=dtype, device=device))
                for m, k, n in shapes]
        flops = sum(2 * m * k * n for m, k, n in shapes)

        def run():
            for a, b in mats:
                a @ b
            if torch.device(device).type == "cuda":
                torch.cuda.synchronize()
        out[f"{name}_gflops"] = flops / _seconds(run, reps) / 1e9
    return out


def choose(shapes, device="cpu") -> dict:
    """{"bf16": bool, "fp32_gflops", "bf16_gflops", "speedup", "cpu"} for this machine."""
    m = measure(shapes, device)
    speedup = m["bf16_gflops"] / m["fp32_gflops"]
    return {"bf16": speedup >= BF16_MIN_SPEEDUP, **m, "speedup": speedup, "min_speedup": BF16_MIN_SPEEDUP,
            "machine": machine_info(torch.device(device)), "threads": torch.get_num_threads()}
