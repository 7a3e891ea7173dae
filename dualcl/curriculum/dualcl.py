"""DualCL: the intrinsic and the external curriculum behind one task sampler.

The env is handed a :class:`CurriculumSampler` as its ``task_sampler`` and knows nothing else:
layouts and spawns come from the external generator (archive replays mixed with Q_valid) or a base
sampler, and the intrinsic phase's (d_c, v_e) is written into every row, archive rows included (an
archived task is replayed at the current phase's parameters). The trainer feeds finished episodes
to :meth:`CurriculumSampler.observe_episode` and evaluation capture rates to
:meth:`CurriculumSampler.observe_eval`.

:func:`make_curriculum` builds the four learners of the paper: MAPPO ("none"), MAPPO+Intrinsic,
MAPPO+External and DualCL, in the paper's or the release's variant (``mode``).
"""
from __future__ import annotations

from dataclasses import replace

import torch

from dualcl.curriculum.external import ARCHIVE_CAPACITY, REPLAY_PROBABILITY, ExternalGenerator
from dualcl.curriculum.intrinsic import (CAPTURE_THRESHOLD, TARGET_CATCH_RADIUS, TARGET_EVADER_SPEED,
                                         IntrinsicCurriculum)
from dualcl.env.scenarios import TrainingTaskSampler
from dualcl.env.task import TaskBatch

KINDS = ("none", "intrinsic", "external", "dualcl")
MODES = ("paper", "release")
# mode -> (intrinsic schedule, external admission, external mixing)
MODE_DEFAULTS = {"paper": ("paper", "paper", "bernoulli"), "release": ("release", "release", "split")}


class CurriculumSampler:
    """Task sampler of a (possibly absent) intrinsic and external curriculum."""

    def __init__(self, intrinsic: IntrinsicCurriculum | None = None, external: ExternalGenerator | None = None,
                 base_sampler=None):
        if external is None and base_sampler is None:
            raise ValueError("CurriculumSampler needs an external generator or a base sampler")
        self.intrinsic, self.external, self.base_sampler = intrinsic, external, base_sampler

    def sample(self, num_envs: int, generator: torch.Generator | None = None) -> TaskBatch:
        source = self.external if self.external is not None else self.base_sampler
        tasks = source.sample(num_envs, generator)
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
        count's: IntrinsicCurriculum.observe_eval); return whether the phase advanced."""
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


def make_curriculum(kind: str = "dualcl", mode: str = "paper", *, schedule: str | list | None = None,
                    threshold: float = CAPTURE_THRESHOLD, start_phase: int = 0, p: float = REPLAY_PROBABILITY,
                    capacity: int = ARCHIVE_CAPACITY, admission: str | None = None, mixing: str | None = None,
                    replay_from: str | None = None,
                    catch_radius: float = TARGET_CATCH_RADIUS, evader_speed: float = TARGET_EVADER_SPEED,
                    valid_sampler=None, device: torch.device | str = "cpu") -> CurriculumSampler:
    """One of the paper's four learners' task samplers.

    kind: "none" (MAPPO: Q_valid at (catch_radius, evader_speed)), "intrinsic", "external",
    "dualcl" (both). mode: "paper" or "release" picks the defaults of schedule, admission and
    mixing (see the modules' docstrings); each can be overridden. replay_from: what an archived row
    starts from, "spawn" or "closest" (None: the admission's own; dualcl.curriculum.external). valid_sampler: Q_valid (default
    ``TrainingTaskSampler(catch_radius, evader_speed)``), any object with ``sample(E, generator)``.
    """
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    default_schedule, default_admission, default_mixing = MODE_DEFAULTS[mode]
    valid = valid_sampler if valid_sampler is not None else TrainingTaskSampler(catch_radius, evader_speed,
                                                                                device=device)
    intrinsic = external = None
    if kind in ("intrinsic", "dualcl"):
        intrinsic = IntrinsicCurriculum(schedule or default_schedule, threshold, start_phase)
    if kind in ("external", "dualcl"):
        external = ExternalGenerator(valid, p, capacity, admission or default_admission,
                                     mixing or default_mixing, device, replay_from)
    return CurriculumSampler(intrinsic, external, valid)
