"""State sources: where a flight's drone poses come from.

A source has ``start()``, ``read(now) -> PoseFrame`` (the newest pose of every drone, with the
time each was received) and ``stop()``; ``add_listener(fn)`` calls ``fn(frame)`` on every new
frame (the Crazyflie sink forwards poses to the drones' estimators that way). The simulated
source is the simulated plant (:mod:`dualcl.deploy.sim`); this module has the motion-capture one.
"""
from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

MOCAP_TYPES = ("vicon", "optitrack", "optitrack_closed_source", "qualisys", "vrpn", "nokov", "motionanalysis",
               "fzmotion")


@dataclass
class PoseFrame:
    pos: np.ndarray  # [N, 3] m, world (arena axis on z, z up)
    quat: np.ndarray  # [N, 4] (w, x, y, z), body -> world
    stamp: np.ndarray  # [N] s, when each drone's pose was taken / received (the runner's clock)
    gyro: np.ndarray | None = None  # [N, 3] rad/s body rates when the source measures them
    vel: np.ndarray | None = None  # [N, 3] m/s true velocities (the simulated source only: for tests)


def import_motioncapture():
    try:
        import motioncapture
    except ImportError as e:
        raise ValueError("--mocap needs the motioncapture package (pip install -e '.[fly]'): " + str(e)) from None
    return motioncapture


class MocapSource:
    """Rigid-body poses from the ``motioncapture`` library (libmotioncapture: Vicon, OptiTrack,
    Qualisys, VRPN, ...). A background thread waits for frames; each frame's pose of a body is
    stamped with the clock when it arrives. A body missing from a frame keeps its old stamp, so
    the watchdog sees it age. ``connect``: a factory ``(type, {"hostname": host}) -> MotionCapture``
    (default ``motioncapture.connect``; tests pass a fake with the same interface)."""

    def __init__(self, kind: str, host: str, bodies: list[str], clock, connect=None):
        if connect is None and kind not in MOCAP_TYPES:
            raise ValueError(f"--mocap {kind}: unknown motion-capture type; valid: {', '.join(MOCAP_TYPES)}")
        self.kind, self.host, self.bodies, self.clock = kind, host, list(bodies), clock
        self._connect = connect
        n = len(self.bodies)
        self._pos = np.zeros((n, 3))
        self._quat = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
        self._stamp = np.full(n, -np.inf)
        self._lock = threading.Lock()
        self._listeners = []
        self._stop = threading.Event()
        self._thread = None
        self.frames = 0
        self.error: BaseException | None = None

    def add_listener(self, fn) -> None:
        self._listeners.append(fn)

    def start(self, thread: bool = True) -> None:
        """Connect; with ``thread`` (default) a daemon thread then polls frames (tests poll by hand)."""
        connect = self._connect or import_motioncapture().connect
        self.mc = connect(self.kind, {"hostname": self.host})
        if thread:
            self._thread = threading.Thread(target=self._run, name="mocap", daemon=True)
            self._thread.start()

    def poll_once(self) -> None:
        """Wait for one frame and take its poses (the thread's body; tests call it directly)."""
        self.mc.waitForNextFrame()
        now = self.clock.now()
        bodies = self.mc.rigidBodies
        with self._lock:
            for i, name in enumerate(self.bodies):
                rb = bodies.get(name)
                if rb is None:
                    continue
                p = np.asarray(rb.position, dtype=np.float64)
                q = rb.rotation
                quat = np.array([q.w, q.x, q.y, q.z], dtype=np.float64)
                if not (np.all(np.isfinite(p)) and np.all(np.isfinite(quat))):
                    continue  # an occluded body may come as NaN: treat it as missing
                self._pos[i], self._quat[i] = p, quat / np.linalg.norm(quat)
                self._stamp[i] = now
            self.frames += 1
        frame = self.read(now)
        for fn in self._listeners:
            fn(frame)

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                self.poll_once()
        except BaseException as e:  # noqa: BLE001 -- the watchdog sees the poses age; keep the cause
            self.error = e

    def read(self, now=None) -> PoseFrame:
        with self._lock:
            return PoseFrame(self._pos.copy(), self._quat.copy(), self._stamp.copy())

    def stop(self) -> None:
        self._stop.set()
