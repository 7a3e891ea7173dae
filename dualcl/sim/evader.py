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

from dualcl.sim.geometry import Arena, ObstacleSlot, obstacle_slots
from dualcl.sim.vec import pack, unpack

MIN_DISTANCE = 1e-3  # m; distances are clamped here so that no term is infinite


def evader_direction_components(e: tuple, drones: tuple, arena: Arena,
                                slots: tuple[ObstacleSlot, ...]) -> tuple:
    """Unit direction of Eq. (1). e: evader (x, y, z) each [E]; drones: (x, y, z) each [E, N];
    slots: obstacle slots with [E] components. Returns (x, y, z) each [E]."""
    ex, ey, ez = e
    dx, dy, dz = ex[:, None] - drones[0], ey[:, None] - drones[1], ez[:, None] - drones[2]
    inv_d2 = 1.0 / (dx * dx + dy * dy + dz * dz).clamp(min=MIN_DISTANCE ** 2)
    fx, fy, fz = (dx * inv_d2).sum(-1), (dy * inv_d2).sum(-1), (dz * inv_d2).sum(-1)

    for o in slots:
        rx, ry = ex - o.x, ey - o.y
        rho = torch.sqrt(rx * rx + ry * ry)
        gap = (rho - o.radius).clamp(min=MIN_DISTANCE)  # |d_j|
        in_way = o.active & (ez < o.height)
        k = in_way / (rho.clamp(min=1e-9) * gap)  # d_j / |d_j|^2 = (unit radial) / |d_j|
        fx, fy = fx + rx * k, fy + ry * k

    fz = fz + 1.0 / ez.clamp(min=MIN_DISTANCE) - 1.0 / (arena.height - ez).clamp(min=MIN_DISTANCE)
    r = torch.sqrt(ex * ex + ey * ey)
    k = -1.0 / (r.clamp(min=1e-9) * (arena.radius - r).clamp(min=MIN_DISTANCE))  # inward / d_wall
    fx, fy = fx + ex * k, fy + ey * k
    n = torch.sqrt(fx * fx + fy * fy + fz * fz).clamp(min=1e-12)
    return fx / n, fy / n, fz / n


def evader_direction(evader_pos: torch.Tensor, drone_pos: torch.Tensor, arena: Arena,
                     obstacle_xy: torch.Tensor, obstacle_radius: torch.Tensor,
                     obstacle_height: torch.Tensor, obstacle_active: torch.Tensor) -> torch.Tensor:
    """Batch-first Eq. (1): evader_pos [E, 3], drone_pos [E, N, 3], obstacles [E, M(, 2)] -> [E, 3]."""
    slots = obstacle_slots(obstacle_xy, obstacle_radius, obstacle_height, obstacle_active)
    return pack(evader_direction_components(unpack(evader_pos), unpack(drone_pos), arena, slots))
