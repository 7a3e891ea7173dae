"""Crazyflie 2.x parameters (the numbers of the authors' release) and the derived matrices."""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch

GRAVITY = 9.81  # m/s^2


@dataclass(frozen=True)
class CrazyflieParams:
    mass: float = 0.028  # kg
    inertia: tuple[float, float, float] = (1.4e-5, 1.4e-5, 2.17e-5)  # kg m^2, body principal axes
    arm_length: float = 0.043  # m, rotor hub to centre
    rotor_angles_deg: tuple[float, ...] = (45.0, 135.0, 225.0, 315.0)  # X layout, from body +x
    rotor_directions: tuple[int, ...] = (-1, 1, -1, 1)  # sign of each rotor's reaction yaw torque
    force_constant: float = 2.88e-8  # N / (rad/s)^2
    moment_constant: float = 7.24e-10  # N m / (rad/s)^2
    max_rotor_speed: float = 2315.0  # rad/s
    rotor_lag_per_step: float = 0.43  # throttle += 0.43 (target - throttle) every 0.016 s
    drag_coefficient: float = 0.2  # linear drag, acceleration = -0.2 * v  [1/s]
    rate_gain: tuple[float, float, float] = (0.0052, 0.0052, 0.00025)  # N m per rad/s of rate error
    max_body_rate: float = math.pi  # rad/s for an action of +-1

    @property
    def max_rotor_thrust(self) -> float:
        """Thrust of one rotor at full speed: 2315^2 * 2.88e-8 ~ 0.154 N."""
        return self.force_constant * self.max_rotor_speed ** 2

    @property
    def rotor_time_constant(self) -> float:
        """Seconds of the rotors' first-order lag: exp(-0.016 / tau) = 1 - 0.43, tau = 28.5 ms."""
        return -0.016 / math.log(1.0 - self.rotor_lag_per_step)

    @property
    def max_total_thrust(self) -> float:
        return 4 * self.max_rotor_thrust

    @property
    def hover_throttle(self) -> float:
        """Rotor throttle (fraction of max speed) at which four rotors carry the weight."""
        return math.sqrt(self.mass * GRAVITY / self.max_total_thrust)

    @property
    def hover_thrust_action(self) -> float:
        """The CTBR thrust action in [-1, 1] that asks for exactly the weight."""
        return 2.0 * self.mass * GRAVITY / self.max_total_thrust - 1.0

    def allocation_matrix(self, arm_length: float | None = None) -> torch.Tensor:
        """A [4, 4] with (torque_x, torque_y, torque_z, thrust) = A @ rotor_thrusts (body frame),
        for rotors at ``arm_length`` (default: this model's arm).

        A rotor at (x, y) pushing f along body z gives torque r x f = (y f, -x f, 0); its drag
        gives a yaw torque direction * (moment / force constant) * f.
        """
        ang = torch.tensor(self.rotor_angles_deg, dtype=torch.float64) * math.pi / 180
        arm = self.arm_length if arm_length is None else arm_length
        x, y = arm * torch.cos(ang), arm * torch.sin(ang)
        yaw = torch.tensor(self.rotor_directions, dtype=torch.float64) * (
            self.moment_constant / self.force_constant)
        return torch.stack([y, -x, yaw, torch.ones(4, dtype=torch.float64)])
