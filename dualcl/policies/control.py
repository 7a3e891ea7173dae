"""Cascaded velocity controller: desired velocity (and yaw hold) -> the CTBR action a policy sends.

Heuristics and scripted policies fly through this, so they obey the same dynamics, rate loop and
speed limit as learned policies. Outer loop: acceleration = k_vel (v_des - v) + gravity and drag
compensation, tilt-limited; collective thrust = mass * (that acceleration . body z). Inner loop:
body rates proportional to the angle between the body z axis and the desired thrust direction
(expressed in the body frame), plus a yaw-rate term that holds heading at yaw 0.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from dualcl.env.pursuit import OBS_LAYOUT
from dualcl.sim.crazyflie import GRAVITY, CrazyflieParams
from dualcl.sim.vec import cross, norm, pack, quat_axes, quat_rotate_inverse, unpack


@dataclass(frozen=True)
class VelocityGains:
    k_vel: float = 6.0  # 1/s, acceleration per m/s of velocity error
    k_att: float = 12.0  # 1/s, body rate per rad of tilt error
    k_yaw: float = 3.0  # 1/s, yaw rate per rad of heading error
    max_tilt: float = 0.7  # rad, largest tilt the outer loop asks for


#: Gains per world profile. The release's rate loop runs once per 16 ms step and rings, and the
#: release's own heuristics flew a PID straight to the rotors, not through it: a stiffer velocity
#: loop and a softer attitude loop fly best through it (the search on the training distribution with
#: APF that chose these: docs/results/controller-gains.md).
PROFILE_GAINS = {"paper": VelocityGains(), "release": VelocityGains(k_vel=20.0, k_att=6.0)}


class VelocityController:
    """``mass``: the mass the thrust is computed for (default the model's 0.028 kg; the world's
    body mass when the flier knows it: the release's physics integrates 0.0274 kg, and this
    P-only loop would otherwise settle 0.035 m/s off a vertical command)."""

    def __init__(self, params: CrazyflieParams = CrazyflieParams(), gains: VelocityGains = VelocityGains(),
                 mass: float | None = None):
        self.params, self.gains = params, gains
        self.mass = params.mass if mass is None else mass

    def __call__(self, obs: torch.Tensor, v_des: torch.Tensor) -> torch.Tensor:
        """obs [E, N, OBS_DIM], desired world velocity [E, N, 3] -> CTBR actions [E, N, 4]."""
        p, g = self.params, self.gains
        q = unpack(obs[..., OBS_LAYOUT["quat"]])
        v = unpack(obs[..., OBS_LAYOUT["vel"]])
        vd = unpack(v_des)
        ax, ay, az = (g.k_vel * (vd[k] - v[k]) + p.drag_coefficient * v[k] for k in range(3))
        az = (az + GRAVITY).clamp(min=0.2 * GRAVITY)  # never ask to fall faster than ~free fall
        # Tilt limit: the horizontal demand may be at most tan(max_tilt) times the vertical one.
        horiz = torch.sqrt(ax * ax + ay * ay)
        k = torch.clamp(math.tan(g.max_tilt) * az / horiz.clamp(min=1e-9), max=1.0)
        ax, ay = ax * k, ay * k
        heading, up = quat_axes(q)
        thrust = self.mass * (ax * up[0] + ay * up[1] + az * up[2]).clamp(min=0)
        a_norm = norm((ax, ay, az))
        b3 = (ax / a_norm, ay / a_norm, az / a_norm)
        err = quat_rotate_inverse(q, cross(up, b3))  # rotation axis * sin(angle), body frame
        yaw = torch.atan2(heading[1], heading[0])
        rates = (g.k_att * err[0], g.k_att * err[1], g.k_att * err[2] - g.k_yaw * yaw)
        action = pack([r / p.max_body_rate for r in rates] + [2 * thrust / p.max_total_thrust - 1])
        return action.clamp(-1.0, 1.0)
