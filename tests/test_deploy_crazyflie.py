"""The crazyflie backend without hardware: a fake of the cflib objects the sink uses records every
call, so the tests check the sequence before streaming, setpoint units and signs, the thrust
map, the hover calibration; the real cflib / motioncapture import paths when installed."""
import math
import struct

import numpy as np
import pytest
import torch

from dualcl.deploy.crazyflie import (MIN_PROTOCOL, REQUIRED_PARAMS, THRUST_MAX, THRUST_MIN, CrazyflieSwarm,
                                     ThrustMap, to_cflib)
from dualcl.deploy.observe import FlightWorld, flight_config
from dualcl.deploy.runner import Runner, VirtualClock
from dualcl.deploy.sources import PoseFrame
from dualcl.env.profiles import WorldConfig
from dualcl.env.scenarios import get_scenario

HOVER_N = 0.028 * 9.81  # the paper body's weight: the thrust the policy asks for to hover


# ---------------------------------------------------------------------- the fake cflib
class Caller:
    def __init__(self):
        self.callbacks = []

    def add_callback(self, cb):
        self.callbacks.append(cb)

    def call(self, *args):
        for cb in list(self.callbacks):
            cb(*args)


class FakeLogConfig:
    def __init__(self, name, period_in_ms):
        self.name, self.period_in_ms, self.variables = name, period_in_ms, []
        self.data_received_cb, self.started = Caller(), False

    def add_variable(self, name, fetch_as=None):
        self.variables.append(name)

    def start(self):
        self.started = True

    def stop(self):
        self.started = False


class Recorder:
    """Each attribute call appends (drone, 'obj.method', args) to the shared list."""

    def __init__(self, calls, drone, obj):
        self._calls, self._drone, self._obj = calls, drone, obj

    def __getattr__(self, name):
        def record(*args, **kwargs):
            self._calls.append((self._drone, f"{self._obj}.{name}", args))
        return record


class FakeParam:
    def __init__(self, cf):
        self.cf, self.callbacks, self.values = cf, {}, {}

    def add_update_callback(self, group=None, name=None, cb=None):
        self.callbacks.setdefault(f"{group}.{name}", []).append(cb)

    def remove_update_callback(self, group, name=None, cb=None):
        self.callbacks[f"{group}.{name}"].remove(cb)

    def set_value(self, name, value):
        self.cf.calls.append((self.cf.i, "param.set_value", (name, value)))
        if name in self.cf.silent_params:
            return  # the firmware never echoes it
        self.values[name] = str(value)
        for cb in list(self.callbacks.get(name, [])):
            cb(name, str(value))


class FakeSupervisor:
    def __init__(self, cf):
        self.cf, self._armed = cf, False

    def send_arming_request(self, do_arm):
        self.cf.calls.append((self.cf.i, "supervisor.send_arming_request", (do_arm,)))
        self._armed = bool(do_arm) and self.cf.can_arm

    @property
    def is_armed(self):
        return self._armed


class FakeLog:
    def __init__(self, cf):
        self.cf, self.configs = cf, []

    def add_config(self, lc):
        self.configs.append(lc)


class FakePlatform:
    def __init__(self, cf):
        self.cf = cf

    def get_protocol_version(self):
        return self.cf.protocol


class FakeCrazyflie:
    def __init__(self, i, calls, protocol=12, silent_params=(), can_arm=True, hover_cmd=41000.0, vbat=3.9):
        self.i, self.calls, self.protocol = i, calls, protocol
        self.silent_params, self.can_arm = set(silent_params), can_arm
        self.hover_cmd, self.vbat = hover_cmd, vbat
        self.param, self.supervisor, self.log = FakeParam(self), FakeSupervisor(self), FakeLog(self)
        self.platform = FakePlatform(self)
        self.commander = Recorder(calls, i, "commander")
        self.high_level_commander = Recorder(calls, i, "hl")
        self.extpos = Recorder(calls, i, "extpos")
        self.ticks = 0

    def tick(self):
        """What the drone's logs deliver every 10 ms (gyro + thrust) and 100 ms (battery)."""
        self.ticks += 1
        for lc in self.log.configs:
            if not lc.started:
                continue
            if "pm.vbat" in lc.variables and self.ticks % 10 == 0:
                lc.data_received_cb.call(self.ticks, {"pm.vbat": self.vbat}, lc)
            if "gyro.x" in lc.variables:
                # +-300 around the hover command, plus one wild sample the median ignores
                thrust = 90000.0 if self.ticks % 50 == 7 else self.hover_cmd + 300 * math.sin(self.ticks)
                lc.data_received_cb.call(self.ticks, {"gyro.x": 1.0, "gyro.y": -2.0, "gyro.z": 0.5,
                                                      "controller.actuatorThrust": thrust}, lc)


class FakeApi:
    LogConfig = FakeLogConfig

    def __init__(self, calls, **kw):
        self.calls, self.kw, self.cfs, self.closed = calls, kw, [], False

    def connect(self, uri):
        i = len(self.cfs)
        per = {k: (v[i] if isinstance(v, list) else v) for k, v in self.kw.items()}
        cf = FakeCrazyflie(i, self.calls, **per)
        self.calls.append((i, "connect", (uri,)))
        self.cfs.append(cf)
        return cf

    def close(self):
        self.closed = True


class TickingClock(VirtualClock):
    """Virtual time that runs the fakes every 10 ms slept through."""

    def __init__(self):
        super().__init__()
        self.hooks, self._next = [], 0.0

    def sleep_until(self, t):
        while self._next <= t:
            self.t = max(self.t, self._next)
            for h in self.hooks:
                h()
            self._next += 0.01
        super().sleep_until(t)


class FakeMocap:
    """Poses of four drones where the test puts them; a frame per clock tick until stopped."""

    def __init__(self, clock, pos):
        self.clock, self.pos, self.listeners, self.running = clock, np.array(pos, float), [], True
        self.stamp = np.full(len(pos), -np.inf)
        clock.hooks.append(self.tick)

    def tick(self):
        if not self.running:
            return
        self.stamp[:] = self.clock.now()
        frame = self.read()
        for fn in self.listeners:
            fn(frame)

    def add_listener(self, fn):
        self.listeners.append(fn)

    def start(self):
        self.tick()

    def stop(self):
        self.running = False

    def read(self, now=None):
        n = len(self.pos)
        return PoseFrame(self.pos.copy(), np.tile([1.0, 0, 0, 0], (n, 1)), self.stamp.copy())


URIS = [f"radio://0/80/2M/E7E7E7E70{i}" for i in range(1, 5)]


def make_flight(policy=None, duration=0.2, **fake):
    calls = []
    clock = TickingClock()
    task = get_scenario("empty", 0.3, 1.0).sample(1, torch.Generator().manual_seed(0))
    api = FakeApi(calls, **fake)
    sink = CrazyflieSwarm(URIS, clock, HOVER_N, api=api, estimator_settle=0.5)
    clock.hooks.append(lambda: [cf.tick() for cf in api.cfs])
    spawn = task.drone_pos[0].numpy().astype(float)
    mocap = FakeMocap(clock, np.c_[spawn[:, :2], np.maximum(spawn[:, 2], 0.3)])
    world = FlightWorld(task, flight_config(WorldConfig("paper"), 0.016, 800), 0.02)
    runner = Runner(world, policy or fixed_policy, mocap, sink, clock, rate=50, duration=duration)
    return runner, sink, calls, api, mocap


ACTION = torch.tensor([0.1, -0.05, 0.2, -0.3])  # roll, pitch, yaw rate (x pi rad/s), thrust


def fixed_policy(obs):
    return ACTION.expand(*obs.shape[:-1], 4).clone()


def names(calls, drone=None):
    return [c[1] for c in calls if drone is None or c[0] == drone]


# ---------------------------------------------------------------------- the sequence
def test_nothing_streams_before_parameters_and_arming_are_confirmed():
    runner, sink, calls, api, _ = make_flight()
    res = runner.run()
    assert res.safety is None and res.ended == "duration" and res.cycles == 10
    for i in range(4):
        mine = [c for c in calls if c[0] == i]
        seq = [c[1] for c in mine]
        first_sp = seq.index("commander.send_setpoint")
        # every required parameter was written (and echoed) before anything else reached the drone
        sets = [c[2] for c in mine if c[1] == "param.set_value"]
        assert [s for s in sets if s[0] != "kalman.resetEstimation"] == [(n, v) for n, v in REQUIRED_PARAMS]
        last_required = max(k for k, c in enumerate(mine) if c[1] == "param.set_value"
                            and c[2][0].startswith(("flightmode", "stabilizer", "commander")))
        first_other = min(k for k, c in enumerate(mine) if c[1] not in ("connect", "param.set_value"))
        assert last_required < first_other
        arm = seq.index("supervisor.send_arming_request")
        assert mine[arm][2] == (True,) and arm < first_sp
        # extpose (estimator) from after the confirmation on, before arming
        assert seq.index("extpos.send_extpose") < arm
        # the thrust-lock release on the floor, priority handed back, then the high-level take-off
        assert mine[first_sp][2] == (0.0, 0.0, 0.0, 0)
        assert seq[first_sp + 1] == "commander.send_notify_setpoint_stop"
        takeoff, goto = seq.index("hl.takeoff"), seq.index("hl.go_to")
        assert first_sp < takeoff < goto
        stream = [k for k, s in enumerate(seq) if s == "commander.send_setpoint"][1:]
        assert len(stream) == 10 and stream[0] > goto
        # landing: hand back to the high-level commander, land, stop, disarm -- after the stream
        tail = [s for s in seq[stream[-1] + 1:] if s != "extpos.send_extpose"]
        assert tail == ["commander.send_notify_setpoint_stop", "hl.land", "hl.stop",
                        "supervisor.send_arming_request"]
        assert mine[-1][2] == (False,) or [c for c in mine if c[1] == "supervisor.send_arming_request"][-1][2] == (False,)
    assert api.closed
    # poses to the estimators at 50 Hz although the (fake) motion capture runs at 100 Hz
    t_end = runner.clock.now()
    first = [k for k, c in enumerate(calls) if c[1] == "extpos.send_extpose"][0]
    n = sum(1 for c in calls if c[0] == 0 and c[1] == "extpos.send_extpose")
    assert abs(n - t_end / 0.02) < 0.2 * t_end / 0.02 and first > 0


def test_a_parameter_without_echo_means_no_setpoint_and_no_take_off():
    runner, sink, calls, _, _ = make_flight(silent_params=[[], [], ["flightmode.stabModePitch"], []])
    with pytest.raises(RuntimeError, match="flightmode.stabModePitch"):
        runner.run()
    assert not any(n.startswith(("commander.", "hl.", "supervisor.")) for n in names(calls))
    assert runner.result.safety.startswith("error")


def test_no_setpoint_when_arming_fails():
    runner, sink, calls, _, _ = make_flight(can_arm=[True, True, True, False])
    with pytest.raises(RuntimeError, match="not armed"):
        runner.run()
    assert "commander.send_setpoint" not in names(calls)
    assert "hl.takeoff" not in names(calls)


def test_old_firmware_is_refused():
    runner, _, calls, _, _ = make_flight(protocol=MIN_PROTOCOL - 1)
    with pytest.raises(RuntimeError, match="protocol"):
        runner.run()
    assert names(calls) == ["connect"]


def test_sink_refuses_to_stream_when_not_ready():
    sink = CrazyflieSwarm(URIS, VirtualClock(), HOVER_N, api=FakeApi([]))
    with pytest.raises(RuntimeError, match="refusing"):
        sink.send(np.zeros((4, 4)), np.ones(4, bool), 0.0)


# ---------------------------------------------------------------------- units, signs, thrust
def test_streamed_setpoints_are_body_rates_in_deg_s_with_cflibs_pitch():
    runner, sink, calls, _, _ = make_flight()
    runner.run()
    sent = [c[2] for c in calls if c[0] == 1 and c[1] == "commander.send_setpoint"][1:]
    roll, pitch, yaw, thrust = sent[0]
    # paper world: a clipped to [-1, 1], rates a * pi rad/s -> 18, -9, 36 deg/s
    assert roll == pytest.approx(0.1 * 180) and pitch == pytest.approx(-0.05 * 180) and yaw == pytest.approx(0.2 * 180)
    want_n = (ACTION[3].item() + 1) / 2 * 4 * 2.88e-8 * 2315 ** 2
    assert thrust == int(sink.maps[1].to_command(want_n))
    assert sink.maps[1].to_thrust(thrust) == pytest.approx(want_n, abs=2e-4)


def test_cflib_packing_and_the_firmware_rate_loop_give_the_body_rates():
    """With the real cflib Commander: the packet carries (roll, -pitch, yawrate, thrust); the
    firmware's rate mode tracks gyro.x = roll, -gyro.y = packet pitch, gyro.z = yaw rate, so the
    drone turns at exactly the policy's body rates (the frame is the simulator's: x front, z up)."""
    commander = pytest.importorskip("cflib.crazyflie.commander", reason="cflib is not installed (the fly extra)")

    class Link:
        packets = []

        def send_packet(self, pk):
            self.packets.append(bytes(pk.data))
    link = Link()
    w = (0.7, -0.4, 1.3)  # rad/s
    cmd = to_cflib((*w, HOVER_N), ThrustMap(41000, HOVER_N))
    commander.Commander(link).send_setpoint(*cmd)
    roll, pitch, yaw, thrust = struct.unpack("<fffH", link.packets[0])
    gyro = (math.radians(roll), -math.radians(pitch), math.radians(yaw))  # what the rate loop makes the body do
    assert gyro == pytest.approx(w, rel=1e-6)
    assert thrust == 41000


def test_thrust_map_round_trip_and_hover():
    m = ThrustMap(41234, HOVER_N)
    cmds = np.arange(THRUST_MIN, THRUST_MAX + 1)
    assert np.array_equal(m.to_command(m.to_thrust(cmds)), cmds)  # every command round-trips
    assert int(m.to_command(HOVER_N)) == 41234 and m.to_thrust(41234) == pytest.approx(HOVER_N, rel=1e-12)
    thrusts = m.to_thrust(cmds)
    assert np.all(np.diff(thrusts) > 0)
    # thrust -> command -> thrust: within half a command step of the local slope
    t = np.linspace(thrusts[0], thrusts[-1], 5000)
    slope = np.gradient(thrusts, cmds).max()
    assert np.abs(m.to_thrust(m.to_command(t)) - t).max() <= 0.5 * slope + 1e-12
    assert int(m.to_command(0.0)) == THRUST_MIN and int(m.to_command(10.0)) == THRUST_MAX
    # twice the hover thrust: Foerster's quadratic, not a linear map
    assert 1.3 * 41234 < m.to_command(2 * HOVER_N) < 1.5 * 41234
    with pytest.raises(ValueError):
        ThrustMap(9000, HOVER_N)


def test_hover_calibration_is_the_median_thrust_in_hover():
    runner, sink, calls, _, _ = make_flight(hover_cmd=[38000.0, 41000.0, 44000.0, 47000.0])
    runner.run()
    for i, want in enumerate([38000.0, 41000.0, 44000.0, 47000.0]):
        assert abs(sink.maps[i].hover_cmd - want) < 300  # the 90000 outliers are ignored


def test_implausible_calibration_is_refused():
    runner, _, calls, _, _ = make_flight(hover_cmd=[41000.0, 41000.0, 62000.0, 41000.0])
    with pytest.raises(RuntimeError, match="implausible"):
        runner.run()
    assert sum(1 for n in names(calls) if n == "commander.send_setpoint") == 4  # only the lock releases
    assert "hl.land" in names(calls)  # the drones in the air were landed


# ---------------------------------------------------------------------- the real libraries
def test_real_import_paths_resolve():
    try:
        from cflib.crazyflie import Crazyflie
        from cflib.crazyflie.log import LogConfig
        from cflib.crazyflie.syncCrazyflie import SyncCrazyflie
    except ImportError as e:
        pytest.skip(f"cflib is not installed (pip install -e '.[fly]'): {e}")
    cf = Crazyflie()
    for obj, attrs in ((cf.commander, ("send_setpoint", "send_notify_setpoint_stop")),
                       (cf.high_level_commander, ("takeoff", "land", "go_to", "stop")),
                       (cf.extpos, ("send_extpose",)), (cf.supervisor, ("send_arming_request",)),
                       (cf.param, ("set_value", "add_update_callback", "remove_update_callback")),
                       (cf.log, ("add_config",)), (cf.platform, ("get_protocol_version",))):
        for a in attrs:
            assert callable(getattr(obj, a)), a
    assert isinstance(type(cf.supervisor).is_armed, property)
    lc = LogConfig(name="x", period_in_ms=10)
    lc.add_variable("pm.vbat", "float")
    assert hasattr(lc.data_received_cb, "add_callback") and callable(SyncCrazyflie.wait_for_params)
    try:
        import motioncapture
    except ImportError as e:
        pytest.skip(f"motioncapture is not installed (pip install -e '.[fly]'): {e}")
    assert callable(motioncapture.connect)
    for a in ("rigidBodies", "waitForNextFrame"):
        assert hasattr(motioncapture.MotionCapture, a)
    for a in ("position", "rotation"):
        assert hasattr(motioncapture.RigidBody, a)
    for a in "wxyz":
        assert hasattr(motioncapture.Quaternion, a)


def test_fly_command_builds_the_crazyflie_flight_without_connecting(tmp_path):
    import argparse

    from dualcl.deploy import commands
    from dualcl.deploy.sources import MocapSource
    shipped = "docs/results/mappo-runs/fast-paper-bf16-s0"
    p = argparse.ArgumentParser(prog="dualcl")
    commands.register(p.add_subparsers(dest="command", required=True))
    base = ["fly", "--backend", "crazyflie", "--policy", shipped, "--uris", *URIS, "--mocap-host", "10.0.0.1",
            "--log", str(tmp_path / "f.jsonl")]
    run, log = commands.build_flight(p.parse_args(base + ["--mocap", "vicon", "--bodies", "a", "b", "c", "d"]))
    log.close()
    assert isinstance(run.source, MocapSource) and run.source.bodies == ["a", "b", "c", "d"]
    assert isinstance(run.sink, CrazyflieSwarm) and run.sink.uris == URIS and run.sink.api is None  # not connected
    assert run.sink.hover_thrust == pytest.approx(HOVER_N)  # the paper body the policy was trained on
    with pytest.raises(ValueError, match="unknown motion-capture type"):
        commands.build_flight(p.parse_args(base + ["--mocap", "kinect"]))
    with pytest.raises(ValueError, match="--uris: 3 given"):
        commands.build_flight(p.parse_args(base[:6] + URIS[:3] + base[10:] + ["--mocap", "vicon"]))
