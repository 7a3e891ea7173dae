"""What every adapter shares: building the native env from keyword arguments, and its spaces'
bounds as numpy arrays. No third-party imports here."""
from __future__ import annotations

import dataclasses

import numpy as np
import torch

from dualcl.env.profiles import WorldConfig
from dualcl.env.pursuit import EnvConfig, PursuitEvasionEnv
from dualcl.env.spaces import ROUNDING_TOLERANCE, Box


def make_native(num_envs: int, config: EnvConfig | None = None, scenario: str = "train",
                catch_radius: float = 0.12, evader_speed: float = 2.4, task_sampler=None, seed: int = 0,
                device: str | torch.device = "cpu", episode_length: int | None = None,
                profile: str | None = None) -> PursuitEvasionEnv:
    """A native env that resets itself from a task sampler (adapters have no TaskBatch to hand).

    ``config`` (an EnvConfig) or ``profile`` ("release" / "paper") picks the world;
    ``episode_length`` overrides T. The sampler is ``task_sampler`` if given, else the training
    distribution (``scenario="train"``) or a named test scenario / scenario file, at
    ``catch_radius`` / ``evader_speed``.
    """
    if config is None:
        config = EnvConfig(world=WorldConfig(profile or "release"))
    elif profile is not None and profile != config.world.profile:
        raise ValueError(f"profile {profile!r} contradicts config.world.profile {config.world.profile!r}")
    if episode_length is not None:
        config = dataclasses.replace(config, episode_length=int(episode_length))
    if task_sampler is None:
        from dualcl.env.scenarios import TrainingTaskSampler, get_scenario
        if scenario in ("train", "training"):
            task_sampler = TrainingTaskSampler(catch_radius, evader_speed, device=device,
                                               layout_weighting=config.world.layout_weighting)
        else:
            task_sampler = get_scenario(scenario, catch_radius, evader_speed, device=device)
    return PursuitEvasionEnv(num_envs, config, device=device, task_sampler=task_sampler, seed=seed)


def check_seed(seed) -> int | None:
    """The native env takes one int seed for the whole batch (its one generator)."""
    if seed is None or isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
        return None if seed is None else int(seed)
    raise TypeError(f"seed must be an int or None (one seed for the whole batch), got {seed!r}")


def bounds(space: Box, widen: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of a native Box as float32 numpy arrays. ``widen`` adds the float-rounding
    tolerance that ``Box.contains`` allows (a unit quaternion component may round a few ulps past 1),
    so a strict ``low <= x <= high`` check accepts exactly what the native space contains."""
    low = space.low.detach().cpu().double().numpy()
    high = space.high.detach().cpu().double().numpy()
    if widen:
        low, high = low - ROUNDING_TOLERANCE, high + ROUNDING_TOLERANCE
    return low.astype(np.float32), high.astype(np.float32)


def episode_stats(ep: dict, i=None) -> dict:
    """The native env's finished-episode statistics (its ``info["episode"]``) as numpy arrays
    (row ``i`` only when given): captured, capture_step, collisions, return (per drone, mean
    over drones), min_distance, out_of_arena, drone_contacts."""
    keys = ("captured", "capture_step", "collisions", "return", "min_distance", "out_of_arena", "drone_contacts")
    out = {k: ep[k].detach().cpu().numpy() for k in keys}
    return out if i is None else {k: v[i].item() for k, v in out.items()}


def one_copy(render_mode, metadata: dict, **native_kwargs):
    """(native env with one copy, metadata with its render fps) for the single-copy adapters;
    ValueError for a render mode other than None / "rgb_array"."""
    if render_mode not in (None, "rgb_array"):
        raise ValueError(f"render_mode {render_mode!r} is not supported; use 'rgb_array' or None")
    env = make_native(1, **native_kwargs)
    return env, {**metadata, "render_fps": round(1.0 / env.config.dt)}
