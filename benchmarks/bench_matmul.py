"""Matmul throughput of the actor's layer shapes, fp32 against bf16 (AMX on this project's CPUs).

    .venv/bin/python benchmarks/bench_matmul.py [--threads 2]

Why it matters: the PPO update is mostly these matmuls (8192 rows = one minibatch of 2048 env-steps
x 4 drones); the ratio of the two columns is why the fast path needs bf16 (docs/results/train-bench.md).
"""
import argparse
import time

import torch


def seconds(f, n=50):
    for _ in range(5):
        f()
    t = time.perf_counter()
    for _ in range(n):
        f()
    return (time.perf_counter() - t) / n


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=0)
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    print("| rows x in -> out | fp32 GFLOP/s | bf16 GFLOP/s | bf16 / fp32 |")
    print("| --- | --- | --- | --- |")
    for M, K, N in [(8192, 70, 256), (8192, 256, 128), (8192, 128, 128)]:
        rate = {}
        for dt in (torch.float32, torch.bfloat16):
            a, b = torch.randn(M, K, dtype=dt), torch.randn(K, N, dtype=dt)
            rate[dt] = 2 * M * K * N / seconds(lambda: a @ b) / 1e9
        print(f"| {M} x {K} -> {N} | {rate[torch.float32]:,.0f} | {rate[torch.bfloat16]:,.0f} | "
              f"{rate[torch.bfloat16] / rate[torch.float32]:.1f} |")


if __name__ == "__main__":
    main()
