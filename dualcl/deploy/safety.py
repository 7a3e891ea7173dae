"""Safety checks of a flight. Each returns what to do; the runner does it.

* :class:`Geofence`: any estimated drone position beyond the arena radius + margin, above the
  arena height + margin (or NaN) lands **all** drones.
* :class:`Watchdog`: any drone's newest pose older than ``pose_timeout`` (100 ms default) lands
  all (a stalled or lost motion-capture stream, an occluded body). The runner also lands all
  when the policy raises, and on Ctrl-C (KeyboardInterrupt).
* :class:`BatteryMonitor`: a drone whose ``pm.vbat`` stayed below ``min_vbat`` for ``hold`` s
  lands (that drone only; the load sags the voltage for a moment in hard manoeuvres, which the
  hold time ignores).
* The Crazyflie sink sends nothing to a drone before its rate-mode parameters and its arming
  are confirmed (:mod:`dualcl.deploy.crazyflie`).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


class LandAll(Exception):
    """Raised inside the loop when every drone must land; the message is the reason."""


@dataclass
class Geofence:
    radius: float  # arena radius [m]
    height: float  # arena height [m]
    margin: float = 0.2

    def __post_init__(self):
        if not self.margin >= 0:
            raise ValueError(f"geofence margin must be >= 0, got {self.margin}")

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
        if not self.pose_timeout > 0:
            raise ValueError(f"pose timeout must be > 0, got {self.pose_timeout}")

    def violation(self, now: float, stamps: np.ndarray) -> str | None:
        age = now - np.asarray(stamps, dtype=np.float64)
        worst = int(np.argmax(age))
        if age[worst] > self.pose_timeout:
            what = "no pose yet" if not np.isfinite(age[worst]) else f"pose is {age[worst] * 1e3:.0f} ms old"
            return f"watchdog: drone {worst}: {what} (limit {self.pose_timeout * 1e3:.0f} ms)"
        return None


@dataclass
class BatteryMonitor:
    min_vbat: float = 3.3
    hold: float = 1.0
    _low_since: dict = field(default_factory=dict)

    def low(self, now: float, vbat) -> list[int]:
        """Drones whose voltage has stayed below ``min_vbat`` for ``hold`` s (None: no reading)."""
        out = []
        if vbat is None:
            return out
        for i, v in enumerate(vbat):
            if v is None or not np.isfinite(v) or v >= self.min_vbat:
                self._low_since.pop(i, None)
                continue
            since = self._low_since.setdefault(i, now)
            if now - since >= self.hold:
                out.append(i)
        return out
