"""Curricula of DualCL: the intrinsic parameter proposer, the external environment generator and
the sampler that joins them. They are task samplers and episode listeners; the env never sees them
as anything but a ``task_sampler``; the trainer sees them as a :class:`Curriculum`. Each kind reads
the fields of its options dataclass (``CURRICULA``: kind -> (factory, options))."""
from dualcl.curriculum.dualcl import (CURRICULA, KINDS, MODES, CurriculumSampler, DualCLOptions, NoCurriculumOptions,
                                      make_curriculum)
from dualcl.curriculum.external import (ADMISSIONS, ARCHIVE_CAPACITY, MIXINGS, REPLAY_PROBABILITY,
                                        ExternalGenerator, ExternalOptions, TaskArchive, release_key, valid_rows)
from dualcl.curriculum.intrinsic import (CAPTURE_THRESHOLD, SCHEDULES, IntrinsicCurriculum, IntrinsicOptions,
                                         paper_schedule, release_schedule)
from dualcl.curriculum.protocol import Curriculum

__all__ = ["ADMISSIONS", "ARCHIVE_CAPACITY", "CAPTURE_THRESHOLD", "CURRICULA", "KINDS", "MIXINGS", "MODES",
           "REPLAY_PROBABILITY", "SCHEDULES", "Curriculum", "CurriculumSampler", "DualCLOptions", "ExternalGenerator",
           "ExternalOptions", "IntrinsicCurriculum", "IntrinsicOptions", "NoCurriculumOptions", "TaskArchive",
           "make_curriculum", "paper_schedule", "release_schedule", "release_key", "valid_rows"]
