"""The fixed-rate flight loop: one loop, swappable parts.

Each cycle (50 Hz by default): read the newest poses from the **state source** -> watchdog ->
estimate velocities (alpha-beta filter) and body rates (gyro, else from poses) -> geofence and
battery checks -> step the virtual evader for the elapsed wall-clock time -> build the
observation with the environment's own feature function (:class:`~dualcl.deploy.observe.FlightWorld`)
-> **policy** -> setpoints (the simulator's action mapping) -> **command sink** -> advance the
rotor-lag model with the action sent -> log the cycle.

Timing: cycle k starts at t0 + k T on an absolute schedule (no drift); a cycle that overruns its
slot makes the next one start at the next free tick (missed ticks are counted, never made up in
a burst). The clock is injectable: :class:`RealClock` (perf_counter + sleep) or
:class:`VirtualClock` (tests, and fast simulated flights: time advances only when slept).

Validity: a real-time flight (a clock with ``realtime = True``: the wall clock) that ran fewer
than :data:`MIN_KEPT_TICKS` of its ticks is invalid (:attr:`FlightResult.valid`; the log's ``end``
event records it): the policy then acted at a fraction of its rate, which is not the policy that
was trained and evaluated. A virtual-time flight computes every tick, so it is always valid.

With ``kept_window`` (``dualcl fly`` sets :data:`KEPT_WINDOW_S`) a real-time loop that kept fewer
than :data:`MIN_KEPT_TICKS` of the ticks of the last ``kept_window`` s lands every drone at once
(a safety landing) instead of flying on at a fraction of its rate.

Safety (dualcl.deploy.safety): a stale or NaN-stamped pose, a geofence violation, a lost radio
link or stale gyro (the sink's ``check``), a non-finite observation, the policy raising (or
returning non-finite actions) and SIGINT (Ctrl-C), SIGTERM, SIGHUP or SIGQUIT land every drone,
with an ``end`` event in the log; a low battery lands that drone. The emergency stop (the sink's
``emergency_stop``: motors off at once) goes to a drone more than the kill margin past the fence
or tumbling (tilted beyond the tumble angle; the others land), to every drone on a second signal
(from a thread, so a blocked main thread cannot hold it up), and to a drone whose landing failed
(the sink's ``wait_landed`` returns False). The loop ends at ``duration`` s (default one training
episode, T x dt_train), at capture with ``stop_on_capture``, or when no drone is left flying;
every drone still flying then lands.
"""
from __future__ import annotations

import bisect
import math
import signal
import threading
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from dualcl.deploy.estimate import AlphaBetaFilter, BodyRateFromPoses
from dualcl.deploy.safety import BatteryMonitor, EmergencyStop, Geofence, LandAll, TumbleGuard, Watchdog

#: The share of its ticks a real-time flight must run to count as a flight of the policy (below
#: it ``dualcl fly`` exits non-zero, "invalid"). Why 95 %: the policy was trained and evaluated
#: acting at every tick; an occasional missed tick (a scheduler hiccup, a GC pause: the 50 Hz test
#: schedule with 4 of 500 ticks missed keeps 99 %) holds the previous command 20 ms longer and
#: changes little, but a loop that misses more than one tick in twenty acts at a visibly lower
#: rate with longer, irregular latencies -- the flight then says nothing about the policy, and must
#: not exit 0 as if it did.
MIN_KEPT_TICKS = 0.95
#: The window [s] over which ``dualcl fly`` also asks a real-time loop for MIN_KEPT_TICKS of its
#: ticks while it flies (at 50 Hz: at most 5 of the last 100 ticks missed): a loop that falls
#: below lands at once (a 120 ms stall misses 6 ticks and lands the flight; 100 ms does not).
KEPT_WINDOW_S = 2.0
#: The signals that land a flight (those this platform has); a second one stops the motors.
FLIGHT_SIGNALS = tuple(getattr(signal, n) for n in ("SIGINT", "SIGTERM", "SIGHUP", "SIGQUIT") if hasattr(signal, n))


class FlightSignal(BaseException):
    """A landing signal seen by the loop (a BaseException, like KeyboardInterrupt: no ``except
    Exception`` in the policy or the backends swallows it)."""

    def __init__(self, name: str):
        super().__init__(name)
        self.name = name

    def reason(self) -> str:
        return "Ctrl-C (SIGINT)" if self.name == "SIGINT" else f"signal {self.name}"


class RealClock:
    realtime = True  # the wall clock: ticks can be missed, a flight that misses many is invalid

    def now(self) -> float:
        return time.perf_counter()

    def sleep_until(self, t: float) -> None:
        d = t - time.perf_counter()
        if d > 0:
            time.sleep(d)


class VirtualClock:
    """Time moves only when slept or :meth:`advance`d (tests model compute time with it)."""

    def __init__(self, start: float = 0.0, overshoot=None, realtime: bool = False):
        self.t = float(start)
        self.overshoot = overshoot  # callable () -> s added to every sleep (a loaded OS), or None
        # True: stands for the wall clock (tests of the real-time validity check, deterministic)
        self.realtime = realtime

    def now(self) -> float:
        return self.t

    def advance(self, dt: float) -> None:
        self.t += dt

    def sleep_until(self, t: float) -> None:
        if t > self.t:
            self.t = t + (self.overshoot() if self.overshoot else 0.0)


class PolicyError(RuntimeError):
    pass


@dataclass
class FlightResult:
    cycles: int = 0
    captured: bool = False
    capture_time: float | None = None
    capture_cycle: int | None = None
    min_distance: float = math.inf
    ended: str = ""  # why the loop stopped
    safety: str | None = None  # the safety landing's reason, None for a normal end
    overruns: int = 0
    cycle_starts: list = field(default_factory=list)  # clock time each cycle started
    cycle_ticks: list = field(default_factory=list)  # the tick it was scheduled for (t0 + k T)
    first_setpoints: list = field(default_factory=list)
    realtime: bool = False  # flown on the wall clock (only then can ticks be missed)
    emergency: list = field(default_factory=list)  # (drones, reason) of every emergency stop sent
    signals: list = field(default_factory=list)  # names of the signals received, in order

    @property
    def ok(self) -> bool:
        return self.safety is None

    @property
    def ticks(self) -> int:
        """The ticks of the flight so far: each ran a control cycle or was missed."""
        return self.cycles + self.overruns

    @property
    def kept(self) -> float:
        """The share of the ticks that ran a control cycle (1.0 before the first tick)."""
        return self.cycles / self.ticks if self.ticks else 1.0

    @property
    def valid(self) -> bool:
        """False for a real-time flight that kept fewer than MIN_KEPT_TICKS of its ticks."""
        return not self.realtime or self.kept >= MIN_KEPT_TICKS

    def invalid_reason(self) -> str | None:
        """The line that says why the flight is invalid, None for a valid one."""
        if self.valid:
            return None
        pct = math.floor(1000 * self.kept) / 10  # rounded down: an invalid flight never reads 95.0 %
        return (f"invalid: the loop kept {pct:.1f} % of its ticks ({self.cycles} of {self.ticks} control cycles "
                f"ran; the rest were missed), below the {100 * MIN_KEPT_TICKS:.0f} % a real-time flight needs: the "
                "policy did not act at its rate (a loaded machine? free the cores, lower --rate, or fly the sim "
                "backend with --virtual-time)")


class Runner:
    def __init__(self, world, policy, source, sink, clock, rate: float = 50.0, duration: float | None = None,
                 log=None, geofence: Geofence | None = None, watchdog: Watchdog | None = None,
                 battery: BatteryMonitor | None = None, alpha: float = 0.7, rates: str = "gyro",
                 rate_smoothing: float = 0.5, stop_on_capture: bool = False, keep_setpoints: int = 5,
                 velocity: str = "filter", tumble: TumbleGuard | None = None, kept_window: float | None = None,
                 signals: bool = True):
        if not (math.isfinite(rate) and rate > 0):
            raise ValueError(f"--rate {rate}: must be a positive number of Hz")
        if velocity not in ("filter", "source"):  # "source": the simulator's true velocity (tests)
            raise ValueError(f"velocity must be 'filter' or 'source', got {velocity!r}")
        self.velocity_from = velocity
        if rates not in ("gyro", "poses"):
            raise ValueError(f"rates must be 'gyro' or 'poses', got {rates!r}")
        self.world, self.policy, self.source, self.sink, self.clock = world, policy, source, sink, clock
        self.rate, self.period = float(rate), 1.0 / float(rate)
        self.duration = duration if duration is not None else world.config.episode_length * world.config.dt
        if not self.duration > 0:
            raise ValueError(f"--duration {self.duration}: must be > 0 s")
        self.log = log
        arena = world.arena
        self.geofence = geofence or Geofence(arena.radius, arena.height)
        self.watchdog = watchdog or Watchdog()
        self.battery = battery or BatteryMonitor()
        self.tumble = tumble or TumbleGuard()
        if kept_window is not None:
            from dualcl.deploy.safety import check_bound
            kept_window = check_bound("kept_window", kept_window, "kept-ticks window")
        self.kept_window = kept_window
        self.handle_signals = signals
        self._signals: list[str] = []
        self._kill_thread: threading.Thread | None = None
        self._kill_reason: str | None = None
        self._phase = "flight"  # "flight" -> "landing" -> "closing"
        self._tick_k: list[int] = []  # the tick index of each cycle (the kept-window check)
        self.velocity = AlphaBetaFilter(alpha)
        self.body_rates = BodyRateFromPoses(rate_smoothing)
        self.rates = rates
        self.stop_on_capture, self.keep_setpoints = stop_on_capture, keep_setpoints
        self.active = np.ones(world.task.num_drones, bool)
        self.result = FlightResult(realtime=bool(getattr(clock, "realtime", False)))
        # the ticks of a flight that runs its whole duration: t0 + k T < t0 + duration
        self.duration_ticks = math.ceil((self.duration - 1e-9) / self.period)

    # ------------------------------------------------------------------ logging
    def _event(self, kind: str, **fields) -> None:
        if self.log is not None:
            self.log.event(kind, self.clock.now(), **fields)

    def _flush_sink_events(self) -> None:
        for t, text in getattr(self.sink, "events", [])[self._sink_events:]:
            if self.log is not None:
                self.log.event("backend", t, text=text)
        self._sink_events = len(getattr(self.sink, "events", []))

    # ------------------------------------------------------------------ signals, emergency stop
    def _on_signal(self, signum, frame) -> None:
        """The handler of FLIGHT_SIGNALS. It only records (the loop and the sink's waits raise
        FlightSignal at their next check, within 20 ms: never from inside a radio send, whose lock
        an exception could leave held); a second signal starts the emergency stop of every drone
        on a thread of its own, so it goes out even when the main thread is blocked."""
        try:
            name = signal.Signals(signum).name
        except ValueError:
            name = f"signal {signum}"
        self._signals.append(name)
        if len(self._signals) >= 2 and self._kill_thread is None:
            self._kill_reason = f"second signal ({name}, after {self._signals[0]})"
            self._kill_thread = threading.Thread(target=self._stop_motors, args=(self._kill_reason,),
                                                 name="emergency-stop", daemon=True)
            self._kill_thread.start()

    def _check_signals(self) -> None:
        """Raise FlightSignal for a signal received while flying (also the sink's abort check
        while it takes off); during the landing a first signal only lets the landing go on."""
        if self._signals and self._phase == "flight":
            raise FlightSignal(self._signals[0])

    def _stop_motors(self, reason: str, drones=None) -> None:
        """The emergency stop of ``drones`` (default all): the sink's ``emergency_stop``; no log
        write here (it may run on the signal's thread), the main thread logs result.emergency."""
        drones = list(range(len(self.active))) if drones is None else [int(i) for i in drones]
        self.active[drones] = False
        self.result.emergency.append((drones, reason))
        stop = getattr(self.sink, "emergency_stop", None)
        if stop is not None:
            stop(drones, reason)

    def _install_signals(self) -> dict:
        if not self.handle_signals or threading.current_thread() is not threading.main_thread():
            return {}
        old = {}
        for sig in FLIGHT_SIGNALS:
            try:
                old[sig] = signal.signal(sig, self._on_signal)
            except (ValueError, OSError):  # not settable here
                pass
        return old

    # ------------------------------------------------------------------ the flight
    def run(self) -> FlightResult:
        res = self.result
        self._sink_events = 0
        old_handlers = self._install_signals()
        if hasattr(self.sink, "abort_check"):
            self.sink.abort_check = self._check_signals
        try:
            try:
                self.source.start()
                spawn = self.world.task.drone_pos[0].numpy().astype(np.float64)
                self._event("prepare", spawn=spawn)
                self.sink.prepare(spawn, self.source)
                self._flush_sink_events()
                self._check_signals()
                self._event("start", rate_hz=self.rate, duration_s=self.duration)
                self._loop()
            except FlightSignal as e:
                res.ended = res.safety = e.reason()
            except KeyboardInterrupt:  # no handler installed (not the main thread, or signals=False)
                res.ended = res.safety = "Ctrl-C"
            except EmergencyStop as e:
                res.ended = res.safety = str(e)
                self._stop_motors(str(e), e.drones)
            except LandAll as e:
                res.ended = res.safety = str(e)
            except PolicyError as e:
                res.ended = res.safety = f"policy raised: {e}"
            except Exception as e:  # noqa: BLE001 -- anything else also lands every drone, then re-raises
                res.ended = res.safety = f"error: {type(e).__name__}: {e}"
                self._land_everyone(res.ended)
                raise
            finally:
                self._land_everyone(res.ended or "end of flight")
        finally:
            for sig, handler in old_handlers.items():
                signal.signal(sig, handler)
        return res

    def _land_everyone(self, reason: str) -> None:
        if getattr(self, "_landed_all", False):
            return
        self._landed_all = True
        self._phase = "landing"
        n = len(self.active)
        try:
            self.sink.land(range(n), reason)
            self._event("land_all", reason=reason)
            if self.sink.wait_landed() is False:  # still in the air when it should be down: motors off
                failed = getattr(self.sink, "failed_landings", None) or list(range(n))
                self._stop_motors("landing failed", failed)
                if self.result.safety is None:
                    self.result.safety = f"landing failed: drone(s) {', '.join(map(str, failed))}: emergency stop"
        except KeyboardInterrupt:  # a second Ctrl-C while landing (no handler installed): motors off
            self._event("land_interrupted", reason=reason)
            self._stop_motors("Ctrl-C while landing")
        except Exception as e:  # noqa: BLE001 -- a landing that raises: motors off, then say why
            self._stop_motors(f"landing raised {type(e).__name__}: {e}")
            if self.result.safety is None:
                self.result.safety = f"landing failed: {type(e).__name__}: {e}: emergency stop"
        finally:
            self._phase = "closing"
            if self._kill_thread is not None:
                self._kill_thread.join(5.0)
            r = self.result
            r.signals = list(self._signals)
            for drones, why in list(r.emergency):
                self._event("emergency_stop", drones=drones, reason=why)
            if len(self._signals) > 1 or (self._signals and not (r.safety or "").startswith(("Ctrl-C", "signal"))):
                self._event("signals", names=list(self._signals))
            self._flush_sink_events()
            try:
                self.source.stop()
                self.sink.close()
            finally:
                self._flush_sink_events()
                if self.log is not None:
                    self._event("end", ended=r.ended, safety=r.safety, realtime=r.realtime, ticks=r.ticks,
                                cycles=r.cycles, missed_ticks=r.overruns, kept=round(r.kept, 6), valid=r.valid,
                                signals=r.signals, emergency_stops=[d for d, _ in r.emergency])
                    self.log.close()

    def _loop(self) -> None:
        res, world, clock = self.result, self.world, self.clock
        t0 = next_t = clock.now()
        last_stamp = None
        prev_pos, prev_now = None, None
        sees_before = world.world.evader_sees_drones == "before"
        check_link = getattr(self.sink, "check", None)
        while True:
            self._check_signals()
            now = clock.now()
            elapsed = now - t0
            if elapsed >= self.duration - 1e-9:
                res.ended = "duration"
                # every tick of the flight ran or was missed: this also counts the ticks an
                # oversleep after the last cycle skipped, and not those past the end
                res.overruns = self.duration_ticks - res.cycles
                return
            res.cycle_starts.append(now)
            res.cycle_ticks.append(next_t)
            self._check_kept(round((next_t - t0) / self.period))
            frame = self.source.read(now)
            bad = self.watchdog.violation(now, frame.stamp)
            if bad:
                raise LandAll(bad)
            bad = check_link(now) if check_link is not None else None
            if bad:
                raise LandAll(bad)
            dt = np.zeros(len(frame.stamp)) if last_stamp is None else frame.stamp - last_stamp
            last_stamp = frame.stamp.copy()
            pos, quat = frame.pos, frame.quat
            _, vel = self.velocity.update(pos, dt)
            if self.velocity_from == "source":
                vel = frame.vel
            rates_pose = self.body_rates.update(quat, dt)
            gyro = frame.gyro
            if gyro is None and self.rates == "gyro" and hasattr(self.sink, "gyro"):
                gyro = self.sink.gyro()
            ang_vel = gyro if (self.rates == "gyro" and gyro is not None) else rates_pose
            gross = self.geofence.gross(pos)
            if gross:
                raise EmergencyStop(*gross)
            bad = self.geofence.violation(pos)
            if bad:
                raise LandAll(bad)
            tumbled = self.tumble.violation(quat)
            if tumbled:
                raise EmergencyStop(*tumbled)
            for i in self.battery.low(now, self.sink.battery()):
                if self.active[i]:
                    self.active[i] = False
                    self.sink.land([i], "low battery")
                    self._event("land", drone=i, reason=f"low battery ({self.sink.battery()[i]:.2f} V)")
            if not self.active.any():
                res.ended = "no drone left flying"
                return
            if prev_now is not None:
                world.step_evader(prev_pos if sees_before else pos, now - prev_now)
            prev_pos, prev_now = pos.copy(), now
            throttle = world.throttle.copy()
            obs = world.observe(pos, quat, vel, ang_vel, elapsed)
            bad = _non_finite(obs)
            if bad:
                raise LandAll(bad)
            try:
                action = self.policy(obs)
            except Exception as e:  # noqa: BLE001 -- the policy's failure lands everyone
                raise PolicyError(f"{type(e).__name__}: {e}") from e
            if tuple(action.shape) != tuple(obs.shape[:-1]) + (4,) or not bool(action.isfinite().all()):
                raise PolicyError(f"the policy returned {'non-finite' if action.numel() else 'no'} actions "
                                  f"of shape {tuple(action.shape)}")
            setpoints = world.command(action)
            command = self.sink.send(setpoints, self.active, now)
            world.advance_rotors(pos, quat, vel, ang_vel, action)
            dist = world.capture_distance(pos)
            res.min_distance = min(res.min_distance, dist)
            # judged from the first commanded cycle on, as the env judges capture after each step
            caught = res.cycles > 0 and dist < float(world.task.catch_radius[0])
            if caught and not res.captured:
                res.captured, res.capture_time, res.capture_cycle = True, elapsed, res.cycles
                self._event("capture", cycle=res.cycles, t_flight=elapsed, distance=dist)
            if len(res.first_setpoints) < self.keep_setpoints:
                res.first_setpoints.append(command if command is not None else setpoints.tolist())
            if self.log is not None:
                self.log.cycle(k=res.cycles, t=elapsed, pose={"pos": pos, "quat": quat, "stamp": frame.stamp - t0},
                               est={"vel": vel, "ang_vel": ang_vel, "throttle": throttle},
                               evader={"pos": world.evader_pos, "vel": world.evader_velocity},
                               obs=obs[0].numpy(), action=action[0].numpy(), setpoint=setpoints,
                               command=command, active=self.active, min_distance=dist, captured=caught)
            res.cycles += 1
            if caught and self.stop_on_capture:
                res.ended = "captured"
                return
            next_t += self.period
            late = clock.now() - next_t
            if late > 0:  # overran: start at the next free tick
                skipped = math.floor(late / self.period) + 1
                res.overruns += skipped
                next_t += skipped * self.period
            clock.sleep_until(next_t)

    def _check_kept(self, k: int) -> None:
        """With ``kept_window`` on the wall clock: LandAll when the cycles that ran on the ticks of
        the last ``kept_window`` s (the current one included) are fewer than MIN_KEPT_TICKS of them."""
        self._tick_k.append(k)
        if self.kept_window is None or not self.result.realtime:
            return
        n = round(self.kept_window / self.period)
        if k < n:  # the window is not full yet
            return
        ran = len(self._tick_k) - bisect.bisect_right(self._tick_k, k - n)
        if ran < MIN_KEPT_TICKS * n:
            pct = math.floor(1000 * ran / n) / 10
            raise LandAll(f"the loop kept {pct:.1f} % of its ticks over the last {self.kept_window:g} s "
                          f"({ran} of {n}), below the {100 * MIN_KEPT_TICKS:.0f} % a real-time flight needs: the policy is not acting "
                          "at its rate (a loaded machine?)")


def _non_finite(obs) -> str | None:
    """The line naming the first drone and observation features that are not finite, None if all are."""
    bad = ~torch.isfinite(obs)
    if not bool(bad.any()):
        return None
    from dualcl.env.pursuit import OBS_LAYOUT
    b = bad.reshape(-1, obs.shape[-1])
    i = int(torch.nonzero(b.any(-1))[0, 0])
    names = [k for k, s in OBS_LAYOUT.items() if bool(b[i, s].any())] or ["?"]
    return f"observation: drone {i}: {', '.join(names)} not finite (a NaN or inf estimate or pose): every drone lands"
