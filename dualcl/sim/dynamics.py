"""Batched Crazyflie dynamics: CTBR action -> body-rate loop -> mixer -> lagged rotors -> rigid body.

State tensors are ``[num_envs, num_drones, ...]``; quaternions (w, x, y, z) rotate body to world;
angular velocity is in the body frame. One call of :meth:`CrazyflieDynamics.step` advances the
policy step dt = 0.016 s in ``substeps`` equal substeps; the body-rate loop and the rotor lag run
every substep, and the rotor lag per substep compounds to the release's 0.43 per 16 ms step.

The release (``release`` world profile) runs the loop once per 16 ms physics step. Its roll gain
gives an angular acceleration of 0.92 x 0.0052 / 1.4e-5 = 342 1/s per rad/s of rate error, i.e.
5.5 per step: alone that would diverge, but the rotor lag (0.43 per step) makes the closed loop
a damped oscillation (eigenvalues of modulus sqrt(1 - 0.43) = 0.755, period ~3 steps), so it rings
and settles. The ``paper`` profile uses 2 substeps of 8 ms (the step response of 4 or 8 substeps).

The controller and the physics may disagree about the body, as in the release: the rate loop and
the mixer use :class:`CrazyflieParams` (arm 0.043 m), the physics integrates ``body_mass`` and
applies the thrusts at ``body_arm_length`` (release: 0.0274 kg, 0.0396 m, so the realised torque
is 0.92x the commanded one).

Domain randomisation (``perturb`` of :meth:`CrazyflieDynamics.step_components`, per drone
[E, N]): the body's mass, the thrust coefficient the rotors realise and the rotor lag differ from
what the controller assumes; the rate loop and the mixer keep the nominal model, as a deployed
policy's controller would. Without ``perturb`` the arithmetic is exactly the nominal one.
"""
from __future__ import annotations

from dataclasses import dataclass, fields
import math
from typing import NamedTuple

import torch

from dualcl.sim.crazyflie import GRAVITY, CrazyflieParams
from dualcl.sim.vec import cross, norm, pack, quat_axes, quat_from_rotvec, quat_mul, unpack

DT = 0.016  # s, one policy step


@dataclass
class DroneState:
    pos: torch.Tensor  # [E, N, 3] m, world
    quat: torch.Tensor  # [E, N, 4] (w, x, y, z), body -> world
    vel: torch.Tensor  # [E, N, 3] m/s, world
    ang_vel: torch.Tensor  # [E, N, 3] rad/s, body
    throttle: torch.Tensor  # [E, N, 4] rotor speed / max rotor speed, in [0, 1]

    def clone(self) -> "DroneState":
        return DroneState(**{f.name: getattr(self, f.name).clone() for f in fields(self)})


class DroneComponents(NamedTuple):
    """The same state unpacked into contiguous component arrays [E, N] (see dualcl.sim.vec)."""
    pos: tuple
    quat: tuple
    vel: tuple
    ang_vel: tuple
    throttle: tuple

    @classmethod
    def of(cls, s: DroneState) -> "DroneComponents":
        return cls(unpack(s.pos), unpack(s.quat), unpack(s.vel), unpack(s.ang_vel), unpack(s.throttle))

    def packed(self) -> DroneState:
        return DroneState(pack(self.pos), pack(self.quat), pack(self.vel), pack(self.ang_vel),
                          pack(self.throttle))


class CrazyflieDynamics:
    """Constant tensors of the model on one device, and the batched step."""

    def __init__(self, params: CrazyflieParams = CrazyflieParams(), dt: float = DT, substeps: int = 2,
                 max_speed: float | None = 1.0, gravity: float = GRAVITY,
                 device: torch.device | str = "cpu", dtype: torch.dtype = torch.float32,
                 body_mass: float | None = None, body_arm_length: float | None = None,
                 angular_damping: float = 0.0, clip_actions: bool = True, downwash: float = 0.0):
        if substeps < 1:
            raise ValueError(f"substeps must be >= 1, got {substeps}")
        if max_speed is not None and max_speed <= 0:
            raise ValueError(f"max_speed must be > 0 or None, got {max_speed}")
        self.params, self.dt, self.substeps, self.max_speed = params, dt, substeps, max_speed
        self.h = dt / substeps
        self.gravity = gravity
        self.mass = params.mass if body_mass is None else body_mass
        arm = params.arm_length if body_arm_length is None else body_arm_length
        self.angular_damping, self.clip_actions, self.downwash = angular_damping, clip_actions, downwash
        # Python floats: constants enter the arithmetic as scalars (cheap in eager, folded by compile).
        # The mixer is the controller's idea of the body, the allocation the physics' one.
        self.allocation = params.allocation_matrix(arm).tolist()  # (torque x, y, z, thrust) = A @ rotor thrusts
        self.mixer = torch.linalg.inv(params.allocation_matrix()).tolist()  # wrench -> rotor thrusts
        self.inertia = params.inertia
        self.rate_gain = params.rate_gain
        self.f_max = params.max_rotor_thrust
        # (1 - a_sub)^substeps = 1 - 0.43 per 16 ms: the release's rotor time constant.
        self.rotor_alpha = 1.0 - (1.0 - params.rotor_lag_per_step) ** (dt / DT / substeps)

    @property
    def hover_throttle(self) -> float:
        """Rotor throttle at which four rotors carry the body's weight (the release's reset throttle)."""
        return math.sqrt(self.mass * self.gravity / self.params.max_total_thrust)

    @property
    def hover_thrust_action(self) -> float:
        """The CTBR thrust action that asks for exactly the body's weight."""
        return 2.0 * self.mass * self.gravity / self.params.max_total_thrust - 1.0

    def hover_state(self, pos: torch.Tensor) -> DroneState:
        """Level, at rest, rotors spun up to hover throttle, at the given positions [E, N, 3]."""
        E, N, _ = pos.shape
        quat = torch.zeros(E, N, 4, device=pos.device, dtype=pos.dtype)
        quat[..., 0] = 1.0
        return DroneState(pos.clone(), quat, torch.zeros_like(pos), torch.zeros_like(pos),
                          torch.full((E, N, 4), self.hover_throttle, device=pos.device, dtype=pos.dtype))

    def action_to_command(self, action: torch.Tensor) -> tuple[tuple, torch.Tensor]:
        """CTBR action [..., 4] -> (desired body rates (x, y, z) rad/s, collective thrust N).

        action[..., :3]: roll, pitch, yaw rate, scaled by pi rad/s; action[..., 3]: collective
        thrust, mapped linearly from [-1, 1] to [0, max total thrust]. With ``clip_actions`` all
        four are clipped to [-1, 1] first. Without (the release: a Gaussian policy, no squashing)
        the rates are not clipped and the thrust is only floored at 0; a thrust above 1 asks for
        more than the rotors give, and the mixer's per-rotor clip to [0, f_max] saturates it.
        """
        a = unpack(action.clamp(-1.0, 1.0) if self.clip_actions else action)
        r = self.params.max_body_rate
        thrust = (a[3] + 1.0) * (0.5 * self.params.max_total_thrust)
        if not self.clip_actions:
            thrust = thrust.clamp(min=0.0)
        return (a[0] * r, a[1] * r, a[2] * r), thrust

    def step(self, s: DroneState, action: torch.Tensor) -> tuple[DroneState, torch.Tensor]:
        """Advance one policy step (batch-first in and out); see :meth:`step_components`."""
        c, asked = self.step_components(DroneComponents.of(s), action)
        return c.packed(), asked

    def rotor_alpha_for(self, tau_scale: torch.Tensor) -> torch.Tensor:
        """Per-substep rotor lag for a rotor time constant ``tau_scale`` x the nominal one:
        1 - exp(-h / (s tau)) = 1 - (1 - alpha)^(1 / s)."""
        return 1.0 - (1.0 - self.rotor_alpha) ** (1.0 / tau_scale)

    def step_components(self, s: DroneComponents, action: torch.Tensor,
                        perturb: tuple | None = None) -> tuple[DroneComponents, torch.Tensor]:
        """Advance one policy step. Returns the new state and, per drone, the largest speed the
        dynamics asked for before the speed limit ([E, N] m/s; what a speed penalty looks at).

        ``perturb``: None (the nominal body) or (mass scale, thrust coefficient scale, rotor lag
        per substep), each [E, N]: the physics integrates mass x scale, the rotors give scale x
        the thrust the controller expects of their throttle and follow their own lag."""
        rate_cmd, thrust_cmd = self.action_to_command(action)
        (px, py, pz), quat, (vx, vy, vz), (wx, wy, wz), thr = s
        h, (Ix, Iy, Iz), (gx, gy, gz) = self.h, self.inertia, self.rate_gain
        A, Minv, f_max, alpha = self.allocation, self.mixer, self.f_max, self.rotor_alpha
        m, c_drag, c_ang = self.mass, self.params.drag_coefficient, self.angular_damping
        f_real = f_max  # thrust of a rotor at full throttle, as the physics realises it
        if perturb is not None:
            mass_scale, thrust_scale, alpha = perturb
            m, f_real = m * mass_scale, f_max * thrust_scale
        asked = torch.zeros_like(px)
        for _ in range(self.substeps):
            # Body-rate P loop: desired torque = gain * (rate_cmd - rate); the mixer solves for the
            # four rotor thrusts, clipped to [0, f_max]; rotors follow with a first-order lag on
            # throttle (= rotor speed / max), thrust ~ throttle^2.
            tx, ty, tz = gx * (rate_cmd[0] - wx), gy * (rate_cmd[1] - wy), gz * (rate_cmd[2] - wz)
            f = []
            new_thr = []
            for i in range(4):
                f_des = (Minv[i][0] * tx + Minv[i][1] * ty + Minv[i][2] * tz + Minv[i][3] * thrust_cmd)
                target = torch.sqrt(f_des.clamp(0.0, f_max) / f_max)
                t_i = thr[i] + alpha * (target - thr[i])
                new_thr.append(t_i)
                f.append(f_real * t_i * t_i)
            thr = tuple(new_thr)
            torque = [A[k][0] * f[0] + A[k][1] * f[1] + A[k][2] * f[2] + A[k][3] * f[3] for k in range(3)]
            collective = f[0] + f[1] + f[2] + f[3]
            if self.downwash > 0:  # the others' rotor wash, from the poses at the start of the substep
                dwx, dwy, dwz = downwash_force((px, py, pz), quat_axes(quat)[1], collective, self.downwash)
            # Euler's equation in the body frame: I w' = torque - w x (I w) (- damping I w).
            gyro = cross((wx, wy, wz), (Ix * wx, Iy * wy, Iz * wz))
            w_old = (wx, wy, wz)
            wx = wx + h * (torque[0] - gyro[0]) / Ix
            wy = wy + h * (torque[1] - gyro[1]) / Iy
            wz = wz + h * (torque[2] - gyro[2]) / Iz
            if c_ang:
                wx, wy, wz = wx - h * c_ang * w_old[0], wy - h * c_ang * w_old[1], wz - h * c_ang * w_old[2]
            quat = quat_mul(quat, quat_from_rotvec((wx * h, wy * h, wz * h)))
            qn = torch.sqrt(quat[0] ** 2 + quat[1] ** 2 + quat[2] ** 2 + quat[3] ** 2)
            quat = tuple(q / qn for q in quat)
            _, (ux, uy, uz) = quat_axes(quat)
            a_t = collective / m
            ax, ay, az = ux * a_t, uy * a_t, uz * a_t
            if self.downwash > 0:
                ax, ay, az = ax + dwx / m, ay + dwy / m, az + dwz / m
            nvx = vx + h * (ax - c_drag * vx)
            nvy = vy + h * (ay - c_drag * vy)
            nvz = vz + h * (az - self.gravity - c_drag * vz)
            if self.max_speed is not None:
                speed = norm((nvx, nvy, nvz))
                asked = torch.maximum(asked, speed)
                k = self.max_speed / speed.clamp(min=self.max_speed)
                nvx, nvy, nvz = nvx * k, nvy * k, nvz * k
            # Trapezoid on velocity: exact for constant acceleration (free fall, hover).
            px, py, pz = px + 0.5 * h * (vx + nvx), py + 0.5 * h * (vy + nvy), pz + 0.5 * h * (vz + nvz)
            vx, vy, vz = nvx, nvy, nvz
        return DroneComponents((px, py, pz), quat, (vx, vy, vz), (wx, wy, wz), thr), asked


DOWNWASH_KR = 2.0  # radial width of the release's downwash model


def downwash_force(pos: tuple, up: tuple, collective: torch.Tensor, kz: float, kr: float = DOWNWASH_KR) -> tuple:
    """The release's simplified downwash: force on each drone from the others' rotor wash.

    For drone i below drone j along j's thrust axis u_j (distance z > 0 along it, r off it):
    F_i = -exp(-(kr r / z)^2 / 2) / (1 + kz z)^2 * T_j u_j, T_j = j's collective thrust; summed
    over j != i. Components [E, N] in and out (world frame, N). (A loop over the 12 ordered pairs
    of [E] columns: torch.compile fuses it into one kernel, 3x faster than gathered [E, N, N-1].)
    """
    N = pos[0].shape[1]
    p = [tuple(c[:, i] for c in pos) for i in range(N)]
    u = [tuple(c[:, i] for c in up) for i in range(N)]
    force = []
    for i in range(N):
        fx = fy = fz = 0.0
        for j in range(N):
            if j == i:
                continue
            rx, ry, rz = p[j][0] - p[i][0], p[j][1] - p[i][1], p[j][2] - p[i][2]
            ux, uy, uz = u[j]
            z = (rx * ux + ry * uy + rz * uz).clamp(min=0.0)  # i below j along j's thrust axis
            r2 = (rx - z * ux) ** 2 + (ry - z * uy) ** 2 + (rz - z * uz) ** 2
            w = torch.exp(-0.5 * kr * kr * r2 / (z * z).clamp(min=1e-12)) / (1.0 + kz * z) ** 2 * collective[:, j]
            fx, fy, fz = fx - w * ux, fy - w * uy, fz - w * uz
        force.append((fx, fy, fz))
    return tuple(torch.stack([f[k] for f in force], 1) for k in range(3))
