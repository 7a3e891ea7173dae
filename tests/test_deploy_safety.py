"""Every safety path of a flight: motion capture stops (watchdog), a drone leaves the geofence,
Ctrl-C, the policy raises or returns NaN, a low battery; and the log an interrupted flight leaves."""
import numpy as np
import pytest
import torch

from dualcl.deploy.flightlog import FlightLog, read_log
from dualcl.deploy.observe import FlightWorld, flight_config
from dualcl.deploy.runner import Runner, VirtualClock
from dualcl.deploy.safety import BatteryMonitor, Geofence, Watchdog
from dualcl.deploy.sim import SimPlant
from dualcl.deploy.sources import MocapSource, PoseFrame
from dualcl.env.profiles import WorldConfig
from dualcl.env.scenarios import get_scenario

T = 0.02


def _task(seed=0):
    return get_scenario("empty", 0.3, 1.0).sample(1, torch.Generator().manual_seed(seed))


def _world(task, profile="paper"):
    return FlightWorld(task, flight_config(WorldConfig(profile), 0.016, 800), T)


def hover(obs):
    a = torch.zeros(*obs.shape[:-1], 4)
    a[..., 3] = 2 * 0.028 * 9.81 / (4 * 2.88e-8 * 2315 ** 2) - 1
    return a


class ScriptedSource:
    """Poses from ``script(now) -> (pos [N, 3], stamp [N])``."""

    def __init__(self, script):
        self.script = script

    def start(self):
        pass

    def stop(self):
        self.stopped = True

    def read(self, now):
        pos, stamp = self.script(now)
        return PoseFrame(np.array(pos, float), np.tile([1.0, 0, 0, 0], (len(pos), 1)), np.array(stamp, float),
                         np.zeros((len(pos), 3)))


class Sink:
    def __init__(self):
        self.sent, self.landings, self.vbat, self.waited = [], [], None, False

    def prepare(self, spawn, source):
        pass

    def send(self, setpoints, active, now):
        self.sent.append((now, active.copy()))

    def land(self, which, reason=""):
        self.landings.append((sorted(which), reason))

    def wait_landed(self, timeout=10.0):
        self.waited = True
        return True

    def battery(self):
        return self.vbat

    def close(self):
        pass


def test_watchdog_lands_all_when_motion_capture_stops():
    # the motioncapture library (a fake of its interface) delivers frames until t = 0.5 s, then
    # nothing: the poses age, and the first cycle that sees one older than 100 ms lands all
    class FakeMC:
        def __init__(self, clock):
            self.clock = clock

        def waitForNextFrame(self):
            pass

        @property
        def rigidBodies(self):
            if self.clock.now() > 0.5:
                return {}  # the stream stalls (the bodies stop coming)

            class Q:
                w, x, y, z = 1.0, 0.0, 0.0, 0.0

            class RB:
                def __init__(self, p):
                    self.position, self.rotation = np.array(p), Q()
            return {f"cf{i + 1}": RB(p) for i, p in enumerate(task.drone_pos[0].tolist())}

    clock = VirtualClock()
    task = _task()
    mc = MocapSource("vicon", "host", ["cf1", "cf2", "cf3", "cf4"], clock, connect=lambda kind, cfg: FakeMC(clock))
    mc.start(thread=False)

    class Polled:  # a mocap frame every 10 ms of virtual time, as the library's thread would
        def __init__(self):
            self.t = 0.0

        def start(self):
            pass

        def stop(self):
            pass

        def read(self, now):
            while self.t <= now:
                clock_t, clock.t = clock.t, self.t
                mc.poll_once()
                clock.t = clock_t
                self.t += 0.01
            return mc.read(now)
    sink = Sink()
    res = Runner(_world(task), hover, Polled(), sink, clock, rate=50, duration=5.0).run()
    assert res.safety.startswith("watchdog") and "limit 100 ms" in res.safety
    landed_at = res.cycle_starts[-1]
    # the last pose came at <= 0.5 s; it is > 100 ms old from 0.6 s on: the cycle at 0.62 s
    assert 0.6 < landed_at <= 0.6 + 2 * T
    assert sink.landings == [([0, 1, 2, 3], res.safety)] and sink.waited
    assert all(now < landed_at for now, _ in sink.sent)  # nothing sent in the failing cycle


def test_geofence_lands_all():
    task = _task()
    spawn = task.drone_pos[0].numpy()

    def script(now):
        pos = spawn.copy()
        pos[2, 0] = 0.95 + 0.3 * now  # drone 2 drifts out along x: 0.9 + 0.2 m margin crossed at 0.5 s
        pos[2, 1] = 0.0
        return pos, np.full(4, now)
    sink = Sink()
    res = Runner(_world(task), hover, ScriptedSource(script), sink, VirtualClock(), rate=50, duration=5.0,
                 geofence=Geofence(0.9, 1.2, 0.2)).run()
    assert "drone 2 left the geofence" in res.safety
    assert 0.5 <= res.cycle_starts[-1] <= 0.5 + T
    assert sink.landings == [([0, 1, 2, 3], res.safety)]
    g = Geofence(0.9, 1.2, 0.2)
    assert g.violation(np.array([[0.0, 0.0, 1.39]])) is None
    assert "z = 1.410" in g.violation(np.array([[0.0, 0.0, 1.41]]))
    assert "not finite" in g.violation(np.array([[np.nan, 0.0, 0.5]]))


@pytest.mark.slow
def test_geofence_in_the_simulator_release_world():
    # full thrust in the open (release) arena: the drones climb through the ceiling until the
    # fence at 1.2 + 0.2 m lands them all; the plant then descends and stops its motors
    task = _task(3)
    clock = VirtualClock()
    plant = SimPlant(task, WorldConfig("release"), clock)
    up = lambda obs: torch.tensor([0.0, 0.0, 0.0, 1.0]).expand(*obs.shape[:-1], 4).clone()  # noqa: E731
    res = Runner(_world(task, "release"), up, plant, plant, clock, rate=50, duration=10.0).run()
    assert "left the geofence" in res.safety and "z = " in res.safety
    assert plant.landed().all()  # every drone came down and stopped
    assert float(plant.env.drones.pos[0, :, 2].max()) < 0.05


@pytest.mark.parametrize("failure", ["ctrl-c", "raises", "nan"])
def test_ctrl_c_and_policy_failures_land_all(tmp_path, failure):
    task = _task()
    calls = [0]

    def policy(obs):
        calls[0] += 1
        if calls[0] == 6:
            if failure == "ctrl-c":
                raise KeyboardInterrupt
            if failure == "raises":
                raise ValueError("bad weights")
            return torch.full((*obs.shape[:-1], 4), float("nan"))
        return hover(obs)
    spawn = task.drone_pos[0].numpy()
    sink = Sink()
    log = FlightLog(tmp_path / "f.jsonl", {"test": failure})
    res = Runner(_world(task), policy, ScriptedSource(lambda now: (spawn, np.full(4, now))), sink, VirtualClock(),
                 rate=50, duration=5.0, log=log).run()
    want = {"ctrl-c": "Ctrl-C", "raises": "policy raised: ValueError: bad weights",
            "nan": "policy raised: the policy returned non-finite actions"}[failure]
    assert res.safety.startswith(want)
    assert len(sink.sent) == 5 and res.cycles == 5  # the failing cycle sent nothing
    assert sink.landings == [([0, 1, 2, 3], res.safety)] and sink.waited
    flight = read_log(tmp_path / "f.jsonl")  # closed cleanly, all cycles there
    assert len(flight["cycles"]) == 5 and not flight["torn"]
    kinds = [e["kind"] for e in flight["events"]]
    assert "land_all" in kinds and kinds[-1] == "end"


def test_low_battery_lands_that_drone_only():
    task = _task()
    spawn = task.drone_pos[0].numpy()
    sink = Sink()
    clock = VirtualClock()

    def script(now):
        sink.vbat = [3.8, 3.1 if now >= 0.3 else 3.6, 3.25 if 0.5 <= now < 1.0 else 3.7, 3.8]
        return spawn, np.full(4, now)
    res = Runner(_world(task), hover, ScriptedSource(script), sink, clock, rate=50, duration=2.0,
                 battery=BatteryMonitor(3.3, hold=1.0)).run()
    assert res.safety is None and res.ended == "duration"
    # drone 1: low from 0.3 s, held 1 s -> lands at 1.3 s; drone 2 was low for 0.5 s only: keeps flying
    first = sink.landings[0]
    assert first == ([1], "low battery")
    t_land = next(now for now, active in sink.sent if not active[1])
    assert 1.3 <= t_land <= 1.3 + T
    assert all(active[[0, 2, 3]].all() for _, active in sink.sent)
    assert sink.landings[-1] == ([0, 1, 2, 3], "duration")  # the end lands everyone left


def test_watchdog_and_battery_units():
    w = Watchdog(0.1)
    assert w.violation(1.0, [0.95, 0.91, 0.99]) is None
    assert "drone 1: pose is 110 ms old" in w.violation(1.0, [0.95, 0.89, 0.99])
    assert "no pose yet" in w.violation(1.0, [0.95, -np.inf, 0.99])
    with pytest.raises(ValueError):
        Watchdog(0.0)
    b = BatteryMonitor(3.3, 1.0)
    assert b.low(0.0, [3.2]) == [] and b.low(0.99, [3.2]) == [] and b.low(1.0, [3.2]) == [0]
    assert b.low(1.1, [3.4]) == [] and b.low(1.5, [3.2]) == []  # a recovery restarts the hold
    assert b.low(2.0, None) == []


def test_torn_log_is_read_up_to_the_last_whole_line(tmp_path):
    log = FlightLog(tmp_path / "f.jsonl", {"x": 1})
    for k in range(3):
        log.cycle(k=k, pose={"pos": np.zeros((4, 3))})
    log.f.write('{"cycle": {"k": 3, "po')  # what a kill -9 in the middle of a write leaves
    log.f.flush()
    flight = read_log(tmp_path / "f.jsonl")
    assert [c["k"] for c in flight["cycles"]] == [0, 1, 2] and flight["torn"] and flight["meta"] == {"x": 1}
    (tmp_path / "bad.jsonl").write_text('{"something": "else"}\n')
    with pytest.raises(ValueError, match="not a dualcl flight log"):
        read_log(tmp_path / "bad.jsonl")
