"""Intrinsic Parameter Curriculum Proposer: a fixed schedule L of (catch radius d_c, evader speed v_e).

The learner trains at L[phase]; after an evaluation on the phase's own distribution
(Q_valid at L[phase]) it moves to L[phase + 1] when the capture rate reaches the threshold.

Paper (Alg. 1, Eq. 4), ``schedule="paper"``:
  start (R_a = 0.9, 0.0), targets (0.12, 2.4), each interval cut into 10 equal parts (11 values,
  steps 0.078 m and 0.24 m/s); v_e is walked first (at d_c = 0.9), then d_c (at v_e = 2.4):
  |L| = 21. Advance when rate >= 0.98.

Release (``jiayu-ch15/DualCL`` hideandseek_circle_cl.py), ``schedule="release"``, every difference:
  * start (0.5, 1.3) instead of (0.9, 0.0);
  * ``np.linspace(start, end, 10)``: 10 values per parameter, steps 0.04222 m and 0.12222 m/s;
  * d_c is walked first (at v_e = 1.3), then v_e (at d_c = 0.12);
  * |L| = 20 and entries 9 and 10 are the same (0.12, 1.3) (the release appends the last radius
    once more before walking the speed);
  * advance when rate > 0.98 (strict);
  * the external archive is kept on an advance (the paper empties it): see
    :meth:`dualcl.curriculum.external.ExternalGenerator.on_phase_advance`;
  * at its last commit the release never advances at all (nothing sets the rate it checks); this
    class implements the advance the code was written for.

Deliberate deviation from Alg. 1: the algorithm exits when it reaches |L| - 1, so the target phase
is never trained. Here the phase stops at the last row and training goes on there.

Rates within RATE_TOLERANCE of the threshold count as equal to it: a capture rate of 980/1000
averaged in float32 reads 0.98000002, which must not pass a strict "> 0.98".
"""
from __future__ import annotations

from dualcl.env.scenarios import TrainingTaskSampler
from dualcl.sim.geometry import ARENA_RADIUS

SCHEDULES = ("paper", "release")
CAPTURE_THRESHOLD = 0.98  # sigma, paper Eq. 4 and the release's capture_threshold
TARGET_CATCH_RADIUS, TARGET_EVADER_SPEED = 0.12, 2.4  # the evaluation task (Table I)
PAPER_START = (ARENA_RADIUS, 0.0)  # (R_a, 0)
PAPER_STEPS = 10  # equal parts per interval: 11 values per parameter
RELEASE_START = (0.5, 1.3)
RELEASE_VALUES = 10  # np.linspace(start, end, 10)
RATE_TOLERANCE = 1e-6  # far below the 1/1000 resolution of a 1000-episode evaluation


def _lerp(start: float, end: float, k: int, n: int) -> float:
    """k-th of n equal steps from start to end, exact at both ends."""
    return (1 - k / n) * start + (k / n) * end


def paper_schedule() -> list[tuple[float, float]]:
    """(0.9, 0.24 k) for k = 0..10, then (0.9 - 0.078 k, 2.4) for k = 1..10: 21 rows."""
    (d0, v0), (d1, v1), n = PAPER_START, (TARGET_CATCH_RADIUS, TARGET_EVADER_SPEED), PAPER_STEPS
    return ([(d0, _lerp(v0, v1, k, n)) for k in range(n + 1)]
            + [(_lerp(d0, d1, k, n), v1) for k in range(1, n + 1)])


def release_schedule() -> list[tuple[float, float]]:
    """i = 0..9: (linspace(0.5, 0.12)[i], 1.3); i = 10: (0.12, 1.3) again; i = 11..19:
    (0.12, linspace(1.3, 2.4)[i - 10]): 20 rows."""
    (d0, v0), (d1, v1), n = RELEASE_START, (TARGET_CATCH_RADIUS, TARGET_EVADER_SPEED), RELEASE_VALUES
    radii = [_lerp(d0, d1, k, n - 1) for k in range(n)]
    speeds = [_lerp(v0, v1, k, n - 1) for k in range(n)]
    return [(d, v0) for d in radii] + [(d1, v) for v in speeds]


def custom_schedule(rows) -> list[tuple[float, float]]:
    """A schedule given as rows [[d_c, v_e], ...] (e.g. finer radius steps than the paper's);
    ValueError naming a bad row (d_c > 0 and v_e >= 0, both finite)."""
    import math
    out = []
    if not isinstance(rows, (list, tuple)) or not rows:
        raise ValueError(f"curriculum rows must be a non-empty list of [d_c, v_e] pairs, got {rows!r}")
    for i, row in enumerate(rows):
        ok = isinstance(row, (list, tuple)) and len(row) == 2 and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in row)
        if not ok or not row[0] > 0 or row[1] < 0:
            raise ValueError(f"curriculum rows[{i}] = {row!r}: expected [d_c > 0, v_e >= 0]")
        out.append((float(row[0]), float(row[1])))
    return out


class IntrinsicCurriculum:
    """The phase index into a schedule L of (d_c, v_e), advanced by evaluation capture rates.
    ``schedule``: "paper", "release", or a list of [d_c, v_e] rows (advanced as the paper's: >=)."""

    def __init__(self, schedule="paper", threshold: float = CAPTURE_THRESHOLD, start_phase: int = 0):
        if isinstance(schedule, (list, tuple)):
            self.mode, self.schedule = "custom", custom_schedule(schedule)
        elif schedule not in SCHEDULES:
            raise ValueError(f"schedule must be one of {SCHEDULES} or a list of [d_c, v_e] rows, got {schedule!r}")
        else:
            self.mode = schedule
            self.schedule = paper_schedule() if schedule == "paper" else release_schedule()
        self.threshold = float(threshold)
        if not 0 <= start_phase < len(self.schedule):
            raise ValueError(f"start_phase must be in [0, {len(self.schedule) - 1}], got {start_phase}")
        self.phase = start_phase

    @property
    def num_phases(self) -> int:
        return len(self.schedule)

    @property
    def at_last_phase(self) -> bool:
        return self.phase == self.num_phases - 1

    def params(self) -> tuple[float, float]:
        """(catch radius d_c, evader speed v_e) of the current phase."""
        return self.schedule[self.phase]

    def passes(self, rate: float) -> bool:
        """Does an evaluation capture rate meet the threshold (>= paper, > release)?"""
        if abs(rate - self.threshold) <= RATE_TOLERANCE:
            return self.mode != "release"  # paper and custom: >=
        return rate > self.threshold

    def observe_eval(self, rate: float, rates_by_count: dict | None = None) -> bool:
        """Advance one phase when ``rate`` passes (never past the last); return whether it advanced.
        ``rates_by_count`` {obstacle count: capture rate} (curriculum.judge_by_count; not the paper's
        Alg. 1, which judges the one mixed rate): every count's rate must pass too."""
        if self.at_last_phase or not self.passes(float(rate)):
            return False
        if rates_by_count and not all(self.passes(float(r)) for r in rates_by_count.values()):
            return False
        self.phase += 1
        return True

    def eval_sampler(self, device="cpu", **sampler_kwargs) -> TrainingTaskSampler:
        """The phase's evaluation distribution: Q_valid at L[phase] (``sampler_kwargs`` go to
        TrainingTaskSampler, e.g. to match the training distribution's options)."""
        d_c, v_e = self.params()
        return TrainingTaskSampler(d_c, v_e, device=device, **sampler_kwargs)

    def state_dict(self) -> dict:
        return {"schedule": self.mode, "threshold": self.threshold, "phase": self.phase}

    def load_state_dict(self, d: dict) -> None:
        if d["schedule"] != self.mode:
            raise ValueError(f"checkpoint holds the {d['schedule']!r} schedule, "
                             f"this curriculum runs {self.mode!r}")
        self.threshold, self.phase = float(d["threshold"]), int(d["phase"])
