"""World geometry: the cylindrical arena, cylinder obstacles, and distances to them.

Conventions used everywhere in dualcl: SI units (metres, seconds, radians, newtons), a world
frame with z up and the arena axis on the z axis, quaternions stored as (w, x, y, z), and every
tensor batch-first: ``[num_envs, num_drones, ...]`` for drones, ``[num_envs, ...]`` for the
evader and ``[num_envs, max_obstacles, ...]`` for obstacles (with an ``active`` mask).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import torch


# Numbers of the paper / the authors' release (see shared/reference-notes.md).
ARENA_RADIUS = 0.9  # R_a [m]
ARENA_HEIGHT = 1.2  # h [m]
OBSTACLE_RADIUS = 0.3  # r_c [m]
LOW_HEIGHT = 0.6  # a low obstacle can be flown over [m]
TALL_HEIGHT = 1.2  # a tall obstacle reaches the ceiling and blocks [m]
DRONE_COLLISION_RADIUS = 0.05  # d_col [m]
MAX_OBSTACLES = 5  # slots per env: the five "plus" cells hold at most five obstacles
NUM_DRONES = 4


@dataclass(frozen=True)
class Arena:
    """A vertical cylinder of ``radius`` with the floor at z = 0 and the ceiling at ``height``."""

    radius: float = ARENA_RADIUS
    height: float = ARENA_HEIGHT

    def __post_init__(self):
        if not (self.radius > 0 and self.height > 0):
            raise ValueError(f"arena radius and height must be positive, got radius={self.radius}, "
                             f"height={self.height}")


def cylinder_surface_distance(points: torch.Tensor, centres: torch.Tensor, radius: torch.Tensor,
                              height: torch.Tensor) -> torch.Tensor:
    """Signed distance from points to solid vertical cylinders standing on the floor.

    points ``[..., P, 3]``; centres ``[..., M, 2]`` (x, y); radius, height ``[..., M]``.
    Returns ``[..., P, M]``: positive outside (Euclidean distance to the nearest surface point),
    negative inside (minus the depth to the nearest face).
    """
    rel = points[..., :, None, :2] - centres[..., None, :, :2]  # [..., P, M, 2]
    rho = torch.sqrt((rel ** 2).sum(-1))
    z = points[..., :, None, 2]
    radial_gap = rho - radius[..., None, :]  # > 0 outside the side surface
    vertical_gap = z - height[..., None, :]  # > 0 above the top face
    outside = torch.sqrt(radial_gap.clamp(min=0) ** 2 + vertical_gap.clamp(min=0) ** 2)
    inside = torch.maximum(radial_gap, vertical_gap).clamp(max=0)
    return outside + inside


class ObstacleSlot(NamedTuple):
    """One obstacle slot as component arrays of one shape ([E] or expanded to [E, P])."""
    x: torch.Tensor
    y: torch.Tensor
    radius: torch.Tensor
    height: torch.Tensor
    active: torch.Tensor  # bool


def obstacle_slots(xy: torch.Tensor, radius: torch.Tensor, height: torch.Tensor, active: torch.Tensor,
                   points_per_env: int | None = None) -> tuple[ObstacleSlot, ...]:
    """Split obstacles [E, M(, 2)] into M slots; with ``points_per_env`` P, expand each to a
    contiguous [E, P] so that per-point arithmetic needs no broadcasting (see dualcl.sim.vec)."""
    def col(t):
        return t if points_per_env is None else t[:, None].expand(-1, points_per_env).contiguous()
    return tuple(ObstacleSlot(col(xy[:, m, 0]), col(xy[:, m, 1]), col(radius[:, m]), col(height[:, m]),
                              col(active[:, m])) for m in range(xy.shape[1]))


def confine_components(pos: tuple, vel: tuple, arena: Arena, slots: tuple[ObstacleSlot, ...]):
    """Project points (with velocities) back into the free space; components of one shape.

    The arena wall and the ceiling are solid: a point beyond them is put back on them and loses
    its outward velocity. A point inside an active obstacle is moved out through the nearer face
    (side or top) and loses its velocity into that face; slots are handled in turn. The floor is
    left to the caller (drones land, the evader is clamped). Returns (pos, vel, hit_boundary),
    where hit_boundary says the wall or the ceiling had to push the point back.
    """
    (x, y, z), (vx, vy, vz) = pos, vel
    rho = torch.sqrt(x * x + y * y)
    ux, uy = x / rho.clamp(min=1e-9), y / rho.clamp(min=1e-9)
    out_wall = rho > arena.radius
    x, y = torch.where(out_wall, ux * arena.radius, x), torch.where(out_wall, uy * arena.radius, y)
    v_out = (vx * ux + vy * uy).clamp(min=0) * out_wall
    vx, vy = vx - v_out * ux, vy - v_out * uy
    out_top = z > arena.height
    z = z.clamp(max=arena.height)
    vz = torch.where(out_top, vz.clamp(max=0), vz)
    hit = out_wall | out_top
    for o in slots:
        dx, dy = x - o.x, y - o.y
        o_rho = torch.sqrt(dx * dx + dy * dy)
        side_depth = o.radius - o_rho  # > 0 inside the side surface
        top_depth = o.height - z  # > 0 below the top face
        inside = (side_depth > 0) & (top_depth > 0) & o.active
        through_side = inside & (side_depth <= top_depth)
        through_top = inside & ~through_side
        ox, oy = dx / o_rho.clamp(min=1e-9), dy / o_rho.clamp(min=1e-9)
        x = torch.where(through_side, o.x + ox * o.radius, x)
        y = torch.where(through_side, o.y + oy * o.radius, y)
        v_in = (vx * ox + vy * oy).clamp(max=0) * through_side
        vx, vy = vx - v_in * ox, vy - v_in * oy
        z = torch.where(through_top, o.height, z)
        vz = torch.where(through_top, vz.clamp(min=0), vz)
    return (x, y, z), (vx, vy, vz), hit


def surface_gap_components(pos: tuple, slots: tuple[ObstacleSlot, ...]) -> torch.Tensor:
    """Distance from points to the nearest active obstacle surface (inf without obstacles)."""
    x, y, z = pos
    gap = torch.full_like(x, float("inf"))
    for o in slots:
        radial = (torch.sqrt((x - o.x) ** 2 + (y - o.y) ** 2) - o.radius).clamp(min=0)
        vertical = (z - o.height).clamp(min=0)
        d = torch.sqrt(radial * radial + vertical * vertical)
        gap = torch.where(o.active, torch.minimum(gap, d), gap)
    return gap

