"""Comparing two training runs: checkpoint trees bit for bit, metrics rows without timing columns."""
from pathlib import Path

import torch


def same_tree(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same_tree(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(same_tree(x, y) for x, y in zip(a, b))
    if isinstance(a, torch.Tensor):
        return torch.equal(a, b)
    return a == b


def metric_rows(run_dir):
    lines = (Path(run_dir) / "metrics.csv").read_text().splitlines()
    return [line.split(",")[:2] + line.split(",")[9:] for line in lines]  # drop timing columns
