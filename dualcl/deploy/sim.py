"""The ``sim`` backend: the project's simulator as the plant, stepped in real time, seen through a
simulated motion-capture system and commanded through a simulated radio.

:class:`SimPlant` is both the state source and the command sink of a flight. It holds a
``PursuitEvasionEnv`` with one copy (obstacles, floor, contacts, speed limit: the training world)
whose physics step is the world's substep (``paper``: 8 ms, ``release``: 16 ms), and advances it
lazily to the runner's clock whenever it is read or sent to, so it runs in real time with a real
clock and in virtual time with a test clock. Radio: each setpoint packet is dropped with
probability ``drop``, otherwise it arrives ``latency + U(0, jitter)`` s after it was sent; the plant
applies the newest packet that has arrived (a late older one never overrides a newer one) and
holds it until the next (a drone that has received nothing yet hovers: it was handed over from
the high-level commander hovering at its spawn). Motion capture: poses are the plant's, taken at
each physics step, delivered ``mocap_latency`` s later, with Gaussian position noise ``pos_noise``
[m] and a random rotation of std ``rot_noise`` [rad]; gyro readings (the Crazyflie's gyro log)
are the true body rates plus ``gyro_noise`` [rad/s]. Landing: the drone descends at 0.4 m/s
under the project's velocity controller and stops its motors at the floor (the high-level
commander's land); a drone whose state or landing command is not finite (an extreme command blew
the integration up) has its motors stopped instead, as :meth:`SimPlant.emergency_stop` does, and
its landing counts as failed. The plant's own evader is not used (the flight's virtual evader is).
"""
from __future__ import annotations

import collections
import dataclasses
import math

import numpy as np
import torch

from dualcl.deploy.sources import PoseFrame


class SimPlant:
    name = "sim"

    def __init__(self, task, world, clock, latency: float = 0.0, jitter: float = 0.0, drop: float = 0.0,
                 pos_noise: float = 0.0, rot_noise: float = 0.0, gyro_noise: float = 0.0,
                 mocap_latency: float = 0.0, seed: int = 0, plant_dt: float | None = None,
                 max_speed: float = 1.0, land_speed: float = 0.4):
        from dualcl.env.pursuit import EnvConfig, PursuitEvasionEnv
        from dualcl.env.profiles import WorldConfig
        from dualcl.policies.control import PROFILE_GAINS, VelocityController
        from dualcl.sim.dynamics import DT
        for name, v in (("latency", latency), ("jitter", jitter), ("pos_noise", pos_noise),
                        ("rot_noise", rot_noise), ("gyro_noise", gyro_noise), ("mocap_latency", mocap_latency)):
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"sim {name} must be a finite number >= 0, got {v}")
        if not 0 <= drop < 1:
            raise ValueError(f"sim drop probability must be in [0, 1), got {drop}")
        w = world.resolved() if isinstance(world, WorldConfig) else WorldConfig(world).resolved()
        h = plant_dt if plant_dt is not None else DT / w.substeps
        if not h > 0:
            raise ValueError(f"plant_dt must be > 0, got {h}")
        fields = {f.name for f in dataclasses.fields(WorldConfig)}
        pw = dataclasses.replace(w, substeps=1, **({"dt": h} if "dt" in fields else {}))
        self.config = EnvConfig(episode_length=10 ** 9, dt=h, world=pw, max_speed=max_speed)
        self.env = PursuitEvasionEnv(1, self.config)
        plant_task = task.clone()
        plant_task.evader_speed[:] = 0.0  # the plant's own evader stays put (the flight's is virtual)
        self.obs, _ = self.env.reset(plant_task)
        self.h, self.clock = h, clock
        self.num_drones = task.num_drones
        self.latency, self.jitter, self.drop = latency, jitter, drop
        self.pos_noise, self.rot_noise, self.gyro_noise = pos_noise, rot_noise, gyro_noise
        self.mocap_latency, self.land_speed = mocap_latency, land_speed
        self.rng = np.random.default_rng(seed)
        p = self.env.dynamics.params
        self.max_rate, self.max_thrust = p.max_body_rate, p.max_total_thrust
        hover = np.zeros(4)
        hover[3] = self.env.dynamics.hover_thrust_action
        self.action = np.tile(hover, (self.num_drones, 1))  # what each drone executes now
        self.inbox = [[] for _ in range(self.num_drones)]  # (arrival, sent, action) per drone
        self.last_sent = np.full(self.num_drones, -np.inf)  # send time of the packet in force
        self.landing = np.zeros(self.num_drones, bool)
        self.motors_off = np.zeros(self.num_drones, bool)
        self.broken = np.zeros(self.num_drones, bool)  # non-finite state or landing command: motors cut
        self.killed = np.zeros(self.num_drones, bool)  # emergency stop received
        self.controller = VelocityController(gains=PROFILE_GAINS.get(w.profile, PROFILE_GAINS["paper"]),
                                             mass=w.body_mass)
        self.floor = w.drone_half_height
        self.time = clock.now()
        self.start_time = self.time
        self.history = collections.deque(maxlen=max(4, int(mocap_latency / h) + 4))
        self._record()
        self.listeners = []
        self.sent_packets = self.dropped_packets = 0

    # ------------------------------------------------------------------ plant
    def _record(self) -> None:
        d = self.env.drones
        self.history.append((self.time, d.pos[0].numpy().astype(np.float64).copy(),
                             d.quat[0].numpy().astype(np.float64).copy(), d.ang_vel[0].numpy().astype(np.float64).copy(),
                             d.vel[0].numpy().astype(np.float64).copy()))

    def advance_to(self, now: float) -> None:
        while self.time + self.h <= now + 1e-9:
            t = self.time
            for i, box in enumerate(self.inbox):
                arrived = [m for m in box if m[0] <= t]
                if arrived:
                    newest = max(arrived, key=lambda m: m[1])
                    if newest[1] > self.last_sent[i]:
                        self.action[i], self.last_sent[i] = newest[2], newest[1]
                    self.inbox[i] = [m for m in box if m[0] > t]
            action = self.action.copy()
            d = self.env.drones
            state_ok = np.asarray(torch.isfinite(torch.cat([d.pos[0], d.quat[0], d.vel[0], d.ang_vel[0]], -1))
                                  .all(-1))
            self.broken |= ~state_ok
            if self.landing.any():
                v_des = torch.zeros(1, self.num_drones, 3)
                v_des[..., 2] = -self.land_speed
                ctrl = self.controller(self.obs, v_des)[0].numpy()
                z = self.env.drones.pos[0, :, 2].numpy()
                self.motors_off |= self.landing & (z <= self.floor + 0.03)
                self.broken |= self.landing & ~np.isfinite(ctrl).all(-1)
                action[self.landing] = ctrl[self.landing]
            self.motors_off |= self.broken
            action[self.motors_off] = [0.0, 0.0, 0.0, -1.0]
            action[~np.isfinite(action).all(-1)] = [0.0, 0.0, 0.0, -1.0]  # never a NaN into the physics
            self.obs = self.env.step(torch.as_tensor(action, dtype=torch.float32)[None]).obs
            self.time = t + self.h
            self._record()
            for fn in self.listeners:
                fn(self.read(self.time))

    # ------------------------------------------------------------------ source
    def add_listener(self, fn) -> None:
        self.listeners.append(fn)

    def start(self) -> None:
        pass

    def stop(self) -> None:
        pass

    def read(self, now: float | None = None) -> PoseFrame:
        now = self.clock.now() if now is None else now
        self.advance_to(now)
        # the newest sample that has reached the receiver
        sample = self.history[0]
        for s in self.history:
            if s[0] + self.mocap_latency <= now + 1e-9:
                sample = s
        t, pos, quat, rate, vel = sample
        pos = pos + self.rng.normal(0.0, self.pos_noise, pos.shape) if self.pos_noise else pos.copy()
        if self.rot_noise:
            quat = _perturb(quat, self.rng.normal(0.0, self.rot_noise, (len(quat), 3)))
        gyro = rate + self.rng.normal(0.0, self.gyro_noise, rate.shape) if self.gyro_noise else rate.copy()
        return PoseFrame(pos, quat, np.full(self.num_drones, t + self.mocap_latency), gyro, vel.copy())

    # ------------------------------------------------------------------ sink
    def prepare(self, spawn, source=None) -> None:
        """The plant starts at the spawn positions, hovering (where take-off would leave it)."""

    def to_action(self, setpoints: np.ndarray) -> np.ndarray:
        sp = np.asarray(setpoints, dtype=np.float64)
        return np.concatenate([sp[:, :3] / self.max_rate, 2 * sp[:, 3:] / self.max_thrust - 1], 1)

    def send(self, setpoints: np.ndarray, active: np.ndarray, now: float):
        self.advance_to(now)
        actions = self.to_action(setpoints)
        for i in np.flatnonzero(active):
            if self.landing[i]:
                continue
            self.sent_packets += 1
            if self.drop and self.rng.random() < self.drop:
                self.dropped_packets += 1
                continue
            delay = self.latency + (self.rng.uniform(0.0, self.jitter) if self.jitter else 0.0)
            self.inbox[i].append((now + delay, now, actions[i]))
        return None

    def land(self, which, reason: str = "") -> None:
        self.landing[list(which)] = True

    def emergency_stop(self, which, reason: str = "") -> None:
        """Motors off at once (the supervisor's emergency stop): the drone falls."""
        which = list(which)
        self.killed[which] = True
        self.motors_off[which] = True

    def landed(self) -> np.ndarray:
        return self.motors_off.copy()

    def wait_landed(self, timeout: float = 10.0) -> bool:
        """Fly the landing to the floor in plant time (nothing watches it in real time any more).
        False (a failed landing) when a landing drone is not down within ``timeout`` s or its
        motors had to be cut for a non-finite state (``failed_landings`` lists them)."""
        end = self.time + timeout
        step = max(self.h, 0.02)  # at least one physics step per pass: a plant_dt > 20 ms must advance too
        while not self.motors_off[self.landing].all() and self.time < end:
            self.advance_to(self.time + step)
        failed = self.landing & (~self.motors_off | (self.broken & ~self.killed))
        self.failed_landings = [int(i) for i in np.flatnonzero(failed)]
        return not self.failed_landings

    def battery(self):
        return None

    def close(self) -> None:
        pass

    def describe(self) -> dict:
        return {"backend": "sim", "plant_dt": self.h, "latency": self.latency, "jitter": self.jitter,
                "drop": self.drop, "pos_noise": self.pos_noise, "rot_noise": self.rot_noise,
                "gyro_noise": self.gyro_noise, "mocap_latency": self.mocap_latency, "world": self.env.world.describe()}


def _perturb(quat: np.ndarray, rotvec: np.ndarray) -> np.ndarray:
    """quat * exp(rotvec) for [N, 4] quaternions (w, x, y, z) and [N, 3] body rotation vectors."""
    angle = np.linalg.norm(rotvec, axis=-1, keepdims=True)
    k = np.where(angle > 1e-12, np.sin(angle / 2) / np.maximum(angle, 1e-12), 0.5)
    d = np.concatenate([np.cos(angle / 2), rotvec * k], -1)
    aw, ax, ay, az = quat.T
    bw, bx, by, bz = d.T
    out = np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                    aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], -1)
    return out / np.linalg.norm(out, axis=-1, keepdims=True)
