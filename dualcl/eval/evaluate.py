"""Evaluation core: play every episode of a seed in parallel and summarise in the paper's format.

Metrics per seed: capture rate (share of episodes with a capture before T), capture timestep
(first capture step, T = 800 for a failed episode, averaged over all episodes), collision rate
(share of episodes in which some drone came within d_col of an obstacle), mean collisions
(drone-steps per episode) and mean closest approach. Across seeds: "mean (std)" with the
population standard deviation over the seed means, as the paper reports.
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass

import torch
from tqdm import tqdm

from dualcl.env.pursuit import EnvConfig, PursuitEvasionEnv

METRICS = ("capture_rate", "capture_timestep", "collision_rate", "collisions", "min_distance")


@dataclass
class SeedResult:
    seed: int
    episodes: int
    capture_rate: float
    capture_timestep: float
    collision_rate: float
    collisions: float
    min_distance: float
    wall_s: float


def run_seed(policy, sampler, episodes: int, seed: int, device: torch.device | str = "cpu",
             config: EnvConfig | None = None, progress: tqdm | None = None) -> SeedResult:
    """Play ``episodes`` episodes of tasks drawn from ``sampler`` with ``seed``, all in parallel."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    start = time.perf_counter()
    device = torch.device(device)
    generator = torch.Generator(device=device).manual_seed(seed)
    env = PursuitEvasionEnv(episodes, config, device=device)
    obs, _ = env.reset(sampler.sample(episodes, generator))
    with torch.no_grad():
        for _ in range(env.config.episode_length):
            out = env.step(policy(obs))
            obs = out.obs
            if progress is not None:
                progress.update(episodes)
    ep = out.info["episode"]
    return SeedResult(seed, episodes, ep["captured"].float().mean().item(),
                      ep["capture_step"].float().mean().item(), (ep["collisions"] > 0).float().mean().item(),
                      ep["collisions"].mean().item(), ep["min_distance"].mean().item(),
                      time.perf_counter() - start)


def summarise(results: list[SeedResult]) -> dict:
    """{metric: {"mean", "std", "text"}} over seeds, std the population std of the seed means."""
    out = {}
    for m in METRICS:
        vals = [getattr(r, m) for r in results]
        mean = sum(vals) / len(vals)
        std = math.sqrt(sum((v - mean) ** 2 for v in vals) / len(vals))
        digits = 3 if m in ("capture_rate", "collision_rate", "min_distance") else 1
        out[m] = {"mean": mean, "std": std, "text": f"{mean:.{digits}f} ({std:.{digits}f})"}
    return out


def evaluate(policy, sampler, episodes: int = 1000, seeds=(0, 1, 2), device: torch.device | str = "cpu",
             config: EnvConfig | None = None, progress: bool = True, label: str = "eval") -> dict:
    """Evaluate ``policy`` on tasks from ``sampler`` for each seed; returns per-seed results and
    the summary. The progress bar counts episode-steps (episodes x T per seed)."""
    steps = (config or EnvConfig()).episode_length
    bar = tqdm(total=len(seeds) * episodes * steps, desc=label, unit=" ep-steps", unit_scale=True,
               disable=not progress, leave=False)
    per_seed = []
    with bar:
        for seed in seeds:
            per_seed.append(run_seed(policy, sampler, episodes, seed, device, config, bar))
            bar.set_postfix(episodes=f"{len(per_seed) * episodes}/{len(seeds) * episodes}")
    return {"per_seed": [asdict(r) for r in per_seed], "summary": summarise(per_seed)}
