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

The release order (the authors' hand-run chain, /work/shared/release-training.md: d_c brought down
at a low v_e, then v_e raised) is ``schedule="release"`` above: d_c 0.5 -> 0.12 at v_e 1.3, then
v_e 1.3 -> 2.4 at d_c 0.12. Nothing is added for it.

Adaptive steps (not the paper: what the authors did by hand; every option off by default, so a
schedule is walked exactly as above). State: ``phase`` (index into the schedule, inserted rows
included), ``last_passed`` (the row the last advance left; ``start_phase - 1`` at the start, None
at row 0), ``evals`` / ``fails`` (evaluations / consecutive failed evaluations of the current row),
``streak`` (consecutive phases passed at their first evaluation) and ``stride`` (rows an advance
moves, 1 unless grown). An evaluation *passes* as :meth:`IntrinsicCurriculum.observe_eval` judges it.
  * pass, not at the last row: ``streak`` += 1 when it was the row's first evaluation, else
    ``streak = 0`` and ``stride = 1``; with ``grow_after`` > 0, when ``streak`` reaches
    ``grow_after`` the stride doubles (``streak`` back to 0); then ``last_passed = phase`` and
    ``phase = min(phase + stride, last row)``: a grown step skips rows, never past the target.
  * pass at the last row: nothing moves (``fails = 0``).
  * fail: ``fails`` += 1; with ``adaptive_after`` > 0, when ``fails`` reaches ``adaptive_after``
    (``fails``, ``streak`` back to 0, ``stride = 1``) the proposer backs off between ``last_passed``
    (L) and the current row (p): when the last step skipped rows (p - L >= 2) it moves to the
    existing row L + (p - L) // 2 (the step's midpoint on an evenly spaced schedule); when p = L + 1
    it inserts the midpoint row ((d_L + d_p) / 2, (v_L + v_p) / 2) at index p and trains there
    (the old row p, now p + 1, comes next), but only when every parameter that changes over the
    step changes by at least its ``min_step`` (d_c m, v_e m/s) in the half step; otherwise (and at
    row 0, where nothing was passed) nothing moves. The last row is backed off from like any other.
    An archive is kept on a back-off (only an advance calls ``on_phase_advance``).
Example (tests/test_curriculum_proposer.py): rows (0.3, 2.4), (0.2, 2.4), (0.12, 2.4),
adaptive_after 2, min_step (0.03, 0.05): pass at 0.3 -> 0.2; fail, fail -> 0.25 inserted; pass ->
0.2; fail, fail -> no row (half step 0.025 < 0.03), stays at 0.2; pass -> 0.12; fail, fail -> 0.16
inserted; pass -> 0.12. The inserted rows are in state_dict ("rows", "inserted"); a state from
before them loads as the plain schedule. ``base_phase``: the schedule row the current one leads to
(the number of the schedule's own rows before it), so settings named by phase
(curriculum.distance_reward_until_phase) do not move when rows are inserted.
"""
from __future__ import annotations

from dataclasses import dataclass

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
MIN_STEP = (0.005, 0.05)  # adaptive steps: the smallest (d_c [m], v_e [m/s]) half step inserted
STEP_TOLERANCE = 1e-9  # (0.3 - 0.2) / 2 reads 0.049999999999999996: still a 0.05 step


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


def check_count(name: str, value) -> int:
    """An integer >= 0 (adaptive_after, grow_after; 0 = off); ValueError naming it otherwise."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ValueError(f"{name} = {value!r}: an integer >= 0 (0 = off)")
    return value


def check_min_step(value, name: str = "min_step") -> tuple[float, float]:
    """(d_c, v_e) steps, both finite and > 0; ValueError naming ``name`` otherwise."""
    import math
    ok = isinstance(value, (list, tuple)) and len(value) == 2 and all(
        isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and x > 0 for x in value)
    if not ok:
        raise ValueError(f"{name} = {value!r}: expected [d_c step > 0, v_e step > 0]")
    return float(value[0]), float(value[1])


@dataclass(frozen=True)
class IntrinsicOptions:
    """The run config's fields (``curriculum.*``, flat in the YAML) that the intrinsic side of a
    curriculum reads (kinds intrinsic and dualcl): the schedule and its judge (IntrinsicCurriculum),
    the phase evaluation by obstacle count (the trainer's judge), the proposer's adaptive steps, the
    failing-class share (dualcl.curriculum.dualcl.CurriculumSampler) and the schedule row from which
    the distance reward is off (the trainer). Defaults: those of dualcl.train.config.CurriculumConfig
    (a test holds them equal)."""

    schedule: str | None = None  # paper | release; None: the mode's
    rows: list | None = None  # an explicit schedule [[d_c, v_e], ...]; wins over schedule
    threshold: float = CAPTURE_THRESHOLD
    start_phase: int = 0
    judge_by_count: bool = False
    adaptive_after: int = 0
    min_step: tuple = MIN_STEP
    grow_after: int = 0
    failing_class_share: float = 0.0
    distance_reward_until_phase: int | None = None

    def intrinsic_curriculum(self, default_schedule: str) -> "IntrinsicCurriculum":
        """The proposer of these options; ``default_schedule``: the mode's, when neither rows nor
        schedule is given."""
        schedule = self.rows if self.rows is not None else self.schedule
        return IntrinsicCurriculum(schedule or default_schedule, self.threshold, self.start_phase,
                                   adaptive_after=self.adaptive_after, min_step=self.min_step,
                                   grow_after=self.grow_after)


class IntrinsicCurriculum:
    """The phase index into a schedule L of (d_c, v_e), advanced by evaluation capture rates.
    ``schedule``: "paper", "release", or a list of [d_c, v_e] rows (advanced as the paper's: >=).
    ``adaptive_after``, ``min_step``, ``grow_after``: adaptive steps (module docstring; 0 = off)."""

    def __init__(self, schedule="paper", threshold: float = CAPTURE_THRESHOLD, start_phase: int = 0, *,
                 adaptive_after: int = 0, min_step=MIN_STEP, grow_after: int = 0):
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
        self.adaptive_after = check_count("adaptive_after", adaptive_after)
        self.grow_after = check_count("grow_after", grow_after)
        self.min_step = check_min_step(min_step)
        self.base_schedule = list(self.schedule)  # the schedule's own rows; self.schedule gains inserted ones
        self.inserted = [False] * len(self.schedule)
        self.last_passed = start_phase - 1 if start_phase > 0 else None
        self.evals = self.fails = self.streak = 0
        self.stride = 1
        self.last_move = None  # what the last observe_eval did: "advance", "back_off" or None

    @property
    def num_phases(self) -> int:
        return len(self.schedule)

    @property
    def base_phase(self) -> int:
        """The schedule's own row the current row is or leads to (rows inserted before it not counted)."""
        return self.phase - sum(self.inserted[:self.phase])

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
        """Advance one phase (``stride`` phases when grown) when ``rate`` passes (never past the last);
        return whether it advanced. ``rates_by_count`` {obstacle count: capture rate}
        (curriculum.judge_by_count; not the paper's Alg. 1, which judges the one mixed rate): every
        count's rate must pass too. A failed evaluation may back off (adaptive_after; then
        ``last_move == "back_off"`` and False is returned)."""
        passed = self.passes(float(rate)) and not (
            rates_by_count and not all(self.passes(float(r)) for r in rates_by_count.values()))
        self.last_move = None
        self.evals += 1
        if passed:
            self.fails = 0
            if self.at_last_phase:
                return False
            self._advance()
            return True
        self.fails += 1
        if self.adaptive_after and self.fails >= self.adaptive_after:
            self.fails = self.streak = 0
            self.stride = 1
            if self._back_off():
                self.last_move = "back_off"
        return False

    def _advance(self) -> None:
        first = self.evals == 1
        if not first:
            self.streak, self.stride = 0, 1
        else:
            self.streak += 1
            if self.grow_after and self.streak >= self.grow_after:
                self.stride, self.streak = 2 * self.stride, 0
        self.last_passed = self.phase
        self.phase = min(self.phase + self.stride, self.num_phases - 1)
        self.evals = self.fails = 0
        self.last_move = "advance"

    def _back_off(self) -> bool:
        """Move towards the last passed row (module docstring); return whether the row changed."""
        last = self.last_passed
        if last is None:
            return False
        if self.phase - last >= 2:
            self.phase = last + (self.phase - last) // 2
        else:
            (d0, v0), (d1, v1) = self.schedule[last], self.schedule[self.phase]
            halves = [(abs(b - a) / 2, m) for a, b, m in ((d0, d1, self.min_step[0]), (v0, v1, self.min_step[1]))
                      if a != b]
            if not halves or any(h < m - STEP_TOLERANCE for h, m in halves):
                return False
            self.schedule.insert(self.phase, ((d0 + d1) / 2, (v0 + v1) / 2))
            self.inserted.insert(self.phase, True)
        self.evals = 0
        return True

    def eval_sampler(self, device="cpu", **sampler_kwargs) -> TrainingTaskSampler:
        """The phase's evaluation distribution: Q_valid at L[phase] (``sampler_kwargs`` go to
        TrainingTaskSampler, e.g. to match the training distribution's options)."""
        d_c, v_e = self.params()
        return TrainingTaskSampler(d_c, v_e, device=device, **sampler_kwargs)

    def state_dict(self) -> dict:
        return {"schedule": self.mode, "threshold": self.threshold, "phase": self.phase,
                "rows": [list(r) for r in self.schedule], "inserted": list(self.inserted),
                "last_passed": self.last_passed, "evals": self.evals, "fails": self.fails,
                "streak": self.streak, "stride": self.stride}

    def load_state_dict(self, d: dict) -> None:
        """A state of this schedule; one from before the adaptive steps (no "rows") loads as the plain
        schedule with the row before the phase as the last passed one."""
        if d["schedule"] != self.mode:
            raise ValueError(f"checkpoint holds the {d['schedule']!r} schedule, "
                             f"this curriculum runs {self.mode!r}")
        self.threshold, self.phase = float(d["threshold"]), int(d["phase"])
        if "rows" in d:
            rows = [(float(a), float(b)) for a, b in d["rows"]]
            inserted = [bool(x) for x in d["inserted"]]
            own = [r for r, ins in zip(rows, inserted) if not ins]
            if len(inserted) != len(rows) or len(own) != len(self.base_schedule) or any(
                    abs(a - c) > STEP_TOLERANCE or abs(b - e) > STEP_TOLERANCE
                    for (a, b), (c, e) in zip(own, self.base_schedule)):
                raise ValueError(f"checkpoint's schedule rows {d['rows']} are not this curriculum's "
                                 f"{[list(r) for r in self.base_schedule]} (plus inserted rows)")
            self.schedule, self.inserted = rows, inserted
        else:
            self.schedule, self.inserted = list(self.base_schedule), [False] * len(self.base_schedule)
        self.last_passed = d.get("last_passed", self.phase - 1 if self.phase > 0 else None)
        self.evals, self.fails = int(d.get("evals", 0)), int(d.get("fails", 0))
        self.streak, self.stride = int(d.get("streak", 0)), int(d.get("stride", 1))
