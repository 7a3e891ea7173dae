"""The ``crazyflie`` backend: a swarm of real Crazyflies through cflib, in rate mode.

Units and signs (cflib 0.1.34, firmware with CRTP protocol >= 12). ``commander.send_setpoint(roll,
pitch, yawrate, thrust)`` packs ``(roll, -pitch, yawrate, thrust)``; in rate mode
(``flightmode.stabModeRoll/Pitch = 0``) the firmware's RPYT decoder puts those values into the
rate setpoint unchanged, and its PID rate loop tracks roll against ``gyro.x``, pitch against
``-gyro.y`` and yaw (integrated into the yaw setpoint, counter-clockwise positive) against
``gyro.z``. Net effect: the three arguments are the body rates about the Crazyflie's x (front),
y (left), z (up) axes in deg/s, the same right-handed body frame as dualcl's simulator, so

    roll = degrees(w_x),  pitch = degrees(w_y)  (cflib negates it, the firmware's -gyro.y undoes it),
    yawrate = degrees(w_z)

(positive pitch = nose down, as a cflib user's "pitch forward"). Thrust: an integer 10001-60000
from the policy's collective thrust through :class:`ThrustMap`.

Sequence per drone, before anything is streamed: connect, check the protocol version, set and
confirm (the firmware's echo of each write) ``stabilizer.estimator = 2`` (Kalman),
``stabilizer.controller = 1`` (PID), ``commander.enHighLevel = 1``, ``flightmode.althold /
poshold / posSet = 0`` and ``flightmode.stabModeRoll / Pitch / Yaw = 0`` (rate); start the
``pm.vbat``, gyro and ``controller.actuatorThrust`` logs; forward the motion-capture poses (at most every 20 ms per
drone: the radio's budget) with ``extpos.send_extpose``; reset the Kalman filter; arm through ``supervisor.send_arming_request``
and wait for ``supervisor.is_armed``; unlock the RPYT thrust lock with one zero setpoint while
still on the floor and hand priority back (``send_notify_setpoint_stop``); take off with the
high-level commander and ``go_to`` the spawn; hover and calibrate (below); only then stream.
Landing: ``send_notify_setpoint_stop`` (the high-level commander takes over again), ``land``, then
``stop`` and disarm.
"""
from __future__ import annotations

import math
import threading

import numpy as np

THRUST_MIN, THRUST_MAX = 10001, 60000
# Per-rotor thrust [N] against the command (PWM 0-65535) of a Crazyflie 2.0, Foerster (2015), "System
# identification of the Crazyflie 2.0 nano quadrocopter", ETH Zurich: only its shape is used, the
# scale comes from each drone's hover calibration.
FOERSTER = (2.130295e-11, 1.032633e-6, 5.484560e-4)

REQUIRED_PARAMS = (("stabilizer.estimator", 2), ("stabilizer.controller", 1), ("commander.enHighLevel", 1),
                   ("flightmode.althold", 0), ("flightmode.poshold", 0), ("flightmode.posSet", 0),
                   ("flightmode.stabModeRoll", 0), ("flightmode.stabModePitch", 0), ("flightmode.stabModeYaw", 0))
MIN_PROTOCOL = 12  # the supervisor (arming) port


class ThrustMap:
    """Collective thrust [N] <-> Crazyflie thrust command, per drone.

    The command sets the motors' PWM and a rotor's thrust grows with it as Foerster's quadratic
    F(c) = a c^2 + b c + c0. Calibration gives the command ``hover_cmd`` that holds the real drone
    in hover; the policy's thrust T is taken relative to the hover thrust of the body it was
    trained on (``hover_thrust`` = m_sim g), so the real drone gets the same acceleration:
    F(command) = (T / hover_thrust) F(hover_cmd). The inverse is the quadratic's positive root,
    clipped to 10001-60000 and rounded."""

    def __init__(self, hover_cmd: float, hover_thrust: float, shape=FOERSTER):
        if not THRUST_MIN < hover_cmd < THRUST_MAX:
            raise ValueError(f"hover command {hover_cmd} is outside {THRUST_MIN}-{THRUST_MAX}")
        if not hover_thrust > 0:
            raise ValueError(f"hover thrust must be > 0 N, got {hover_thrust}")
        self.hover_cmd, self.hover_thrust = float(hover_cmd), float(hover_thrust)
        self.a, self.b, self.c = shape
        self.f_hover = self._f(self.hover_cmd)

    def _f(self, cmd):
        return (self.a * cmd + self.b) * cmd + self.c

    def to_thrust(self, cmd) -> np.ndarray:
        """Collective thrust [N] the drone gives at command ``cmd`` (in the policy's body's scale)."""
        return self._f(np.asarray(cmd, dtype=np.float64)) / self.f_hover * self.hover_thrust

    def to_command(self, thrust) -> np.ndarray:
        target = np.asarray(thrust, dtype=np.float64) / self.hover_thrust * self.f_hover
        disc = np.maximum(self.b * self.b - 4 * self.a * (self.c - target), 0.0)
        cmd = (-self.b + np.sqrt(disc)) / (2 * self.a)
        return np.clip(np.rint(cmd), THRUST_MIN, THRUST_MAX).astype(np.int64)


def to_cflib(setpoint, thrust_map: ThrustMap) -> tuple[float, float, float, int]:
    """One drone's setpoint (w_x, w_y, w_z rad/s, thrust N) -> send_setpoint's arguments."""
    wx, wy, wz, thrust = (float(v) for v in setpoint)
    return math.degrees(wx), math.degrees(wy), math.degrees(wz), int(thrust_map.to_command(thrust))


class CflibApi:
    """The real cflib: radio drivers, SyncCrazyflie links, LogConfig (imported on first use)."""

    def __init__(self, cache: str | None = "./cache"):
        try:
            import cflib.crtp
            from cflib.crazyflie import Crazyflie
            from cflib.crazyflie.log import LogConfig
            from cflib.crazyflie.syncCrazyflie import SyncCrazyflie
        except ImportError as e:
            raise ValueError(f"--backend crazyflie needs cflib (pip install -e '.[fly]'): {e}") from None
        cflib.crtp.init_drivers()
        self._Crazyflie, self._Sync, self.LogConfig = Crazyflie, SyncCrazyflie, LogConfig
        self.cache, self.links = cache, []

    def connect(self, uri: str):
        scf = self._Sync(uri, cf=self._Crazyflie(rw_cache=self.cache))
        scf.open_link()
        scf.wait_for_params()
        self.links.append(scf)
        return scf.cf

    def close(self) -> None:
        for scf in self.links:
            try:
                scf.close_link()
            except Exception:  # noqa: BLE001 -- closing what is left; nothing to do about a dead link
                pass


class CrazyflieSwarm:
    """The command sink for real Crazyflies (see the module docstring for the sequence)."""

    name = "crazyflie"

    def __init__(self, uris, clock, hover_thrust: float, api=None, calibration: dict | None = None,
                 confirm_timeout: float = 5.0, takeoff_duration: float = 2.5, goto_duration: float = 3.0,
                 calibrate_s: float = 2.0, land_speed: float = 0.25, min_height: float = 0.3,
                 pose_timeout: float = 0.1, estimator_settle: float = 2.0, extpose_period: float = 0.02):
        if not uris:
            raise ValueError("--backend crazyflie needs --uris (one radio URI per drone)")
        self.uris, self.clock = list(uris), clock
        self.num_drones = len(self.uris)
        self.api = api
        self.hover_thrust = hover_thrust
        self.calibration = dict(calibration or {})
        self.confirm_timeout, self.takeoff_duration, self.goto_duration = confirm_timeout, takeoff_duration, goto_duration
        self.calibrate_s, self.land_speed, self.min_height = calibrate_s, land_speed, min_height
        self.pose_timeout, self.estimator_settle = pose_timeout, estimator_settle
        # the radio's budget: poses go out at most every extpose_period s per drone (a mocap at
        # 300 Hz would otherwise send 1200 packets/s for four drones on one radio)
        self.extpose_period = extpose_period
        self._last_extpose = np.full(len(self.uris), -np.inf)
        n = self.num_drones
        self.cfs = [None] * n
        self.confirmed = np.zeros(n, bool)  # rate-mode etc. parameters echoed back
        self.armed = np.zeros(n, bool)
        self.ready = np.zeros(n, bool)  # may stream setpoints
        self.landing = np.zeros(n, bool)
        self.land_until = np.zeros(n)
        self.maps: list[ThrustMap | None] = [None] * n
        self.vbat = [None] * n
        self.gyro_deg = [None] * n
        self._thrust_samples: list[list] = [[] for _ in range(n)]
        self._sampling = False
        self._lock = threading.Lock()
        self.log_configs = []
        self.events = []  # (time, text): the runner copies them into the flight log
        self.source = None

    # ------------------------------------------------------------------ helpers
    def _event(self, text: str) -> None:
        self.events.append((self.clock.now(), text))

    def _wait(self, seconds: float, check=None) -> None:
        end = self.clock.now() + seconds
        while self.clock.now() < end:
            if check is not None:
                check()
            self.clock.sleep_until(min(end, self.clock.now() + 0.02))

    def _check_poses(self) -> None:
        from dualcl.deploy.safety import LandAll
        frame = self.source.read(self.clock.now())
        age = self.clock.now() - frame.stamp
        if np.max(age) > self.pose_timeout:
            raise LandAll(f"watchdog: drone {int(np.argmax(age))}: pose is {np.max(age) * 1e3:.0f} ms old "
                          f"during take-off (limit {self.pose_timeout * 1e3:.0f} ms)")

    def _confirm_param(self, i: int, name: str, value: int) -> None:
        cf = self.cfs[i]
        group, short = name.split(".")
        got = threading.Event()

        def echo(complete_name, value_s):
            try:
                ok = complete_name == name and float(value_s) == float(value)
            except ValueError:
                ok = False
            if ok:
                got.set()
        cf.param.add_update_callback(group=group, name=short, cb=echo)
        cf.param.set_value(name, value)
        end = self.clock.now() + self.confirm_timeout
        while not got.is_set() and self.clock.now() < end:
            self.clock.sleep_until(self.clock.now() + 0.01)
        cf.param.remove_update_callback(group=group, name=short, cb=echo)
        if not got.is_set():
            raise RuntimeError(f"drone {i} ({self.uris[i]}): parameter {name} = {value} was not confirmed "
                               f"within {self.confirm_timeout} s")

    def _start_logs(self, i: int) -> None:
        cf, LogConfig = self.cfs[i], self.api.LogConfig
        batt = LogConfig(name="dualcl_vbat", period_in_ms=100)
        batt.add_variable("pm.vbat", "float")
        batt.data_received_cb.add_callback(lambda ts, data, lc, i=i: self._on_vbat(i, data))
        gyro = LogConfig(name="dualcl_gyro", period_in_ms=20)  # the loop's rate
        for axis in "xyz":
            gyro.add_variable(f"gyro.{axis}", "float")
        gyro.add_variable("controller.actuatorThrust", "float")
        gyro.data_received_cb.add_callback(lambda ts, data, lc, i=i: self._on_gyro(i, data))
        for lc in (batt, gyro):
            cf.log.add_config(lc)
            lc.start()
            self.log_configs.append(lc)

    def _on_vbat(self, i, data) -> None:
        self.vbat[i] = float(data["pm.vbat"])

    def _on_gyro(self, i, data) -> None:
        self.gyro_deg[i] = (float(data["gyro.x"]), float(data["gyro.y"]), float(data["gyro.z"]))
        if self._sampling and not self.ready[i]:
            self._thrust_samples[i].append(float(data["controller.actuatorThrust"]))

    def _forward_pose(self, frame) -> None:
        """Every motion-capture frame to every connected drone's estimator (any phase)."""
        for i, cf in enumerate(self.cfs):
            if cf is None or not np.isfinite(frame.stamp[i]):
                continue
            if frame.stamp[i] - self._last_extpose[i] < self.extpose_period - 1e-6:
                continue
            self._last_extpose[i] = frame.stamp[i]
            (x, y, z), (qw, qx, qy, qz) = frame.pos[i], frame.quat[i]
            cf.extpos.send_extpose(float(x), float(y), float(z), float(qx), float(qy), float(qz), float(qw))

    # ------------------------------------------------------------------ the sink interface
    def prepare(self, spawn, source) -> None:
        """Connect, configure and confirm, arm, take off to ``spawn`` [N, 3], calibrate."""
        if self.api is None:
            self.api = CflibApi()
        spawn = np.asarray(spawn, dtype=np.float64)
        if spawn.shape != (self.num_drones, 3):
            raise ValueError(f"{self.num_drones} URIs for a task of {spawn.shape[0]} drones")
        self.source = source
        for i, uri in enumerate(self.uris):
            cf = self.cfs[i] = self.api.connect(uri)
            version = cf.platform.get_protocol_version()
            if version < MIN_PROTOCOL:
                raise RuntimeError(f"drone {i} ({uri}): CRTP protocol {version} < {MIN_PROTOCOL}: update the "
                                   "firmware (arming through the supervisor and the rate-mode conventions "
                                   "here need it)")
            for name, value in REQUIRED_PARAMS:
                self._confirm_param(i, name, value)
            self.confirmed[i] = True
            self._event(f"drone {i} ({uri}): parameters confirmed")
            self._start_logs(i)
        source.add_listener(self._forward_pose)
        for i in range(self.num_drones):  # the Kalman filter starts from the external pose
            self._confirm_param(i, "kalman.resetEstimation", 1)
            self._confirm_param(i, "kalman.resetEstimation", 0)
        self._wait(self.estimator_settle, self._check_poses)
        for i, cf in enumerate(self.cfs):
            cf.supervisor.send_arming_request(True)
        end = self.clock.now() + self.confirm_timeout
        while not self.armed.all() and self.clock.now() < end:
            for i, cf in enumerate(self.cfs):
                self.armed[i] = self.armed[i] or bool(cf.supervisor.is_armed)
            if not self.armed.all():
                self.clock.sleep_until(self.clock.now() + 0.05)
        if not self.armed.all():
            bad = [self.uris[i] for i in np.flatnonzero(~self.armed)]
            raise RuntimeError(f"not armed within {self.confirm_timeout} s: {', '.join(bad)}")
        self._event("all drones armed")
        for cf in self.cfs:
            cf.commander.send_setpoint(0.0, 0.0, 0.0, 0)  # clears the RPYT thrust lock, motors still off
            cf.commander.send_notify_setpoint_stop()  # the high-level commander may take over
        heights = np.maximum(spawn[:, 2], self.min_height)
        for i, cf in enumerate(self.cfs):
            cf.high_level_commander.takeoff(float(heights[i]), self.takeoff_duration)
        self._wait(self.takeoff_duration + 0.5, self._check_poses)
        for i, cf in enumerate(self.cfs):
            x, y, _ = spawn[i]
            cf.high_level_commander.go_to(float(x), float(y), float(heights[i]), 0.0, self.goto_duration)
        self._wait(self.goto_duration + 0.5, self._check_poses)
        self._event("at the spawn positions")
        self._calibrate()
        self.ready[:] = True

    def _calibrate(self) -> None:
        """Hover command per drone: the median of the PID controller's ``actuatorThrust`` over
        ``calibrate_s`` s of hover at the spawn (or the value given for its URI)."""
        self._sampling = True
        if any(u not in self.calibration for u in self.uris):
            self._wait(self.calibrate_s, self._check_poses)
        self._sampling = False
        for i, uri in enumerate(self.uris):
            if uri in self.calibration:
                cmd = float(self.calibration[uri])
            else:
                samples = self._thrust_samples[i]
                if len(samples) < 10:
                    raise RuntimeError(f"drone {i} ({uri}): only {len(samples)} thrust samples in "
                                       f"{self.calibrate_s} s of hover; is the log running?")
                cmd = float(np.median(samples))
            if not 15000 <= cmd <= 58000:
                raise RuntimeError(f"drone {i} ({uri}): hover command {cmd:.0f} is implausible (expected "
                                   "15000-58000): check the propellers, battery and mass")
            self.maps[i] = ThrustMap(cmd, self.hover_thrust)
            self._event(f"drone {i} ({uri}): hover command {cmd:.0f}")

    def send(self, setpoints, active, now):
        """Stream one setpoint to every active, ready, not-landing drone; returns the commands."""
        out = [None] * self.num_drones
        for i in np.flatnonzero(active):
            if self.landing[i]:
                continue
            if not (self.ready[i] and self.confirmed[i] and self.armed[i]):
                raise RuntimeError(f"drone {i}: refusing to stream before its parameters and arming are confirmed")
            cmd = to_cflib(setpoints[i], self.maps[i])
            self.cfs[i].commander.send_setpoint(*cmd)
            out[i] = cmd
        return out

    def land(self, which, reason: str = "") -> None:
        now = self.clock.now()
        frame = self.source.read(now) if self.source is not None else None
        for i in which:
            cf = self.cfs[i]
            if cf is None or self.landing[i]:
                continue
            self.landing[i] = True
            if not self.armed[i]:
                continue  # never took off
            z = float(frame.pos[i, 2]) if frame is not None and np.isfinite(frame.pos[i, 2]) else 1.0
            duration = max(1.5, z / self.land_speed)
            cf.commander.send_notify_setpoint_stop()
            cf.high_level_commander.land(0.0, duration)
            self.land_until[i] = now + duration
            self._event(f"drone {i}: landing ({reason})")

    def wait_landed(self, timeout: float = 10.0) -> bool:
        now = self.clock.now()
        self._wait(min(timeout, max(0.0, float(self.land_until.max()) - now) + 0.5))
        for i, cf in enumerate(self.cfs):
            if cf is not None and self.armed[i] and self.landing[i]:
                cf.high_level_commander.stop()
                cf.supervisor.send_arming_request(False)
        return True

    def landed(self) -> np.ndarray:
        return self.landing & (self.land_until <= self.clock.now())

    def battery(self):
        return list(self.vbat)

    def gyro(self):
        """Newest gyro reading per drone in rad/s (body frame), None until every drone has one."""
        if any(g is None for g in self.gyro_deg):
            return None
        return np.radians(np.array(self.gyro_deg, dtype=np.float64))

    def close(self) -> None:
        for lc in self.log_configs:
            try:
                lc.stop()
            except Exception:  # noqa: BLE001
                pass
        if self.api is not None:
            self.api.close()

    def describe(self) -> dict:
        return {"backend": "crazyflie", "uris": self.uris, "hover_commands": [None if m is None else m.hover_cmd
                                                                               for m in self.maps]}
