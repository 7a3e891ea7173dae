"""The evader: a point mass at constant speed steered by the potential field of Eq. (1).

direction = normalise( sum_i (x_e - x_p,i) / |x_e - x_p,i|^2          drones push it away
                     + sum_j d_j / |d_j|^2                             obstacles in its way
                     + sum_k u_k / d_k )                               floor, ceiling, wall

d_j is the vector from the nearest point of obstacle j to the evader. Only an obstacle whose top
is above the evader is "in its way": its nearest point is then on the side surface, so d_j is
horizontal; an evader flying over a low obstacle is not pushed by it. u_k is the unit vector from
the nearest boundary point to the evader and d_k the distance to that boundary.

(The paper prints the drone term as x_p - x_e, an attraction; the text, the reference notes and
the release make it a repulsion, which is what is implemented.)
"""
from __future__ import annotations

import torch

from dualcl.sim.geometry import Arena

MIN_DISTANCE = 1e-3  # m; distances are clamped here so that no term is infinite


def evader_direction(evader_pos: torch.Tensor, drone_pos: torch.Tensor, arena: Arena,
                     obstacle_xy: torch.Tensor, obstacle_radius: torch.Tensor,
                     obstacle_height: torch.Tensor, obstacle_active: torch.Tensor) -> torch.Tensor:
    """Unit direction of Eq. (1). evader_pos [E, 3], drone_pos [E, N, 3], obstacles [E, M(, 2)]."""
    away = evader_pos[:, None, :] - drone_pos  # [E, N, 3]
    d2 = (away ** 2).sum(-1, keepdim=True).clamp(min=MIN_DISTANCE ** 2)
    force = (away / d2).sum(1)

    rel = evader_pos[:, None, :2] - obstacle_xy  # [E, M, 2]
    rho = torch.linalg.vector_norm(rel, dim=-1, keepdim=True)
    gap = (rho - obstacle_radius[..., None]).clamp(min=MIN_DISTANCE)  # |d_j|
    in_way = obstacle_active & (evader_pos[:, None, 2] < obstacle_height)
    # d_j / |d_j|^2 = (unit radial) / |d_j|
    push = rel / rho.clamp(min=1e-9) / gap * in_way[..., None]
    force = force + torch.cat([push.sum(1), torch.zeros_like(force[:, :1])], -1)

    z = evader_pos[:, 2:]
    floor = 1.0 / z.clamp(min=MIN_DISTANCE)
    ceiling = -1.0 / (arena.height - z).clamp(min=MIN_DISTANCE)
    r = torch.linalg.vector_norm(evader_pos[:, :2], dim=-1, keepdim=True)
    inward = -evader_pos[:, :2] / r.clamp(min=1e-9)
    wall = inward / (arena.radius - r).clamp(min=MIN_DISTANCE)
    force = force + torch.cat([wall, floor + ceiling], -1)
    return force / torch.linalg.vector_norm(force, dim=-1, keepdim=True).clamp(min=1e-12)
