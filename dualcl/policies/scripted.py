"""Simple built-in policies: hover, random, chase. A policy maps observations [E, N, OBS_DIM] to
CTBR actions [E, N, 4]; it sees only what a learned policy sees."""
from __future__ import annotations

import torch

from dualcl.env.pursuit import OBS_LAYOUT
from dualcl.policies.control import VelocityController
from dualcl.sim.crazyflie import CrazyflieParams
from dualcl.sim.geometry import ARENA_RADIUS, MAX_OBSTACLES


class HoverPolicy:
    """Zero body rates and the thrust that carries the weight."""

    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        a = torch.zeros(*obs.shape[:2], 4, device=obs.device)
        a[..., 3] = CrazyflieParams().hover_thrust_action
        return a


class RandomPolicy:
    """Uniform actions in [-1, 1]^4 from its own seeded generator."""

    def __init__(self, seed: int = 0):
        self.seed = seed
        self.eval_seed = 0
        self.generator = None

    def reseed(self, eval_seed: int) -> None:
        """Restart the draws for evaluation seed ``eval_seed`` (run_seed calls it)."""
        self.eval_seed, self.generator = eval_seed, None

    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        if self.generator is None or self.generator.device != obs.device:
            self.generator = torch.Generator(device=obs.device).manual_seed(self.seed + self.eval_seed)
        return torch.rand(*obs.shape[:2], 4, generator=self.generator, device=obs.device) * 2 - 1


class ChasePolicy:
    """Fly straight at the evader at full speed, sliding around obstacles and off the wall.

    Desired velocity = v_max * unit(to evader) + a push away from (and along, towards the evader's
    side) any obstacle side within ``avoid_distance`` that is taller than the drone, and from the
    wall; renormalised to v_max.
    """

    def __init__(self, v_max: float = 1.0, avoid_distance: float = 0.15, controller: VelocityController | None = None):
        self.v_max, self.avoid = v_max, avoid_distance
        self.controller = controller or VelocityController()

    def desired_velocity(self, obs: torch.Tensor) -> torch.Tensor:
        to_e = obs[..., OBS_LAYOUT["evader_rel_pos"]]
        v = to_e / torch.linalg.vector_norm(to_e, dim=-1, keepdim=True).clamp(min=1e-6)
        pos = obs[..., OBS_LAYOUT["pos"]]
        slots = obs[..., OBS_LAYOUT["obstacles"]].reshape(*obs.shape[:2], MAX_OBSTACLES, 5)
        rel, height, radius, active = slots[..., :2], slots[..., 2], slots[..., 3], slots[..., 4]
        dist = torch.linalg.vector_norm(rel, dim=-1)  # drone to obstacle axis
        gap = dist - radius
        w = ((self.avoid - gap) / self.avoid).clamp(0, 1) * active * (pos[..., None, 2] < height + 0.05)
        away = -rel / dist[..., None].clamp(min=1e-6)
        # Slide round the obstacle: the tangent on the side the evader is on, so a drone does not
        # stall behind a tower pressing straight at the evader.
        tangent = torch.stack([-away[..., 1], away[..., 0]], -1)
        side = torch.sign((tangent * to_e[..., None, :2]).sum(-1, keepdim=True) + 1e-9)
        push = (w[..., None] * (away + side * tangent)).sum(-2)
        r = torch.linalg.vector_norm(pos[..., :2], dim=-1, keepdim=True)
        wall = ((self.avoid - (ARENA_RADIUS - r)) / self.avoid).clamp(0, 1) * -pos[..., :2] / r.clamp(min=1e-6)
        v = v + 2 * torch.cat([push + wall, torch.zeros_like(r)], -1)
        return self.v_max * v / torch.linalg.vector_norm(v, dim=-1, keepdim=True).clamp(min=1e-6)

    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        return self.controller(obs, self.desired_velocity(obs))


POLICIES = {"hover": HoverPolicy, "random": RandomPolicy, "chase": ChasePolicy}

