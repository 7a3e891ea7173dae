"""State estimation from motion-capture poses: velocity (alpha-beta filter) and body rates.

Velocity: an **alpha-beta filter** per drone and axis (a steady-state Kalman filter for a
constant-velocity model). With measurement z_k at interval T since the last one:

    predict  x- = x + T v
    residual r  = z_k - x-
    correct  x  = x- + alpha r,   v = v + (beta / T) r

``beta`` defaults to Benedict-Bordner's ``alpha^2 / (2 - alpha)`` (the optimum for a
manoeuvring target at given noise). Two closed-form properties the tests check:

* white position noise of std sigma gives, in steady state at constant T, a velocity error of
  std ``sigma / T * sqrt(2 beta^2 / (alpha (4 - 2 alpha - beta)))`` (Kalata 1984);
* a constant acceleration a gives a steady velocity lag of ``a T (alpha - beta / 2) / beta``
  (and a position lag ``a T^2 (1 - alpha) / beta``).

At the default alpha = 0.7 (beta = 0.377), T = 0.02 s (50 Hz), 1 mm motion-capture noise: velocity
noise 0.021 m/s, lag at 2 m/s^2 0.054 m/s (1.36 periods): the policy saw exact velocities in
training, so the default leans to little lag. The filter is started from the first pose at
zero velocity (the drones hover when the policy takes over).

Body rates from poses (when no gyro is logged): the rotation between successive orientations,
omega_body = log(q_prev^-1 q_now) / T, then a first-order low-pass (``rate_smoothing``).
Quaternions are (w, x, y, z), body -> world, as everywhere in dualcl; the sign of q is unified
with the previous one first (q and -q are the same rotation).
"""
from __future__ import annotations

import math

import numpy as np


def benedict_bordner_beta(alpha: float) -> float:
    return alpha * alpha / (2.0 - alpha)


def alpha_beta_noise_gain(alpha: float, beta: float) -> float:
    """Steady-state velocity-error std per unit position-noise std, times T (Kalata)."""
    return math.sqrt(2 * beta * beta / (alpha * (4 - 2 * alpha - beta)))


def alpha_beta_lag_gain(alpha: float, beta: float) -> float:
    """Steady-state velocity lag per unit (acceleration x T)."""
    return (alpha - beta / 2) / beta


class AlphaBetaFilter:
    """Vectorised alpha-beta filter over positions [N, 3] (every drone and axis independently)."""

    def __init__(self, alpha: float = 0.7, beta: float | None = None):
        beta = benedict_bordner_beta(alpha) if beta is None else beta
        # stability of the alpha-beta filter: 0 < alpha < 2, 0 < beta < 4 - 2 alpha
        if not (0 < alpha < 2 and 0 < beta < 4 - 2 * alpha):
            raise ValueError(f"alpha-beta filter gains alpha={alpha}, beta={beta} are unstable "
                             "(need 0 < alpha < 2, 0 < beta < 4 - 2 alpha)")
        self.alpha, self.beta = alpha, beta
        self.pos: np.ndarray | None = None
        self.vel: np.ndarray | None = None

    def reset(self, pos: np.ndarray, vel: np.ndarray | None = None) -> None:
        self.pos = np.array(pos, dtype=np.float64)
        self.vel = np.zeros_like(self.pos) if vel is None else np.array(vel, dtype=np.float64)

    def update(self, z: np.ndarray, dt) -> tuple[np.ndarray, np.ndarray]:
        """Correct with the measurement ``z`` [N, 3] taken ``dt`` s (a number or one per drone)
        after the previous one; a drone with dt <= 0 (the same frame again) is left as it is."""
        z = np.asarray(z, dtype=np.float64)
        if self.pos is None:
            self.reset(z)
            return self.pos.copy(), self.vel.copy()
        dt = np.broadcast_to(np.asarray(dt, dtype=np.float64), (len(z),))
        new = dt > 0
        if new.any():
            T = dt[new, None]
            pred = self.pos[new] + T * self.vel[new]
            r = z[new] - pred
            self.pos[new] = pred + self.alpha * r
            self.vel[new] = self.vel[new] + (self.beta / T) * r
        return self.pos.copy(), self.vel.copy()


def quat_conj_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """conj(a) * b for quaternions [..., 4] (w, x, y, z)."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    ax, ay, az = -ax, -ay, -az  # the conjugate
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw], -1)


def quat_log(q: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle) of unit quaternions [..., 4], angle in [0, pi]."""
    q = np.where(q[..., :1] < 0, -q, q)
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    angle = 2 * np.arctan2(s, q[..., :1])
    k = np.where(s > 1e-9, angle / np.maximum(s, 1e-12), 2.0)
    return v * k


class BodyRateFromPoses:
    """Body angular velocity [N, 3] rad/s from successive orientations, low-passed."""

    def __init__(self, smoothing: float = 0.5):
        if not 0 < smoothing <= 1:
            raise ValueError(f"rate smoothing must be in (0, 1], got {smoothing}")
        self.smoothing = smoothing
        self.quat: np.ndarray | None = None
        self.rate: np.ndarray | None = None

    def update(self, quat: np.ndarray, dt) -> np.ndarray:
        quat = np.asarray(quat, dtype=np.float64)
        if self.quat is None:
            self.quat, self.rate = quat.copy(), np.zeros((quat.shape[0], 3))
            return self.rate.copy()
        dt = np.broadcast_to(np.asarray(dt, dtype=np.float64), (len(quat),))
        new = dt > 0
        if new.any():
            # body frame: q_now = q_prev * dq, dq = exp(w T)
            raw = quat_log(quat_conj_mul(self.quat[new], quat[new])) / dt[new, None]
            self.rate[new] = self.rate[new] + self.smoothing * (raw - self.rate[new])
            self.quat[new] = quat[new]
        return self.rate.copy()
