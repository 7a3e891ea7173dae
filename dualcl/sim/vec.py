"""Component-wise vector maths for the hot path.

Public tensors are batch-first with the vector axis last (``[E, N, 3]``). On a CPU, PyTorch
handles a tiny last axis (3 or 4) and broadcasts over it slowly, so the simulator unpacks vectors
into tuples of contiguous component arrays (x, y, z each ``[E, N]``), does its arithmetic on
those, and packs them again at the boundary. This roughly triples eager speed here and changes
nothing in the maths.
"""
from __future__ import annotations

import torch

Vec = tuple  # (x, y, z) of same-shape tensors
Quat = tuple  # (w, x, y, z)


def unpack(t: torch.Tensor) -> tuple:
    """[..., K] -> K contiguous tensors [...]."""
    return tuple(t.movedim(-1, 0).contiguous().unbind(0))


def pack(components) -> torch.Tensor:
    """K tensors [...] -> [..., K]."""
    return torch.stack(tuple(components), -1)


def dot(a: Vec, b: Vec) -> torch.Tensor:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def norm(a: Vec) -> torch.Tensor:
    return torch.sqrt(dot(a, a))


def cross(a: Vec, b: Vec) -> Vec:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def quat_mul(a: Quat, b: Quat) -> Quat:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


def quat_axes(q: Quat) -> tuple[Vec, Vec]:
    """World-frame body x axis (heading) and body z axis (up) of a unit quaternion."""
    w, x, y, z = q
    heading = (1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y))
    up = (2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y))
    return heading, up


def quat_from_rotvec(v: Vec) -> Quat:
    """Exponential map: rotation vector (axis * angle) -> unit quaternion."""
    angle = norm(v)
    half = 0.5 * angle
    # sin(half) / angle -> 1/2 as angle -> 0; the series branch avoids 0 / 0.
    k = torch.where(angle > 1e-4, torch.sin(half) / angle.clamp(min=1e-12), 0.5 - angle * angle / 48)
    return (torch.cos(half), v[0] * k, v[1] * k, v[2] * k)


def quat_rotate_inverse(q: Quat, v: Vec) -> Vec:
    """World vector -> body frame: R(q)^T v."""
    w, x, y, z = q
    # t = 2 (q_vec x v); v' = v - w t + q_vec x t  (rotation by the conjugate)
    tx, ty, tz = 2 * (y * v[2] - z * v[1]), 2 * (z * v[0] - x * v[2]), 2 * (x * v[1] - y * v[0])
    return (v[0] - w * tx + (y * tz - z * ty), v[1] - w * ty + (z * tx - x * tz),
            v[2] - w * tz + (x * ty - y * tx))
