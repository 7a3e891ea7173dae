"""World geometry: the cylindrical arena, cylinder obstacles, and distances to them.

Conventions used everywhere in dualcl: SI units (metres, seconds, radians, newtons), a world
frame with z up and the arena axis on the z axis, quaternions stored as (w, x, y, z), and every
tensor batch-first: ``[num_envs, num_drones, ...]`` for drones, ``[num_envs, ...]`` for the
evader and ``[num_envs, max_obstacles, ...]`` for obstacles (with an ``active`` mask).
"""
from __future__ import annotations

from dataclasses import dataclass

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


def horizontal_norm(v: torch.Tensor) -> torch.Tensor:
    """|(x, y)| of the last axis (size >= 2)."""
    return torch.sqrt(v[..., 0] ** 2 + v[..., 1] ** 2)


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


def confine(pos: torch.Tensor, vel: torch.Tensor, arena: Arena, obstacle_xy: torch.Tensor,
            obstacle_radius: torch.Tensor, obstacle_height: torch.Tensor,
            obstacle_active: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Project points [E, P, 3] (with velocities) back into the free space.

    The arena wall and the ceiling are solid: a point beyond them is put back on them and loses
    its outward velocity. A point inside an active obstacle is moved out through the nearer face
    (side or top) and loses its velocity into that face. The floor is left to the caller (drones
    land, the evader is clamped). Returns (pos, vel, hit_boundary [E, P]) where hit_boundary says
    the wall or ceiling had to push the point back. Obstacles are assumed not to overlap (as on
    the training grid); a point is pushed out of its deepest obstacle only.
    """
    xy, z = pos[..., :2], pos[..., 2:]
    rho = torch.linalg.vector_norm(xy, dim=-1, keepdim=True)
    radial = xy / rho.clamp(min=1e-9)
    out_wall = rho > arena.radius
    xy = torch.where(out_wall, radial * arena.radius, xy)
    v_rad = (vel[..., :2] * radial).sum(-1, keepdim=True)
    vxy = torch.where(out_wall & (v_rad > 0), vel[..., :2] - v_rad * radial, vel[..., :2])
    out_top = z > arena.height
    z = torch.where(out_top, torch.full_like(z, arena.height), z)
    vz = torch.where(out_top, vel[..., 2:].clamp(max=0), vel[..., 2:])
    hit = (out_wall | out_top)[..., 0]

    # Obstacles: [E, P, M] geometry, then apply the push of the deepest one.
    rel = xy[..., :, None, :] - obstacle_xy[..., None, :, :]
    o_rho = torch.linalg.vector_norm(rel, dim=-1)
    side_depth = obstacle_radius[..., None, :] - o_rho  # > 0 inside the side surface
    top_depth = obstacle_height[..., None, :] - z  # > 0 below the top face
    depth = torch.minimum(side_depth, top_depth)
    depth = torch.where(obstacle_active[..., None, :], depth, torch.full_like(depth, -1.0))
    deepest, j = depth.max(-1, keepdim=True)  # [E, P, 1]
    inside = deepest > 0
    pick = (torch.arange(depth.shape[-1], device=pos.device) == j).to(pos.dtype)  # one-hot [E, P, M]
    centre = (pick[..., None] * obstacle_xy[..., None, :, :]).sum(-2)  # [E, P, 2]
    radius = (pick * obstacle_radius[..., None, :]).sum(-1, keepdim=True)
    top = (pick * obstacle_height[..., None, :]).sum(-1, keepdim=True)
    through_side = inside & ((pick * side_depth).sum(-1, keepdim=True) <= (pick * top_depth).sum(-1, keepdim=True))
    through_top = inside & ~through_side
    o_radial = xy - centre
    o_radial = o_radial / torch.linalg.vector_norm(o_radial, dim=-1, keepdim=True).clamp(min=1e-9)
    xy = torch.where(through_side, centre + o_radial * radius, xy)
    v_in = (vxy * o_radial).sum(-1, keepdim=True)
    vxy = torch.where(through_side & (v_in < 0), vxy - v_in * o_radial, vxy)
    z = torch.where(through_top, top, z)
    vz = torch.where(through_top, vz.clamp(min=0), vz)
    return torch.cat([xy, z], -1), torch.cat([vxy, vz], -1), hit
