"""The env's rewards: what is paid (:class:`RewardConfig`, completed by the world profile) and the
per-drone reward of one step (:func:`step_reward`)."""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from dualcl.sim.geometry import Arena

DISTANCE_SHAPING_KINDS = ("drone", "team")


@dataclass
class RewardConfig:
    """The paper's rewards are on; the release's two penalties are on in the ``release`` world
    profile and off in ``paper`` (None = the profile's choice); distance shaping is off."""

    capture: float = 10.0  # to every drone, on each step where any drone is within d_c
    collision: float = -1.0  # to a drone within d_col of an obstacle surface
    speed_penalty: bool | None = None  # release: -100 per step when a drone flies faster than v_p
    speed_penalty_value: float = -100.0
    # what the speed penalty reads: "measured" (the release: the speed after the physics' clamp to
    # v_p, so it only catches what the clamp lets through: float rounding there, nothing here) or
    # "asked" (the speed the dynamics asked for before the clamp: punishes pushing against v_p)
    speed_penalty_reads: str | None = None
    # release: -100 per step beyond the wall and -100 above the ceiling (open arena); with a
    # solid arena, -100 per step when the wall or ceiling pushes the drone back
    out_of_arena_penalty: bool | None = None
    out_of_arena_value: float = -100.0
    distance_shaping: bool = False  # a distance reward per step (distance_shaping_kind says which)
    distance_weight: float = 1.0
    # "drone": -weight * each drone's own distance to the evader; "team" (the release's first
    # stages): -weight * the team's smallest distance, to every drone, while it is above d_c
    distance_shaping_kind: str = "drone"
    # DACOOP-A's closing-in term r_app (off = the DualCL paper's reward): weight * (d_prev - d) / d_c
    # to each drone on every step, d its distance to the evader after the step, d_prev before it,
    # d_c its env's task catch radius
    approach_weight: float = 0.0


def resolve_rewards(rewards: RewardConfig, switches: dict) -> RewardConfig:
    """``rewards`` checked, with every switch left None set to the world profile's (``switches``)."""
    if rewards.distance_shaping_kind not in DISTANCE_SHAPING_KINDS:
        raise ValueError(f"rewards.distance_shaping_kind must be one of {DISTANCE_SHAPING_KINDS}, "
                         f"got {rewards.distance_shaping_kind!r}")
    w = rewards.approach_weight
    if isinstance(w, bool) or not isinstance(w, (int, float)) or not math.isfinite(w) or w < 0:
        raise ValueError(f"rewards.approach_weight must be a finite number >= 0 (0 = off), got {w!r}")
    if rewards.speed_penalty_reads not in (None, "asked", "measured"):
        raise ValueError(f"rewards.speed_penalty_reads must be 'asked' or 'measured', "
                         f"got {rewards.speed_penalty_reads!r}")
    return type(rewards)(**{**rewards.__dict__, **{
        k: v for k, v in switches.items() if getattr(rewards, k) is None}})


def step_reward(rw: RewardConfig, max_speed: float, arena: Arena, solid_arena: bool, captured, collision, asked,
                pos: tuple, vel: tuple, hit, dist, min_dist, prev_dist=None, catch_radius=None) -> torch.Tensor:
    """Reward [E, N] of one step: ``captured`` [E], ``collision`` [E, N], ``asked`` the speed the
    dynamics asked for [E, N], ``pos`` / ``vel`` the drones' new components, ``hit`` [E, N] the wall
    or ceiling pushed back, ``dist`` [E, N] each drone's distance to the evader, ``min_dist`` [E];
    with ``rw.approach_weight`` != 0 also ``prev_dist`` [E, N] (``dist`` before the step) and
    ``catch_radius`` [E] (each env's d_c)."""
    reward = rw.capture * captured[:, None].float() + rw.collision * collision.float()
    if rw.speed_penalty:
        speed = asked if rw.speed_penalty_reads == "asked" else torch.sqrt(vel[0] ** 2 + vel[1] ** 2 + vel[2] ** 2)
        reward = reward + rw.speed_penalty_value * (speed > max_speed + 1e-6).float()
    if rw.out_of_arena_penalty:
        if solid_arena:  # the wall or the ceiling pushed the drone back
            reward = reward + rw.out_of_arena_value * hit.float()
        else:  # the release: each of "beyond the wall" and "above the ceiling" costs the value
            beyond = (pos[0] ** 2 + pos[1] ** 2) > arena.radius ** 2
            reward = reward + rw.out_of_arena_value * (beyond.float() + (pos[2] > arena.height).float())
    if rw.distance_shaping and rw.distance_shaping_kind == "team":  # shared, until within d_c
        reward = reward - rw.distance_weight * (min_dist * (~captured).to(min_dist.dtype))[:, None]
    elif rw.distance_shaping:
        reward = reward - rw.distance_weight * dist
    if rw.approach_weight:
        if prev_dist is None or catch_radius is None:
            raise ValueError("rewards.approach_weight needs prev_dist and catch_radius")
        reward = reward + rw.approach_weight * (prev_dist - dist) / catch_radius[:, None]
    return reward
