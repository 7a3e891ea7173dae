"""DualCL: the intrinsic and the external curriculum behind one task sampler.

The env is handed a :class:`CurriculumSampler` as its ``task_sampler`` and knows nothing else:
layouts and spawns come from the external generator (archive replays mixed with Q_valid) or a base
sampler, and the intrinsic phase's (d_c, v_e) is written into every row, archive rows included (an
archived task is replayed at the current phase's parameters). The trainer feeds finished episodes
to :meth:`CurriculumSampler.observe_episode` and evaluation capture rates to
:meth:`CurriculumSampler.observe_eval`.

:func:`make_curriculum` builds the four learners of the paper: MAPPO ("none"), MAPPO+Intrinsic,
MAPPO+External and DualCL, in the paper's or the release's variant (``mode``).

Failing-class share (``failing_class_share``, not the paper: the authors' open-arena-only stages,
automated; 0 = off): the judge by obstacle count (curriculum.judge_by_count) leaves the counts
whose rate failed the threshold in :attr:`CurriculumSampler.failing_classes` (empty after a judge
that passed every count, or one not by count). While that is not empty, of the rows a ``sample``
draws fresh from Q_valid (not replayed from the archive), the first round(share x fresh) in env
order (half up) are redrawn from the failing counts only, row i of them from count
failing_classes[i % len]: the Q_valid sampler restricted to that count (TrainingTaskSampler's
``obstacle_count``, as the evaluation's ``training:K``). The other rows are the ones drawn without
the share, bit for bit (the extra rows are drawn after them). The failing counts are in the state.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import torch

from dualcl.curriculum.external import ARCHIVE_SCORES, ExternalGenerator, ExternalOptions
from dualcl.curriculum.intrinsic import TARGET_CATCH_RADIUS, TARGET_EVADER_SPEED, IntrinsicCurriculum, IntrinsicOptions
from dualcl.env.scenarios import TrainingTaskSampler
from dualcl.env.task import TaskBatch, TaskSampler

MODES = ("paper", "release")
# mode -> (intrinsic schedule, external admission, external mixing)
MODE_DEFAULTS = {"paper": ("paper", "paper", "bernoulli"), "release": ("release", "release", "split")}


class CurriculumSampler:
    """Task sampler of a (possibly absent) intrinsic and external curriculum."""

    def __init__(self, intrinsic: IntrinsicCurriculum | None = None, external: ExternalGenerator | None = None,
                 base_sampler: TaskSampler | None = None, failing_class_share: float = 0.0):
        if external is None and base_sampler is None:
            raise ValueError("CurriculumSampler needs an external generator or a base sampler")
        self.intrinsic, self.external, self.base_sampler = intrinsic, external, base_sampler
        share = failing_class_share
        if isinstance(share, bool) or not isinstance(share, (int, float)) or not 0.0 <= share <= 1.0:
            raise ValueError(f"failing_class_share = {share!r}: a share of the fresh tasks in [0, 1] (0 = off)")
        self.failing_class_share = float(share)
        if share > 0:
            if intrinsic is None:
                raise ValueError(f"failing_class_share = {share!r} needs an intrinsic curriculum (its judge "
                                 "names the failing obstacle counts): kind intrinsic or dualcl")
            valid = self._valid_sampler()
            if not isinstance(valid, TrainingTaskSampler) or valid.obstacle_count is not None:
                raise ValueError(f"failing_class_share = {share!r} needs the training distribution (0-3 "
                                 f"obstacles, a TrainingTaskSampler) as Q_valid, got {type(valid).__name__}")
        self.failing_classes: tuple[int, ...] = ()  # obstacle counts that failed the last judge by count
        self._class_samplers: dict[int, TrainingTaskSampler] = {}

    def _valid_sampler(self):
        return self.external.valid_sampler if self.external is not None else self.base_sampler

    def _class_sampler(self, count: int) -> TrainingTaskSampler:
        """Q_valid restricted to ``count`` obstacles (built once per count)."""
        if count not in self._class_samplers:
            v = self._valid_sampler()
            self._class_samplers[count] = TrainingTaskSampler(v.catch_radius, v.evader_speed, v.num_drones, v.device,
                                                              v.layout_weighting, obstacle_count=count)
        return self._class_samplers[count]

    def _failing_class_rows(self, tasks: TaskBatch, generator: torch.Generator | None) -> TaskBatch:
        """The failing-class share of the fresh rows, redrawn from the failing counts (module docstring)."""
        E = tasks.num_envs
        fresh = (~self.external.last_from_archive.to(tasks.device) if self.external is not None
                 else torch.ones(E, dtype=torch.bool, device=tasks.device))
        rows = fresh.nonzero().squeeze(1)
        n = math.floor(self.failing_class_share * rows.numel() + 0.5)
        if n == 0:
            return tasks
        rows, k = rows[:n], len(self.failing_classes)
        at = [rows[i::k] for i in range(k)]
        drawn = [self._class_sampler(c).sample(idx.numel(), generator).to(tasks.device)
                 for c, idx in zip(self.failing_classes, at) if idx.numel() > 0]
        at, new = torch.cat([idx for idx in at if idx.numel() > 0]), TaskBatch.cat(drawn)
        return TaskBatch(**{f.name: getattr(tasks, f.name).index_copy(0, at, getattr(new, f.name).to(
            getattr(tasks, f.name).dtype)) for f in fields(TaskBatch)})

    def sample(self, num_envs: int, generator: torch.Generator | None = None) -> TaskBatch:
        source = self.external if self.external is not None else self.base_sampler
        tasks = source.sample(num_envs, generator)
        if self.failing_class_share > 0 and self.failing_classes:
            tasks = self._failing_class_rows(tasks, generator)
        if self.intrinsic is not None:
            d_c, v_e = self.intrinsic.params()
            tasks = replace(tasks, catch_radius=torch.full_like(tasks.catch_radius, d_c),
                            evader_speed=torch.full_like(tasks.evader_speed, v_e))
        return tasks

    def observe_episode(self, episode: dict, generator: torch.Generator | None = None) -> int:
        """Hand the env's ``info["episode"]`` to the archive; return the rows it stored."""
        return self.external.observe(episode, generator) if self.external is not None else 0

    def observe_eval(self, rate: float, rates_by_count: dict | None = None) -> bool:
        """An evaluation capture rate at the current phase (and, judged by count, each obstacle
        count's: IntrinsicCurriculum.observe_eval); return whether the phase advanced. The counts
        whose rate failed become :attr:`failing_classes` (failing_class_share)."""
        if self.intrinsic is not None:
            self.failing_classes = tuple(sorted(int(k) for k, r in (rates_by_count or {}).items()
                                                if not self.intrinsic.passes(float(r))))
        if self.intrinsic is None or not self.intrinsic.observe_eval(rate, rates_by_count):
            return False
        if self.external is not None:
            self.external.on_phase_advance()
        return True

    def eval_sampler(self, device="cpu", **sampler_kwargs) -> TrainingTaskSampler:
        """The distribution the phase is judged on: Q_valid at the phase's (d_c, v_e)."""
        if self.intrinsic is not None:
            return self.intrinsic.eval_sampler(device, **sampler_kwargs)
        return TrainingTaskSampler(*self._fixed_params(), device=device, **sampler_kwargs)

    def _fixed_params(self) -> tuple[float, float]:
        source = self.external.valid_sampler if self.external is not None else self.base_sampler
        return (float(getattr(source, "catch_radius", TARGET_CATCH_RADIUS)),
                float(getattr(source, "evader_speed", TARGET_EVADER_SPEED)))

    def stats(self) -> dict:
        d_c, v_e = self.intrinsic.params() if self.intrinsic is not None else self._fixed_params()
        out = {"phase": self.intrinsic.phase if self.intrinsic is not None else 0, "d_c": d_c, "v_e": v_e}
        no_archive = {"archive_size": 0, "archive_share": 0.0}
        out.update(self.external.stats() if self.external is not None else no_archive)
        return out

    def state_dict(self) -> dict:
        d = {}
        if self.intrinsic is not None:
            d["intrinsic"] = self.intrinsic.state_dict()
            d["failing_classes"] = list(self.failing_classes)
        if self.external is not None:
            d["external"] = self.external.state_dict()
        return d

    def load_state_dict(self, d: dict) -> None:
        for name in ("intrinsic", "external"):
            part = getattr(self, name)
            if (part is None) != (name not in d):
                raise ValueError(f"checkpoint and curriculum disagree on the {name} curriculum: "
                                 f"{'in the checkpoint' if name in d else 'not in the checkpoint'}")
            if part is not None:
                part.load_state_dict(d[name])
        self.failing_classes = tuple(int(k) for k in d.get("failing_classes", ()))


@dataclass(frozen=True)
class NoCurriculumOptions:
    """Kind none (MAPPO on Q_valid at the task's d_c / v_e): no curriculum field is read but the
    section's common ones (dualcl.train.config.CURRICULUM_COMMON)."""


@dataclass(frozen=True)
class DualCLOptions(IntrinsicOptions, ExternalOptions):
    """Kind dualcl: the fields of both sides."""


def curriculum_sampler(options, mode: str, valid_sampler: TaskSampler, device) -> CurriculumSampler:
    """The sampler of ``options``: an intrinsic side where they are IntrinsicOptions, an external one
    where they are ExternalOptions (both for DualCLOptions, neither for NoCurriculumOptions), the
    parts the options leave unset (schedule, admission, mixing) from ``mode`` (MODE_DEFAULTS)."""
    default_schedule, default_admission, default_mixing = MODE_DEFAULTS[mode]
    intrinsic = external = None
    if isinstance(options, IntrinsicOptions):
        intrinsic = options.intrinsic_curriculum(default_schedule)
    if isinstance(options, ExternalOptions):
        external = options.external_generator(valid_sampler, default_admission, default_mixing, device)
    share = options.failing_class_share if isinstance(options, IntrinsicOptions) else 0.0
    return CurriculumSampler(intrinsic, external, valid_sampler, share)


#: Every curriculum kind: kind -> (factory(options, mode, valid_sampler, device) -> its task sampler,
#: its options dataclass: the fields of the run config's ``curriculum`` section it reads). A new kind
#: adds its row here, its options dataclass beside its class and those fields to CurriculumConfig.
CURRICULA: dict[str, tuple] = {
    "none": (curriculum_sampler, NoCurriculumOptions),
    "intrinsic": (curriculum_sampler, IntrinsicOptions),
    "external": (curriculum_sampler, ExternalOptions),
    "dualcl": (curriculum_sampler, DualCLOptions),
}
KINDS = tuple(CURRICULA)
#: every field some kind's options hold (the keywords make_curriculum takes for them)
OPTION_FIELDS = tuple(dict.fromkeys(f.name for _, t in CURRICULA.values() for f in fields(t)))


def options_of(kind: str, values: dict):
    """The options of ``kind`` from ``values`` (field -> value; any kind's fields): the ones the kind
    reads, the rest left out, after the checks every kind makes of them (the proposer's options need
    an intrinsic side, archive_score a known score, with an archive or without)."""
    unknown = sorted(set(values) - set(OPTION_FIELDS))
    if unknown:
        raise TypeError(f"no curriculum option {', '.join(map(repr, unknown))}; the options: {', '.join(OPTION_FIELDS)}")
    options_type = CURRICULA[kind][1]
    if not issubclass(options_type, IntrinsicOptions):
        for name in ("adaptive_after", "grow_after", "failing_class_share"):
            value = values.get(name, 0)
            if value != 0:
                raise ValueError(f"{name} = {value!r} needs an intrinsic curriculum (kind intrinsic or "
                                 f"dualcl), got kind {kind!r}")
    score = values.get("archive_score", "none")
    if not issubclass(options_type, ExternalOptions) and score not in ARCHIVE_SCORES:
        raise ValueError(f"archive_score must be one of {ARCHIVE_SCORES}, got {score!r}")
    return options_type(**{f.name: values[f.name] for f in fields(options_type) if f.name in values})


def make_curriculum(kind: str = "dualcl", mode: str = "paper", options=None, *,
                    catch_radius: float = TARGET_CATCH_RADIUS, evader_speed: float = TARGET_EVADER_SPEED,
                    valid_sampler: TaskSampler | None = None, device: torch.device | str = "cpu",
                    **option_values) -> CurriculumSampler:
    """One of the paper's four learners' task samplers, built by its kind's factory (CURRICULA) from
    its options: ``options`` (the kind's options dataclass), or the options' fields as keywords
    (``option_values``, any kind's: the ones the kind does not read are left out, as a run config's
    are; :func:`options_of`).

    kind: "none" (MAPPO: Q_valid at (catch_radius, evader_speed)), "intrinsic", "external",
    "dualcl" (both). mode: "paper" or "release" picks the defaults of schedule, admission and
    mixing (see the modules' docstrings); each can be overridden. replay_from: what an archived row
    starts from, "spawn" or "closest" (None: the admission's own; dualcl.curriculum.external).
    archive_score: how a replay picks its row, "none" (uniform: paper and release) or
    "learnability" (p(1 - p) rank weights with staleness, ``archive_beta``, ``archive_rho``;
    dualcl.curriculum.external). valid_sampler: Q_valid (default
    ``TrainingTaskSampler(catch_radius, evader_speed)``), any object with ``sample(E, generator)``.
    adaptive_after, min_step, grow_after: the intrinsic curriculum's adaptive steps
    (dualcl.curriculum.intrinsic); failing_class_share: above (all off by default; they need an
    intrinsic curriculum, ValueError naming the option otherwise).
    """
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    factory, options_type = CURRICULA[kind]
    if options is None:
        options = options_of(kind, option_values)
    elif option_values:
        raise TypeError(f"give the options of kind {kind!r} or their fields as keywords, not both")
    elif type(options) is not options_type:
        raise TypeError(f"kind {kind!r} takes {options_type.__name__}, got {type(options).__name__}")
    valid = valid_sampler if valid_sampler is not None else TrainingTaskSampler(catch_radius, evader_speed,
                                                                                device=device)
    return factory(options, mode, valid, device)
