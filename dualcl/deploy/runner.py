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

Safety (dualcl.deploy.safety): a stale pose, a geofence violation, the policy raising (or
returning non-finite actions) and Ctrl-C land every drone; a low battery lands that drone. The
loop ends at ``duration`` s (default one training episode, T x dt_train), at capture with
``stop_on_capture``, or when no drone is left flying; every drone still flying then lands.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from dualcl.deploy.estimate import AlphaBetaFilter, BodyRateFromPoses
from dualcl.deploy.safety import BatteryMonitor, Geofence, LandAll, Watchdog

#: The share of its ticks a real-time flight must run to count as a flight of the policy (below
#: it ``dualcl fly`` exits non-zero, "invalid"). Why 95 %: the policy was trained and evaluated
#: acting at every tick; an occasional missed tick (a scheduler hiccup, a GC pause: the 50 Hz test
#: schedule with 4 of 500 ticks missed keeps 99 %) holds the previous command 20 ms longer and
#: changes little, but a loop that misses more than one tick in twenty acts at a visibly lower
#: rate with longer, irregular latencies -- the flight then says nothing about the policy (a busy
#: machine once ran 5 control cycles and missed 1,470 ticks, 0.3 %, and the flight exited 0).
MIN_KEPT_TICKS = 0.95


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
                 velocity: str = "filter"):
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

    # ------------------------------------------------------------------ the flight
    def run(self) -> FlightResult:
        res = self.result
        self._sink_events = 0
        try:
            self.source.start()
            spawn = self.world.task.drone_pos[0].numpy().astype(np.float64)
            self._event("prepare", spawn=spawn)
            self.sink.prepare(spawn, self.source)
            self._flush_sink_events()
            self._event("start", rate_hz=self.rate, duration_s=self.duration)
            self._loop()
        except KeyboardInterrupt:
            res.ended = res.safety = "Ctrl-C"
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
        return res

    def _land_everyone(self, reason: str) -> None:
        if getattr(self, "_landed_all", False):
            return
        self._landed_all = True
        try:
            self.sink.land(range(len(self.active)), reason)
            self._event("land_all", reason=reason)
            self.sink.wait_landed()
        except KeyboardInterrupt:  # a second Ctrl-C while landing: the land commands are out already
            self._event("land_interrupted", reason=reason)
        finally:
            self._flush_sink_events()
            self.source.stop()
            self.sink.close()
            if self.log is not None:
                r = self.result
                self._event("end", ended=r.ended, safety=r.safety, realtime=r.realtime, ticks=r.ticks,
                            cycles=r.cycles, missed_ticks=r.overruns, kept=round(r.kept, 6), valid=r.valid)
                self.log.close()

    def _loop(self) -> None:
        res, world, clock = self.result, self.world, self.clock
        t0 = next_t = clock.now()
        last_stamp = None
        prev_pos, prev_now = None, None
        sees_before = world.world.evader_sees_drones == "before"
        while True:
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
            frame = self.source.read(now)
            bad = self.watchdog.violation(now, frame.stamp)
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
            bad = self.geofence.violation(pos)
            if bad:
                raise LandAll(bad)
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
