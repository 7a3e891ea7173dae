"""Batched Crazyflie dynamics: CTBR action -> body-rate loop -> mixer -> lagged rotors -> rigid body.

State tensors are ``[num_envs, num_drones, ...]``; quaternions (w, x, y, z) rotate body to world;
angular velocity is in the body frame. One call of :meth:`CrazyflieDynamics.step` advances the
policy step dt = 0.016 s in ``substeps`` equal substeps. The body-rate loop and the rotor lag run
every substep (a real Crazyflie runs its rate loop at 500 Hz): the release's rate gain makes the
roll loop's bandwidth ~370 1/s, so evaluating it once per 16 ms step would be unstable. The rotor
lag per substep is chosen so that it compounds to the release's 0.43 per 16 ms step.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

import torch

from dualcl.sim.crazyflie import GRAVITY, CrazyflieParams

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


# ---------------------------------------------------------------------- quaternion helpers
def quat_mul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack([aw * bw - ax * bx - ay * by - az * bz,
                        aw * bx + ax * bw + ay * bz - az * by,
                        aw * by - ax * bz + ay * bw + az * bx,
                        aw * bz + ax * by - ay * bx + az * bw], -1)


def quat_axes(q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """World-frame body x axis (heading) and body z axis (up) of unit quaternions."""
    w, x, y, z = q.unbind(-1)
    heading = torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)], -1)
    up = torch.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], -1)
    return heading, up


def quat_from_rotvec(v: torch.Tensor) -> torch.Tensor:
    """exp map: rotation vector (axis * angle) -> unit quaternion; exact for small angles too."""
    angle = torch.linalg.vector_norm(v, dim=-1, keepdim=True)
    half = 0.5 * angle
    # sin(half)/angle -> 1/2 as angle -> 0; the Taylor branch avoids 0/0.
    k = torch.where(angle > 1e-6, torch.sin(half) / angle.clamp(min=1e-12), 0.5 - angle ** 2 / 48)
    return torch.cat([torch.cos(half), v * k], -1)


class CrazyflieDynamics:
    """Constant tensors of the model on one device, and the batched step."""

    def __init__(self, params: CrazyflieParams = CrazyflieParams(), dt: float = DT, substeps: int = 4,
                 max_speed: float | None = 1.0, gravity: float = GRAVITY,
                 device: torch.device | str = "cpu", dtype: torch.dtype = torch.float32):
        if substeps < 1:
            raise ValueError(f"substeps must be >= 1, got {substeps}")
        if max_speed is not None and max_speed <= 0:
            raise ValueError(f"max_speed must be > 0 or None, got {max_speed}")
        self.params, self.dt, self.substeps, self.max_speed = params, dt, substeps, max_speed
        self.h = dt / substeps
        self.gravity = gravity
        kw = dict(device=device, dtype=dtype)
        A = params.allocation_matrix()
        self.allocation = A.to(**kw)  # [4, 4]
        self.mixer = torch.linalg.inv(A).to(**kw)  # wrench -> rotor thrusts
        self.inertia = torch.tensor(params.inertia, **kw)
        self.rate_gain = torch.tensor(params.rate_gain, **kw)
        self.f_max = params.max_rotor_thrust
        # (1 - a_sub)^substeps = 1 - 0.43 * dt / 0.016: same time constant as the release.
        per_step = params.rotor_lag_per_step
        self.rotor_alpha = 1.0 - (1.0 - per_step) ** (dt / DT / substeps)
        self.gravity_vec = torch.tensor([0.0, 0.0, -gravity], **kw)

    def hover_state(self, pos: torch.Tensor) -> DroneState:
        """Level, at rest, rotors spun up to hover throttle, at the given positions [E, N, 3]."""
        E, N, _ = pos.shape
        quat = torch.zeros(E, N, 4, device=pos.device, dtype=pos.dtype)
        quat[..., 0] = 1.0
        return DroneState(pos.clone(), quat, torch.zeros_like(pos), torch.zeros_like(pos),
                          torch.full((E, N, 4), self.params.hover_throttle, device=pos.device,
                                     dtype=pos.dtype))

    def action_to_command(self, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """CTBR action in [-1, 1]^4 -> (desired body rates [.., 3] rad/s, collective thrust [..] N).

        action[..., :3]: roll, pitch, yaw rate, scaled by pi rad/s; action[..., 3]: thrust, mapped
        linearly from [-1, 1] to [0, max total thrust]. Values outside [-1, 1] are clipped.
        """
        a = action.clamp(-1.0, 1.0)
        rates = a[..., :3] * self.params.max_body_rate
        thrust = (a[..., 3] + 1.0) * 0.5 * self.params.max_total_thrust
        return rates, thrust

    def rotor_targets(self, ang_vel: torch.Tensor, rate_cmd: torch.Tensor,
                      thrust_cmd: torch.Tensor) -> torch.Tensor:
        """Body-rate P loop and mixer: desired torque = gain * (rate_cmd - rate), the mixer solves
        for four rotor thrusts, clipped to [0, f_max]; returns target throttles sqrt(f / f_max)."""
        torque = self.rate_gain * (rate_cmd - ang_vel)
        wrench = torch.cat([torque, thrust_cmd[..., None]], -1)
        f = (wrench @ self.mixer.T).clamp(0.0, self.f_max)
        return torch.sqrt(f / self.f_max)

    def step(self, s: DroneState, action: torch.Tensor) -> tuple[DroneState, torch.Tensor]:
        """Advance one policy step. Returns the new state and the largest speed each drone asked
        for before the speed limit ([E, N], m/s; what a speed penalty would look at)."""
        rate_cmd, thrust_cmd = self.action_to_command(action)
        pos, quat, vel, w, thr = s.pos, s.quat, s.vel, s.ang_vel, s.throttle
        h, I = self.h, self.inertia
        asked = torch.zeros_like(pos[..., 0])
        for _ in range(self.substeps):
            target = self.rotor_targets(w, rate_cmd, thrust_cmd)
            thr = thr + self.rotor_alpha * (target - thr)
            f = self.f_max * thr * thr  # thrust ~ throttle^2
            wrench = f @ self.allocation.T  # [.., 4]: torque xyz, collective thrust
            # Euler's equation in the body frame.
            w_dot = (wrench[..., :3] - torch.linalg.cross(w, I * w)) / I
            w = w + w_dot * h
            quat = quat_mul(quat, quat_from_rotvec(w * h))
            quat = quat / torch.linalg.vector_norm(quat, dim=-1, keepdim=True)
            _, up = quat_axes(quat)
            acc = up * (wrench[..., 3:] / self.params.mass) + self.gravity_vec \
                - self.params.drag_coefficient * vel
            new_vel = vel + acc * h
            if self.max_speed is not None:
                speed = torch.linalg.vector_norm(new_vel, dim=-1, keepdim=True)
                asked = torch.maximum(asked, speed[..., 0])
                new_vel = new_vel * (self.max_speed / speed.clamp(min=self.max_speed))
            # Trapezoid on velocity: exact for constant acceleration (free fall, hover).
            pos = pos + 0.5 * (vel + new_vel) * h
            vel = new_vel
        return DroneState(pos, quat, vel, w, thr), asked
