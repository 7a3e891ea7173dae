"""External Environment Generator: replay an archive of hard tasks (Q_active) mixed with Q_valid.

A task row is a TaskBatch row: every field the env is reset from, so a replayed row is the
archived episode's start, bit for bit. The archive has a hard capacity; when full, uniformly
random old rows make room for the new ones.

Paper (Sec. IV-B.2, Eq. 5), ``admission="paper"``, ``mixing="bernoulli"``:
  every finished episode that was not captured is admitted (its spawn); each env replays a
  uniform archive row with probability p = 0.7, else draws from Q_valid; the archive is emptied
  when the intrinsic phase advances.

Release (``jiayu-ch15/DualCL`` hideandseek_circle_cl.py), ``admission="release"``, ``mixing="split"``:
  * admission by closest approach, 1 * 0.12 < min_distance <= 100 * 0.12, with 0.12 the *target*
    catch radius whatever the phase;
  * a candidate within L-inf 0.1 of an archive row on all 35 release entries (drone pos 4 x 3,
    evader pos 3, obstacle x, y, z-code 5 x 3, obstacle masks 5) is a duplicate and dropped;
    candidates are compared with the archive as it was before the batch, not with each other,
    as in the release. Here the z-code is height - 0.6 (release: 0 low, 0.6 tall) and an
    inactive slot's x, y, z-code read 0 (its numbers are ignored by the env);
  * the archived positions are the closest-approach snapshot (``replay_from="closest"``, below);
  * deterministic split: the first E - int(E (1 - p)) envs replay, the rest are Q_valid;
  * the archive is kept on a phase advance;
  * not reproduced: the release also deletes archive rows *exactly equal* to a rejected candidate
    (practically never for snapshots), and its n_new > 2000 slice bug (capacity is enforced).

What an archived row starts from, ``replay_from`` (either admission):
  * ``"spawn"`` (the paper's text: the task tau that was hard): the episode's own task row;
  * ``"closest"`` (the release: every version that replayed): the task row with the drones' and the
    evader's positions replaced by where they were at the team's closest approach (the env's
    ``closest_drone_pos`` [E, N, 3] and ``closest_evader_pos`` [E, 3]); the env restarts them there
    at zero velocity, at step 0 of a full episode. Default (None): "closest" for the release
    admission, "spawn" for the paper's.

Both: admitted rows must be valid (inside the arena, at least d_col from every active obstacle,
see :func:`valid_rows`) and feasible (:func:`dualcl.env.feasibility.is_feasible`); others are dropped.
"""
from __future__ import annotations

from dataclasses import fields, replace

import torch

from dualcl.env.feasibility import is_feasible
from dualcl.env.task import TaskBatch
from dualcl.sim.geometry import DRONE_COLLISION_RADIUS, LOW_HEIGHT, Arena, cylinder_surface_distance

ADMISSIONS = ("paper", "release")
MIXINGS = ("bernoulli", "split")
REPLAY_FROM = ("spawn", "closest")
ARCHIVE_CAPACITY = 2000  # release, hard-coded
REPLAY_PROBABILITY = 0.7  # p: paper; release 1 - prob_random with prob_random = 0.3 before its clean-up
RELEASE_TARGET_CATCH_RADIUS = 0.12  # d_c* of the admission band, whatever the phase
THRESHOLD_MIN, THRESHOLD_MAX = 1.0, 100.0  # band (THRESHOLD_MIN d_c*, THRESHOLD_MAX d_c*]
DUPLICATE_TOLERANCE = 0.1  # L-inf distance under which a candidate repeats an archive row


def valid_rows(tasks: TaskBatch, arena: Arena = Arena(),
               clearance: float = DRONE_COLLISION_RADIUS) -> torch.Tensor:
    """bool [E]: the rows that :meth:`TaskBatch.validate` would accept, checked row by row."""
    E, act = tasks.num_envs, tasks.obstacle_active
    ok = torch.ones(E, dtype=torch.bool, device=tasks.device)
    for f in fields(TaskBatch):
        t = getattr(tasks, f.name)
        if t.is_floating_point():
            ok &= torch.isfinite(t.reshape(E, -1)).all(1)
    ok &= (tasks.catch_radius > 0) & (tasks.evader_speed >= 0)
    axis_inside = torch.linalg.vector_norm(tasks.obstacle_xy, dim=-1) < arena.radius
    ok &= ((tasks.obstacle_radius > 0) & (tasks.obstacle_height > 0) & axis_inside | ~act).all(1)
    points = torch.cat([tasks.drone_pos, tasks.evader_pos[:, None]], 1)  # [E, N + 1, 3]
    z = points[..., 2]
    r = torch.linalg.vector_norm(points[..., :2], dim=-1)
    inside = (r <= arena.radius) & (z >= 0) & (z <= arena.height)
    gap = cylinder_surface_distance(points, tasks.obstacle_xy, tasks.obstacle_radius, tasks.obstacle_height)
    clear = ((gap >= clearance) | ~act[:, None, :]).all(-1)  # [E, N + 1]
    return ok & (inside & clear).all(1)


def release_key(tasks: TaskBatch) -> torch.Tensor:
    """The release's 35-float row [E, 3N + 3 + 4M]: drone pos, evader pos, obstacle (x, y, z-code),
    obstacle masks; inactive slots read 0 in x, y and z-code."""
    act = tasks.obstacle_active.float()
    z_code = tasks.obstacle_height - LOW_HEIGHT  # release: 0 low, 0.6 tall
    cylinders = torch.cat([tasks.obstacle_xy, z_code[..., None]], -1) * act[..., None]
    return torch.cat([tasks.drone_pos.flatten(1), tasks.evader_pos, cylinders.flatten(1), act], 1)


class TaskArchive:
    """Q_active: at most ``capacity`` task rows, sampled uniformly with replacement."""

    def __init__(self, capacity: int = ARCHIVE_CAPACITY, device: torch.device | str = "cpu"):
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity, self.device = capacity, torch.device(device)
        self.clear()

    def __len__(self) -> int:
        return self.rows.num_envs

    def clear(self) -> None:
        self.rows = TaskBatch.empty(0, device=self.device)

    def admit(self, rows: TaskBatch, generator: torch.Generator | None = None) -> int:
        """Add ``rows``; return how many were stored. Never more than ``capacity`` rows are kept:
        with n_new <= capacity all new rows stay and uniformly random old rows leave; a bigger
        batch is cut to a uniform random subset of itself that replaces everything."""
        rows, n_new, n_old = rows.to(self.device), rows.num_envs, len(self)
        if n_new > self.capacity:
            self.rows = rows[torch.randperm(n_new, generator=generator, device=self.device)[:self.capacity]]
            return self.capacity
        n_keep = min(n_old, self.capacity - n_new)
        if n_keep < n_old:  # survivors keep their order, so admission order is stable
            keep = torch.randperm(n_old, generator=generator, device=self.device)[:n_keep].sort().values
            self.rows = self.rows[keep]
        self.rows = TaskBatch.cat([self.rows, rows])
        return n_new

    def sample(self, n: int, generator: torch.Generator | None = None) -> TaskBatch:
        """``n`` rows drawn uniformly with replacement (copies: the archive is never aliased)."""
        if len(self) == 0:
            raise ValueError("cannot sample from an empty TaskArchive")
        return self.rows[torch.randint(len(self), (n,), generator=generator, device=self.device)]

    def state_dict(self) -> dict:
        """The rows as plain tensors (readable with torch.load(weights_only=True))."""
        return {f.name: getattr(self.rows, f.name).clone() for f in fields(TaskBatch)}

    def load_state_dict(self, d: dict) -> None:
        rows = TaskBatch(**{f.name: d[f.name] for f in fields(TaskBatch)}).to(self.device)
        if rows.num_envs > self.capacity:
            raise ValueError(f"checkpoint archive holds {rows.num_envs} rows, capacity is {self.capacity}")
        self.rows = rows.clone()


class ExternalGenerator:
    """Task sampler mixing archive replays with ``valid_sampler`` (Q_valid), and the listener that
    fills the archive from finished episodes."""

    def __init__(self, valid_sampler, p: float = REPLAY_PROBABILITY, capacity: int = ARCHIVE_CAPACITY,
                 admission: str = "paper", mixing: str = "bernoulli", device: torch.device | str | None = None,
                 replay_from: str | None = None):
        if admission not in ADMISSIONS:
            raise ValueError(f"admission must be one of {ADMISSIONS}, got {admission!r}")
        if replay_from is None:
            replay_from = "closest" if admission == "release" else "spawn"
        if replay_from not in REPLAY_FROM:
            raise ValueError(f"replay_from must be one of {REPLAY_FROM}, got {replay_from!r}")
        self.replay_from = replay_from
        if mixing not in MIXINGS:
            raise ValueError(f"mixing must be one of {MIXINGS}, got {mixing!r}")
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"p must be in [0, 1], got {p}")
        self.valid_sampler, self.p, self.admission, self.mixing = valid_sampler, float(p), admission, mixing
        self.device = torch.device(device if device is not None else getattr(valid_sampler, "device", "cpu"))
        self.archive = TaskArchive(capacity, self.device)
        self.last_from_archive = torch.zeros(0, dtype=torch.bool, device=self.device)

    def sample(self, num_envs: int, generator: torch.Generator | None = None) -> TaskBatch:
        tasks = self.valid_sampler.sample(num_envs, generator)
        from_archive = torch.zeros(num_envs, dtype=torch.bool, device=self.device)
        if len(self.archive) > 0:  # an empty archive gives all Q_valid
            if self.mixing == "bernoulli":
                from_archive = torch.rand(num_envs, generator=generator, device=self.device) < self.p
            else:  # release: num_cl = E - int(E * prob_random) leading envs, prob_random = 1 - p
                num_replay = num_envs - int(num_envs * (1 - self.p))
                from_archive = torch.arange(num_envs, device=self.device) < num_replay
            # draw a replay for every env and pick row-wise: no loop, no host sync
            tasks = tasks.where(from_archive, self.archive.sample(num_envs, generator))
        self.last_from_archive = from_archive
        return tasks

    def candidates(self, episode: dict) -> TaskBatch:
        """Rows of a finished-episode dict (the env's ``info["episode"]``) the criterion admits,
        before the validity, feasibility and duplicate filters."""
        done, tasks = episode["done"], episode["tasks"]
        if self.admission == "paper":  # Eq. 5: episodic capture return 0
            keep = done & ~episode["captured"]
        else:
            d = episode["min_distance"]
            low, high = THRESHOLD_MIN * RELEASE_TARGET_CATCH_RADIUS, THRESHOLD_MAX * RELEASE_TARGET_CATCH_RADIUS
            keep = done & (d > low) & (d <= high)
        if self.replay_from == "closest":
            if "closest_drone_pos" not in episode:
                raise KeyError("replay_from='closest' needs the episode's closest_drone_pos and closest_evader_pos "
                               "(PursuitEvasionEnv's info['episode'] has them)")
            tasks = replace(tasks, drone_pos=episode["closest_drone_pos"].to(tasks.drone_pos.dtype),
                            evader_pos=episode["closest_evader_pos"].to(tasks.evader_pos.dtype))
        return tasks[keep]

    def observe(self, episode: dict, generator: torch.Generator | None = None) -> int:
        """Admit what the criterion selects from ``episode``; return the number of rows stored."""
        rows = self.candidates(episode)
        if rows.num_envs == 0:
            return 0
        rows = rows[valid_rows(rows) & is_feasible(rows)]
        if self.admission == "release" and len(self.archive) > 0 and rows.num_envs > 0:
            gap = torch.cdist(release_key(rows), release_key(self.archive.rows), p=float("inf"))
            rows = rows[~(gap <= DUPLICATE_TOLERANCE).any(1)]
        return self.archive.admit(rows, generator) if rows.num_envs > 0 else 0

    def on_phase_advance(self, mode: str | None = None) -> None:
        """The intrinsic phase advanced: "paper" empties the archive (its rows were hard at the old
        parameters), "release" keeps it. ``None``: this generator's admission mode."""
        if (mode or self.admission) == "paper":
            self.archive.clear()

    def stats(self) -> dict:
        share = self.last_from_archive.float().mean().item() if self.last_from_archive.numel() else 0.0
        return {"archive_size": len(self.archive), "archive_share": share}

    def state_dict(self) -> dict:
        return {"archive": self.archive.state_dict(), "last_from_archive": self.last_from_archive.clone()}

    def load_state_dict(self, d: dict) -> None:
        self.archive.load_state_dict(d["archive"])
        self.last_from_archive = d["last_from_archive"].to(self.device).clone()
