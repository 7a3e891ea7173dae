"""Safety checks of a flight. Each returns what to do; the runner does it.

* :class:`Geofence`: any estimated drone position beyond the arena radius + margin, above the
  arena height + margin (or NaN) lands **all** drones; a drone beyond the fence by more than
  ``kill_margin`` more (:meth:`Geofence.gross`) gets the emergency stop (motors off at once),
  the others land.
* :class:`Watchdog`: any drone's newest pose older than ``pose_timeout`` (100 ms default), never
  received, or with a NaN stamp lands all (a stalled or lost motion-capture stream, an occluded
  body). The runner also lands all when the policy raises, when an observation is not finite,
  and on SIGINT / SIGTERM / SIGHUP / SIGQUIT (a second signal: the emergency stop).
* :class:`TumbleGuard`: a drone tilted beyond ``max_angle`` (60 deg default: its z axis that far
  from the world's z) gets the emergency stop, the others land.
* :class:`BatteryMonitor`: a drone whose ``pm.vbat`` stayed below ``min_vbat`` for ``hold`` s
  lands (that drone only; the load sags the voltage for a moment in hard manoeuvres, which the
  hold time ignores). A non-finite reading counts as low (it never restarts the hold).
* The Crazyflie sink sends nothing to a drone before its rate-mode parameters and its arming
  are confirmed, and reports a lost radio link or a stale gyro (:mod:`dualcl.deploy.crazyflie`).

Every safety parameter is a finite number within the bounds of :data:`BOUNDS`
(:func:`check_bound`): no option can switch a check off (``--fence-margin inf``,
``--pose-timeout inf`` are refused).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

#: name -> (lowest, highest, unit, why): the stated bounds of every safety parameter. A value
#: outside them (or not finite) is refused before anything starts.
BOUNDS = {
    "fence_margin": (0.0, 1.0, "m", "beyond the arena the real room has walls; more than 1 m is no fence"),
    "kill_margin": (0.05, 2.0, "m", "how far past the fence a drone may get before its motors are cut"),
    "pose_timeout": (0.005, 0.5, "s", "a drone flies blind for this long; 0.5 s is 25 cycles at 50 Hz"),
    "gyro_timeout": (0.02, 0.5, "s", "the gyro log runs at 50 Hz; a body-rate reading older than this is stale"),
    "link_timeout": (0.05, 2.0, "s", "the firmware's own watchdog levels the drone after 0.5 s without setpoints"),
    "min_vbat": (3.0, 4.0, "V", "a single-cell LiPo: below 3.0 V it is damaged, above 4.0 V a full one lands"),
    "battery_hold": (0.1, 5.0, "s", "a voltage sag lasts a moment; a longer hold flies on an empty battery"),
    "tumble_angle": (30.0, 90.0, "deg", "beyond 90 deg the drone is upside down"),
    "rate": (10.0, 100.0, "Hz", "the policy acts at 62.5 Hz in training; below 10 Hz it is not the same "
             "controller, above 100 Hz four drones exceed one radio's packet budget"),
    "kept_window": (0.5, 30.0, "s", "the window over which the loop must keep its share of the ticks"),
}


def check_bound(name: str, value, flag: str | None = None) -> float:
    """``value`` as a float when it is finite and within :data:`BOUNDS` ``[name]``; ValueError
    (one line naming ``flag``, default ``--name-with-dashes``) otherwise."""
    lo, hi, unit, why = BOUNDS[name]
    flag = flag or "--" + name.replace("_", "-")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{flag} {value!r}: not a number") from None
    if not (math.isfinite(v) and lo <= v <= hi):
        raise ValueError(f"{flag} {value}: must be a finite number in [{lo:g}, {hi:g}] {unit} ({why})")
    return v


class LandAll(Exception):
    """Raised inside the loop when every drone must land; the message is the reason."""


class EmergencyStop(LandAll):
    """Raised inside the loop when ``drones`` must stop their motors at once (a gross fence
    breach, a tumble); every other drone lands."""

    def __init__(self, drones, reason: str):
        super().__init__(reason)
        self.drones = [int(i) for i in drones]


def tilt_degrees(quat) -> np.ndarray:
    """[N] angle between each body's z axis and the world's z axis, degrees, of [N, 4] (w, x, y, z)
    quaternions (body -> world): cos = 1 - 2 (x^2 + y^2) for a unit quaternion. NaN for a
    non-finite quaternion."""
    q = np.asarray(quat, dtype=np.float64)
    n2 = np.sum(q * q, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        c = 1.0 - 2.0 * (q[..., 1] ** 2 + q[..., 2] ** 2) / n2
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


@dataclass
class Geofence:
    radius: float  # arena radius [m]
    height: float  # arena height [m]
    margin: float = 0.2
    kill_margin: float = 0.5  # past the fence by more than this: the emergency stop

    def __post_init__(self):
        self.margin = check_bound("fence_margin", self.margin, "geofence margin")
        self.kill_margin = check_bound("kill_margin", self.kill_margin, "geofence kill margin")

    def gross(self, pos: np.ndarray) -> tuple[list[int], str] | None:
        """(drones, reason) of the drones more than ``kill_margin`` past the fence, None if none.
        A non-finite position is no gross breach (:meth:`violation` lands everyone for it)."""
        pos = np.asarray(pos, dtype=np.float64)
        r = np.hypot(pos[:, 0], pos[:, 1])
        rmax, zmax = self.radius + self.margin + self.kill_margin, self.height + self.margin + self.kill_margin
        with np.errstate(invalid="ignore"):
            out = np.flatnonzero((r > rmax) | (pos[:, 2] > zmax))
        if not len(out):
            return None
        i = int(out[0])
        where = f"{r[i]:.3f} m from the arena axis" if r[i] > rmax else f"z = {pos[i, 2]:.3f} m"
        return [int(j) for j in out], (f"emergency stop: drone {i} is {where}, more than {self.kill_margin} m past "
                                       f"the geofence ({self.radius} / {self.height} + {self.margin} m)")

    def violation(self, pos: np.ndarray) -> str | None:
        pos = np.asarray(pos, dtype=np.float64)
        r = np.hypot(pos[:, 0], pos[:, 1])
        for i in range(len(pos)):
            if not np.all(np.isfinite(pos[i])):
                return f"drone {i}: position is not finite ({pos[i].tolist()})"
            if r[i] > self.radius + self.margin:
                return (f"drone {i} left the geofence: {r[i]:.3f} m from the arena axis "
                        f"> {self.radius} + {self.margin} m")
            if pos[i, 2] > self.height + self.margin:
                return f"drone {i} left the geofence: z = {pos[i, 2]:.3f} m > {self.height} + {self.margin} m"
        return None


@dataclass
class Watchdog:
    pose_timeout: float = 0.1

    def __post_init__(self):
        self.pose_timeout = check_bound("pose_timeout", self.pose_timeout, "pose timeout")

    def violation(self, now: float, stamps: np.ndarray) -> str | None:
        stamps = np.asarray(stamps, dtype=np.float64)
        limit = f"(limit {self.pose_timeout * 1e3:.0f} ms)"
        # a NaN stamp is a failure of its own: it must not hide another drone's stale pose
        # (np.argmax would pick the NaN, whose age compares False against the limit)
        for i in np.flatnonzero(np.isnan(stamps)):
            return f"watchdog: drone {int(i)}: its pose stamp is NaN {limit}"
        if not np.isfinite(now):
            return f"watchdog: the clock reads {now} {limit}"
        age = now - stamps
        worst = int(np.argmax(age))
        if age[worst] > self.pose_timeout:
            what = "no pose yet" if not np.isfinite(age[worst]) else f"pose is {age[worst] * 1e3:.0f} ms old"
            return f"watchdog: drone {worst}: {what} {limit}"
        return None


@dataclass
class TumbleGuard:
    max_angle: float = 60.0  # degrees between the body's z axis and the world's

    def __post_init__(self):
        self.max_angle = check_bound("tumble_angle", self.max_angle, "tumble angle")

    def violation(self, quat: np.ndarray) -> tuple[list[int], str] | None:
        """(drones, reason) of the drones tilted beyond ``max_angle``, None if none. A
        non-finite quaternion is no tumble here (the observation check lands everyone for it)."""
        tilt = tilt_degrees(quat)
        with np.errstate(invalid="ignore"):
            out = np.flatnonzero(tilt > self.max_angle)
        if not len(out):
            return None
        i = int(out[0])
        return [int(j) for j in out], (f"emergency stop: drone {i} tumbles: tilted {tilt[i]:.0f} deg "
                                       f"(limit {self.max_angle:g} deg)")


@dataclass
class BatteryMonitor:
    min_vbat: float = 3.3
    hold: float = 1.0
    _low_since: dict = field(default_factory=dict)

    def __post_init__(self):
        self.min_vbat = check_bound("min_vbat", self.min_vbat, "minimum battery voltage")
        self.hold = check_bound("battery_hold", self.hold, "battery hold time")

    def low(self, now: float, vbat) -> list[int]:
        """Drones whose voltage has stayed below ``min_vbat`` for ``hold`` s (None: no reading
        yet). A non-finite reading (NaN, inf: a broken sensor or packet) counts as low: it keeps
        the hold running and never restarts it, so a drone whose readings stay NaN lands."""
        out = []
        if vbat is None:
            return out
        for i, v in enumerate(vbat):
            if v is None:
                self._low_since.pop(i, None)
                continue
            try:
                v = float(v)
            except (TypeError, ValueError):
                v = math.nan
            if math.isfinite(v) and v >= self.min_vbat:
                self._low_since.pop(i, None)
                continue
            since = self._low_since.setdefault(i, now)
            if now - since >= self.hold:
                out.append(i)
        return out
