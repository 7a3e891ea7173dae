"""Batched Crazyflie dynamics: CTBR action -> body-rate loop -> mixer -> lagged rotors -> rigid body.

State tensors are ``[num_envs, num_drones, ...]``; quaternions (w, x, y, z) rotate body to world;
angular velocity is in the body frame. One call of :meth:`CrazyflieDynamics.step` advances the
policy step dt = 0.016 s in ``substeps`` equal substeps. The body-rate loop and the rotor lag run
every substep (a real Crazyflie runs its rate loop at 500 Hz): the release's rate gain makes the
roll loop's bandwidth ~370 1/s, so evaluating it once per 16 ms step would be unstable. The rotor
lag per substep is chosen so that it compounds to the release's 0.43 per 16 ms step.
"""
from __future__ import annotations

from dataclasses import dataclass, fields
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
                 device: torch.device | str = "cpu", dtype: torch.dtype = torch.float32):
        if substeps < 1:
            raise ValueError(f"substeps must be >= 1, got {substeps}")
        if max_speed is not None and max_speed <= 0:
            raise ValueError(f"max_speed must be > 0 or None, got {max_speed}")
        self.params, self.dt, self.substeps, self.max_speed = params, dt, substeps, max_speed
        self.h = dt / substeps
        self.gravity = gravity
        # Python floats: constants enter the arithmetic as scalars (cheap in eager, folded by compile).
        A = params.allocation_matrix()
        self.allocation = A.tolist()  # [4][4]: (torque x, y, z, thrust) = A @ rotor thrusts
        self.mixer = torch.linalg.inv(A).tolist()  # wrench -> rotor thrusts
        self.inertia = params.inertia
        self.rate_gain = params.rate_gain
        self.f_max = params.max_rotor_thrust
        # (1 - a_sub)^substeps = 1 - 0.43 per 16 ms: the release's rotor time constant.
        self.rotor_alpha = 1.0 - (1.0 - params.rotor_lag_per_step) ** (dt / DT / substeps)

    def hover_state(self, pos: torch.Tensor) -> DroneState:
        """Level, at rest, rotors spun up to hover throttle, at the given positions [E, N, 3]."""
        E, N, _ = pos.shape
        quat = torch.zeros(E, N, 4, device=pos.device, dtype=pos.dtype)
        quat[..., 0] = 1.0
        return DroneState(pos.clone(), quat, torch.zeros_like(pos), torch.zeros_like(pos),
                          torch.full((E, N, 4), self.params.hover_throttle, device=pos.device,
                                     dtype=pos.dtype))

    def action_to_command(self, action: torch.Tensor) -> tuple[tuple, torch.Tensor]:
        """CTBR action [..., 4] in [-1, 1] -> (desired body rates (x, y, z) rad/s, thrust N).

        action[..., :3]: roll, pitch, yaw rate, scaled by pi rad/s; action[..., 3]: collective
        thrust, mapped linearly from [-1, 1] to [0, max total thrust]. Values outside [-1, 1] are
        clipped.
        """
        a = unpack(action.clamp(-1.0, 1.0))
        r = self.params.max_body_rate
        thrust = (a[3] + 1.0) * (0.5 * self.params.max_total_thrust)
        return (a[0] * r, a[1] * r, a[2] * r), thrust

    def step(self, s: DroneState, action: torch.Tensor) -> tuple[DroneState, torch.Tensor]:
        """Advance one policy step (batch-first in and out); see :meth:`step_components`."""
        c, asked = self.step_components(DroneComponents.of(s), action)
        return c.packed(), asked

    def step_components(self, s: DroneComponents, action: torch.Tensor) -> tuple[DroneComponents, torch.Tensor]:
        """Advance one policy step. Returns the new state and, per drone, the largest speed the
        dynamics asked for before the speed limit ([E, N] m/s; what a speed penalty looks at)."""
        rate_cmd, thrust_cmd = self.action_to_command(action)
        (px, py, pz), quat, (vx, vy, vz), (wx, wy, wz), thr = s
        h, (Ix, Iy, Iz), (gx, gy, gz) = self.h, self.inertia, self.rate_gain
        A, Minv, f_max, alpha = self.allocation, self.mixer, self.f_max, self.rotor_alpha
        m, c_drag = self.params.mass, self.params.drag_coefficient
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
                f.append(f_max * t_i * t_i)
            thr = tuple(new_thr)
            torque = [A[k][0] * f[0] + A[k][1] * f[1] + A[k][2] * f[2] + A[k][3] * f[3] for k in range(3)]
            collective = f[0] + f[1] + f[2] + f[3]
            # Euler's equation in the body frame: I w' = torque - w x (I w).
            gyro = cross((wx, wy, wz), (Ix * wx, Iy * wy, Iz * wz))
            wx = wx + h * (torque[0] - gyro[0]) / Ix
            wy = wy + h * (torque[1] - gyro[1]) / Iy
            wz = wz + h * (torque[2] - gyro[2]) / Iz
            quat = quat_mul(quat, quat_from_rotvec((wx * h, wy * h, wz * h)))
            qn = torch.sqrt(quat[0] ** 2 + quat[1] ** 2 + quat[2] ** 2 + quat[3] ** 2)
            quat = tuple(q / qn for q in quat)
            _, (ux, uy, uz) = quat_axes(quat)
            a_t = collective / m
            nvx = vx + h * (ux * a_t - c_drag * vx)
            nvy = vy + h * (uy * a_t - c_drag * vy)
            nvz = vz + h * (uz * a_t - self.gravity - c_drag * vz)
            if self.max_speed is not None:
                speed = norm((nvx, nvy, nvz))
                asked = torch.maximum(asked, speed)
                k = self.max_speed / speed.clamp(min=self.max_speed)
                nvx, nvy, nvz = nvx * k, nvy * k, nvz * k
            # Trapezoid on velocity: exact for constant acceleration (free fall, hover).
            px, py, pz = px + 0.5 * h * (vx + nvx), py + 0.5 * h * (vy + nvy), pz + 0.5 * h * (vz + nvz)
            vx, vy, vz = nvx, nvy, nvz
        return DroneComponents((px, py, pz), quat, (vx, vy, vz), (wx, wy, wz), thr), asked
