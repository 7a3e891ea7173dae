"""Evaluation core: play every episode of a seed in parallel and summarise in the paper's format.

Metrics per seed: capture rate (share of episodes with a capture before T), capture timestep
(first capture step, T = 800 for a failed episode, averaged over all episodes), collision rate
(share of episodes in which some drone came within d_col of an obstacle), mean collisions
(drone-steps per episode), mean closest approach, out-of-arena rate (share of episodes in which a
drone was beyond the wall or above the ceiling at some step: evaluation never rewards, it counts)
and drone contacts (touching drone pairs x steps per episode). Across seeds: "mean (std)" with the
population standard deviation over the seed means, as the paper reports.
"""
from __future__ import annotations

import math
import sys
import time
from dataclasses import asdict, dataclass

import torch
from tqdm import tqdm

from dualcl.env.pursuit import EnvConfig, PursuitEvasionEnv
from dualcl.sim.geometry import MAX_OBSTACLES

METRICS = ("capture_rate", "capture_timestep", "collision_rate", "collisions", "min_distance", "out_of_arena_rate",
           "drone_contacts")


@dataclass
class SeedResult:
    seed: int
    episodes: int
    capture_rate: float
    capture_timestep: float
    collision_rate: float
    collisions: float
    min_distance: float
    out_of_arena_rate: float
    drone_contacts: float
    wall_s: float


def run_seed(policy, sampler, episodes: int, seed: int, device: torch.device | str = "cpu",
             config: EnvConfig | None = None, progress: tqdm | None = None, compile_env: bool = False) -> SeedResult:
    """Play ``episodes`` episodes of tasks drawn from ``sampler`` with ``seed``, all in parallel
    (``compile_env``: the env step through torch.compile, see play_tasks). A policy with action noise
    (``reseed``: TrainedPolicy, DACOOPPolicy, RandomPolicy) has it restarted from ``seed`` first, so a
    seed's episodes are the same whatever the policy played before (another seed, another scenario,
    an experiment's earlier cells): ``--seeds 1`` alone gives seed 1 of ``--seeds 0 1 2``."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    start = time.perf_counter()
    if hasattr(policy, "reseed"):
        policy.reseed(seed)
    tasks = sampler.sample(episodes, torch.Generator(device=torch.device(device)).manual_seed(seed))
    sums = episode_sums(play_tasks(policy, tasks, seed, device, config, progress, compile_env))
    return seed_result(seed, sums, time.perf_counter() - start)


#: Worker r of a shared evaluation seeds its policy noise and env generator with seed + r * this (rank 0
#: with the seed itself), far from the next evaluations' seeds (seed + 1, + 2, ...).
RANK_SEED_STRIDE = 1_000_003


def run_seed_shared(policy_for, sampler, episodes: int, seed: int, world, device: torch.device | str = "cpu",
                    config: EnvConfig | None = None, by_count: bool = False):
    """run_seed shared by data-parallel workers (collective: every worker of ``world`` calls it;
    ``world`` has ``size``, ``rank`` and ``all_reduce_sum``, dualcl.train.parallel.World). Every worker
    draws the same ``episodes`` tasks from ``seed`` and plays its contiguous share, with the policy
    ``policy_for(offset)`` and env seed ``seed + offset``, offset = rank * RANK_SEED_STRIDE; the sums
    are added. The policies are played as ``policy_for`` made them (no reseed: the trainer builds a fresh
    one per call). With one worker this is run_seed's result where policy_for(0) is a policy without
    noise or one that run_seed's reseed(seed) would restart the same (built with seed ``seed``); with W
    workers the policy noise and env draws, hence the number, depend on W.
    ``by_count``: also the episodes and captures of each obstacle count 0..MAX_OBSTACLES, returned as
    (SeedResult, float64 [MAX_OBSTACLES + 1, 2]) (the phase judge of curriculum.judge_by_count)."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    start = time.perf_counter()
    device = torch.device(device)
    tasks = sampler.sample(episodes, torch.Generator(device=device).manual_seed(seed))
    lo, hi = world.rank * episodes // world.size, (world.rank + 1) * episodes // world.size
    sums = torch.zeros(len(SUM_FIELDS), dtype=torch.float64)
    per_count = torch.zeros(MAX_OBSTACLES + 1, 2, dtype=torch.float64)
    if hi > lo:
        offset = world.rank * RANK_SEED_STRIDE
        ep = play_tasks(policy_for(offset), tasks[lo:hi], seed + offset, device, config)
        sums = episode_sums(ep)
        if by_count:
            per_count = count_sums(tasks[lo:hi].obstacle_active.sum(1), ep["captured"])
    if not by_count:  # (one collective of the same size as ever: an unchanged run stays bitwise)
        return seed_result(seed, world.all_reduce_sum(sums), time.perf_counter() - start)
    total = world.all_reduce_sum(torch.cat([sums, per_count.flatten()]))
    return (seed_result(seed, total[:len(SUM_FIELDS)], time.perf_counter() - start),
            total[len(SUM_FIELDS):].reshape(MAX_OBSTACLES + 1, 2))


def count_sums(counts: torch.Tensor, captured: torch.Tensor) -> torch.Tensor:
    """float64 [MAX_OBSTACLES + 1, 2] on the CPU: (episodes, captures) of each obstacle count."""
    out = torch.zeros(MAX_OBSTACLES + 1, 2, dtype=torch.float64)
    counts = counts.long().cpu()
    out[:, 0].index_add_(0, counts, torch.ones(len(counts), dtype=torch.float64))
    out[:, 1].index_add_(0, counts, captured.double().cpu())
    return out


def play_tasks(policy, tasks, env_seed: int, device: torch.device | str = "cpu", config: EnvConfig | None = None,
               progress: tqdm | None = None, compile_env: bool = False) -> dict:
    """Play one episode of each task row, all in parallel, for T steps; the env's episode record.
    ``compile_env``: the step through torch.compile (the step training runs; tests/test_compiled_env.py
    holds it to the eager step): it compiles once per process, then the env's part of a step is
    several times faster at large batches, so it pays on long evaluations (Table I: 18 x 800 steps
    per method). The statistics agree, single episodes do not: one step agrees to 1e-5, but over 800
    steps the pursuit amplifies the different float rounding, so some episodes change outcome, either
    way. Published numbers say which ran (records: ``compile_env``); the measured compile time,
    speed-up and changed episodes are in docs/commands.md ("--compile")."""
    # the env's own generator (domain-randomisation draws, observation noise) is seeded too
    env = PursuitEvasionEnv(tasks.num_envs, config, device=torch.device(device), seed=env_seed)
    if compile_env:
        env.compile()
    obs, _ = env.reset(tasks)
    announce = compile_env and progress is not None and not _COMPILE_SAID
    with torch.no_grad():
        for t in range(env.config.episode_length):
            if announce and t == 0:  # torch.compile compiles lazily, at this first step: say so
                tqdm.write("compiling the env step (torch.compile, ~30-150 s once per process) ...", file=sys.stderr)
                start = time.perf_counter()
            out = env.step(policy(obs))
            if announce and t == 0:
                tqdm.write(f"compiled in {time.perf_counter() - start:.0f} s", file=sys.stderr)
                _COMPILE_SAID.append(True)
            obs = out.obs
            if progress is not None:
                progress.update(tasks.num_envs)
    return out.info["episode"]


_COMPILE_SAID: list = []  # non-empty once this process said it compiles (the compiled step is cached)


#: The per-episode sums a SeedResult is made of; summed over workers when an evaluation is split.
SUM_FIELDS = ("episodes", "captured", "capture_step", "collided", "collisions", "min_distance", "out_of_arena",
              "drone_contacts")


def episode_sums(ep: dict) -> torch.Tensor:
    """float64 [len(SUM_FIELDS)] on the CPU: episode count and per-episode sums of the record."""
    parts = [ep["captured"].float(), ep["capture_step"].float(), (ep["collisions"] > 0).float(),
             ep["collisions"].float(), ep["min_distance"].float(), ep["out_of_arena"].float(),
             ep["drone_contacts"].float()]
    return torch.stack([torch.tensor(float(parts[0].numel()))] + [x.double().sum().cpu() for x in parts]).double()


def seed_result(seed: int, sums: torch.Tensor, wall_s: float) -> SeedResult:
    n = int(sums[0])
    mean = [float(v) / n for v in sums[1:]]
    return SeedResult(seed, n, *mean, wall_s)


def summarise(results: list[SeedResult]) -> dict:
    """{metric: {"mean", "std", "text"}} over seeds, std the population std of the seed means; the
    text is "mean (std)", or the mean alone for one seed (a spread of one value says nothing)."""
    out = {}
    for m in METRICS:
        vals = [getattr(r, m) for r in results]
        mean = sum(vals) / len(vals)
        std = math.sqrt(sum((v - mean) ** 2 for v in vals) / len(vals))
        digits = 3 if m in ("capture_rate", "collision_rate", "min_distance", "out_of_arena_rate") else 1
        text = f"{mean:.{digits}f}" if len(vals) == 1 else f"{mean:.{digits}f} ({std:.{digits}f})"
        out[m] = {"mean": mean, "std": std, "text": text}
    return out


def evaluate(policy, sampler, episodes: int = 1000, seeds=(0, 1, 2), device: torch.device | str = "cpu",
             config: EnvConfig | None = None, progress: bool = True, label: str = "eval",
             compile_env: bool = False) -> dict:
    """Evaluate ``policy`` on tasks from ``sampler`` for each seed; returns per-seed results and
    the summary. The progress bar counts episodes (all of a seed's episodes run in parallel, so
    it advances by episodes / T per step) and shows the seed being played."""
    steps = (config or EnvConfig()).episode_length
    total = len(seeds) * episodes
    bar = tqdm(total=total, desc=label, unit=" ep", disable=not progress, leave=False,
               bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.0f}/{total_fmt} episodes "
                          "[{elapsed}<{remaining}{postfix}]")
    per_seed = []
    with bar:
        for k, seed in enumerate(seeds):
            bar.set_postfix_str(f"seed {seed} ({k + 1}/{len(seeds)})")
            per_seed.append(run_seed(policy, sampler, episodes, seed, device, config,
                                     _EpisodeCounter(bar, episodes / steps), compile_env))
            bar.n = (k + 1) * episodes  # exact, whatever rounding the fractional updates made
            bar.refresh()
    return {"per_seed": [asdict(r) for r in per_seed], "summary": summarise(per_seed)}


class _EpisodeCounter:
    """Adapts the per-step ``progress.update(episodes)`` of run_seed to a bar counting episodes."""

    def __init__(self, bar: tqdm, per_step: float):
        self.bar, self.per_step = bar, per_step

    def update(self, _n) -> None:
        self.bar.update(self.per_step)


def run_metadata(device: torch.device | str = "cpu") -> dict:
    """Where and with what a result was made: package version, git commit, torch, device, host."""
    import os
    import platform
    import subprocess
    from pathlib import Path

    import dualcl

    root = Path(__file__).resolve().parents[2]

    def git(*args):
        try:
            return subprocess.run(["git", *args], cwd=root, capture_output=True, text=True,
                                  timeout=10).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return ""
    commit = git("rev-parse", "HEAD") or None
    dirty = bool(git("status", "--porcelain", "--untracked-files=no")) if commit else None
    device = torch.device(device)
    if device.type == "cuda":
        name = torch.cuda.get_device_name(device)
    else:
        name = platform.processor() or platform.machine()
        try:
            for line in Path("/proc/cpuinfo").read_text().splitlines():
                if line.startswith("model name"):
                    name = line.split(":", 1)[1].strip()
                    break
        except OSError:
            pass
    return {"version": dualcl.__version__, "git_commit": commit, "git_dirty": dirty,
            "torch": torch.__version__, "device": str(device), "device_name": name,
            "cpu_count": os.cpu_count(), "torch_threads": torch.get_num_threads(),
            "host": platform.node(), "python": platform.python_version()}
