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

Which archive row a replay draws, ``archive_score`` (beyond the paper and the release):
  * ``"none"`` (default, both): uniform with replacement, the paper's and the release's draw;
  * ``"learnability"``: prioritised replay as in PLR / ACCEL (curriculum-spec.md section 4),
    P_i = (1 - rho) h_i^(1/beta) / sum_j h_j^(1/beta) + rho (c - C_i) / sum_j (c - C_j), with the
    SFL score of a binary outcome, S_i = p_i (1 - p_i), p_i = (k_i + 1) / (n_i + 2) (a Beta(1, 1)
    prior: a new row scores 0.25, the maximum), h_i = 1 / rank(S_i) (rank 1 the highest score; tied
    scores share the best rank), c the episodes finished so far and C_i the episode count when row
    i was last taken by an env (or admitted). The staleness term is uniform while every row is fresh.
  Either way every row keeps n_i (episodes that replayed it) and k_i (those captured), so a run may
  switch to "learnability" on a resume with its statistics already gathered. The env samples its
  next tasks before the trainer hands it the episodes that just finished, so a draw sees the
  outcomes up to the previous episode end. A row is known by an id that never repeats: an evicted or
  cleared row's statistics go with it, and a replay of a row evicted since it was drawn counts nowhere.
"""
from __future__ import annotations

from dataclasses import dataclass, fields, replace

import torch

from dualcl.env.feasibility import is_feasible
from dualcl.env.task import TaskBatch, TaskSampler
from dualcl.sim.geometry import DRONE_COLLISION_RADIUS, LOW_HEIGHT, Arena, cylinder_surface_distance

ADMISSIONS = ("paper", "release")
MIXINGS = ("bernoulli", "split")
REPLAY_FROM = ("spawn", "closest")
ARCHIVE_CAPACITY = 2000  # release, hard-coded
REPLAY_PROBABILITY = 0.7  # p: paper; release 1 - prob_random with prob_random = 0.3 before its clean-up
RELEASE_TARGET_CATCH_RADIUS = 0.12  # d_c* of the admission band, whatever the phase
THRESHOLD_MIN, THRESHOLD_MAX = 1.0, 100.0  # band (THRESHOLD_MIN d_c*, THRESHOLD_MAX d_c*]
DUPLICATE_TOLERANCE = 0.1  # L-inf distance under which a candidate repeats an archive row
ARCHIVE_SCORES = ("none", "learnability")
# Robust PLR (dcd mg_60b_uni_robust_plr.json @d4ff84e, arguments.py @44240b2) and ACCEL
# (mg_60b_uni_accel_empty.json @5b55ea0): rank temperature beta 0.3, staleness coefficient rho 0.3
# (curriculum-spec.md section 4, its table)
ARCHIVE_BETA = 0.3
ARCHIVE_RHO = 0.3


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


#: per-row statistics of a TaskArchive, int64 [len]: a row's id (ascending, never reused), its
#: replays n_i, the captured ones k_i, and C_i, the episode clock when an env last took it (or at admission)
ROW_STATS = ("row_id", "replays", "captures", "last_sampled")


class TaskArchive:
    """Q_active: at most ``capacity`` task rows, sampled uniformly with replacement (or by
    :meth:`learnability_weights`), each with its replay statistics (ROW_STATS)."""

    def __init__(self, capacity: int = ARCHIVE_CAPACITY, device: torch.device | str = "cpu"):
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity, self.device = capacity, torch.device(device)
        self.next_id = 0  # the id the next admitted row gets
        self.clock = torch.zeros((), dtype=torch.long, device=self.device)  # c: episodes finished
        self.clear()

    def __len__(self) -> int:
        return self.rows.num_envs

    def clear(self) -> None:
        """Empty the archive and its rows' statistics (ids are not reused; the clock runs on)."""
        self.rows = TaskBatch.empty(0, device=self.device)
        for name in ROW_STATS:
            setattr(self, name, torch.zeros(0, dtype=torch.long, device=self.device))

    def _select(self, index: torch.Tensor) -> None:
        self.rows = self.rows[index]
        for name in ROW_STATS:
            setattr(self, name, getattr(self, name)[index])

    def admit(self, rows: TaskBatch, generator: torch.Generator | None = None) -> int:
        """Add ``rows``; return how many were stored. Never more than ``capacity`` rows are kept:
        with n_new <= capacity all new rows stay and uniformly random old rows leave; a bigger
        batch is cut to a uniform random subset of itself that replaces everything. New rows get
        fresh ids, n = k = 0 and C = the clock; evicted rows take their statistics with them."""
        rows, n_new, n_old = rows.to(self.device), rows.num_envs, len(self)
        if n_new > self.capacity:
            rows = rows[torch.randperm(n_new, generator=generator, device=self.device)[:self.capacity]]
            n_new = self.capacity
            self._select(torch.zeros(0, dtype=torch.long, device=self.device))
        else:
            n_keep = min(n_old, self.capacity - n_new)
            if n_keep < n_old:  # survivors keep their order, so admission order (and ids) ascend
                self._select(torch.randperm(n_old, generator=generator, device=self.device)[:n_keep].sort().values)
        self.rows = TaskBatch.cat([self.rows, rows])
        zeros = torch.zeros(n_new, dtype=torch.long, device=self.device)
        new = {"row_id": torch.arange(self.next_id, self.next_id + n_new, device=self.device), "replays": zeros,
               "captures": zeros, "last_sampled": zeros + self.clock}
        for name in ROW_STATS:
            setattr(self, name, torch.cat([getattr(self, name), new[name]]))
        self.next_id += n_new
        return n_new

    def draw(self, n: int, generator: torch.Generator | None = None,
             weights: torch.Tensor | None = None) -> torch.Tensor:
        """``n`` row indices with replacement: uniform (``weights`` None), or by ``weights`` [len]."""
        if len(self) == 0:
            raise ValueError("cannot sample from an empty TaskArchive")
        if weights is None:
            return torch.randint(len(self), (n,), generator=generator, device=self.device)
        return torch.multinomial(weights, n, replacement=True, generator=generator)

    def sample(self, n: int, generator: torch.Generator | None = None) -> TaskBatch:
        """``n`` rows drawn uniformly with replacement (copies: the archive is never aliased)."""
        return self.rows[self.draw(n, generator)]

    def positions(self, ids: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(index, found) of row ids [K] (-1: no row): where each id sits now, and whether it is
        still here (an evicted row's, or -1, is not). Ids ascend, so a binary search finds them."""
        if len(self) == 0:
            return torch.zeros_like(ids), torch.zeros_like(ids, dtype=torch.bool)
        index = torch.searchsorted(self.row_id, ids).clamp_(max=len(self) - 1)
        return index, (self.row_id[index] == ids) & (ids >= 0)

    def record(self, ids: torch.Tensor, captured: torch.Tensor) -> None:
        """Finished replays of rows ``ids`` [K] (-1: a Q_valid task, skipped), ``captured`` [K]:
        n_i += 1, k_i += captured. No host sync."""
        index, found = self.positions(ids)
        if len(self) > 0 and ids.numel() > 0:
            self.replays.scatter_add_(0, index, found.long())
            self.captures.scatter_add_(0, index, (found & captured.to(self.device)).long())

    def stamp(self, ids: torch.Tensor) -> None:
        """Envs took rows ``ids`` [K] (-1 skipped) at the current clock: C_i = c."""
        index, found = self.positions(ids)
        if len(self) > 0 and ids.numel() > 0:  # the clock never runs back: max() sets C_i = c
            self.last_sampled.scatter_reduce_(0, index, torch.where(found, self.clock, 0), reduce="amax")

    def learnability(self) -> torch.Tensor:
        """S_i = p_i (1 - p_i), p_i = (k_i + 1) / (n_i + 2), float64 [len], as (k + 1)(n - k + 1) / (n + 2)^2
        from exact integers: equal rationals give equal floats (p and 1 - p tie exactly)."""
        n, k = self.replays, self.captures
        return ((k + 1) * (n - k + 1)).double() / ((n + 2) ** 2).double()

    def learnability_weights(self, beta: float = ARCHIVE_BETA, rho: float = ARCHIVE_RHO) -> torch.Tensor:
        """P_i = (1 - rho) h_i^(1/beta) / sum h^(1/beta) + rho (c - C_i) / sum (c - C_j), float64 [len];
        h_i = 1 / rank(S_i), rank 1 the highest; tied scores share the best (competition) rank
        (dcd / jaxued break ties by argsort position; binary-outcome scores tie by the hundred, and
        position would hand one of them most of the weight). The staleness term is uniform when
        every row was taken at the current clock."""
        score = self.learnability()
        rank = torch.searchsorted((-score).sort().values, -score, side="left") + 1  # 1 + #{j: S_j > S_i}
        h = rank.double() ** (-1.0 / beta)
        stale = (self.clock - self.last_sampled).double()
        total = stale.sum()
        stale = torch.where(total > 0, stale / total.clamp(min=1.0), torch.full_like(stale, 1.0 / len(self)))
        return (1 - rho) * h / h.sum() + rho * stale

    def state_dict(self) -> dict:
        """The rows as plain tensors (readable with torch.load(weights_only=True)), and under
        "stats" their ROW_STATS, the next id and the clock."""
        d = {f.name: getattr(self.rows, f.name).clone() for f in fields(TaskBatch)}
        d["stats"] = {**{name: getattr(self, name).clone() for name in ROW_STATS},
                      "next_id": torch.tensor(self.next_id), "clock": self.clock.clone()}
        return d

    def load_state_dict(self, d: dict) -> None:
        """Also a state dict without "stats" (saved before they existed): rows get ids 0, 1, ...,
        n = k = 0 and C = 0, and the clock starts at 0."""
        rows = TaskBatch(**{f.name: d[f.name] for f in fields(TaskBatch)}).to(self.device)
        if rows.num_envs > self.capacity:
            raise ValueError(f"checkpoint archive holds {rows.num_envs} rows, capacity is {self.capacity}")
        self.rows = rows.clone()
        n = rows.num_envs
        stats = d.get("stats", {"row_id": torch.arange(n), "next_id": torch.tensor(n)})
        for name in ROW_STATS:
            value = stats.get(name, torch.zeros(n, dtype=torch.long))
            if value.shape != (n,):
                raise ValueError(f"checkpoint archive stats {name!r} have shape {tuple(value.shape)}, rows {n}")
            setattr(self, name, value.to(self.device, torch.long).clone())
        self.next_id = int(stats["next_id"])
        self.clock = stats.get("clock", torch.zeros((), dtype=torch.long)).to(self.device, torch.long).clone()


@dataclass(frozen=True)
class ExternalOptions:
    """The run config's fields (``curriculum.*``, flat in the YAML) that the external side of a
    curriculum reads (kinds external and dualcl): the archive's replay share, size, admission and
    mixing, what a row replays from and how a replay picks its row. Defaults: those of
    dualcl.train.config.CurriculumConfig (a test holds them equal)."""

    p: float = REPLAY_PROBABILITY
    capacity: int = ARCHIVE_CAPACITY
    admission: str | None = None  # paper | release; None: the mode's
    mixing: str | None = None  # bernoulli | split; None: the mode's
    replay_from: str | None = None  # spawn | closest; None: the admission's
    archive_score: str = "none"
    archive_beta: float = ARCHIVE_BETA
    archive_rho: float = ARCHIVE_RHO

    def external_generator(self, valid_sampler: TaskSampler, default_admission: str, default_mixing: str,
                           device: torch.device | str | None = None) -> "ExternalGenerator":
        """The generator of these options over Q_valid ``valid_sampler``; the defaults: the mode's."""
        return ExternalGenerator(valid_sampler, self.p, self.capacity, self.admission or default_admission,
                                 self.mixing or default_mixing, device, self.replay_from, self.archive_score,
                                 self.archive_beta, self.archive_rho)


class ExternalGenerator:
    """Task sampler mixing archive replays with ``valid_sampler`` (Q_valid), and the listener that
    fills the archive from finished episodes.

    Which row each env runs: :meth:`sample` keeps its draw's row ids (-1: Q_valid), ``drawn``. The
    env takes them in the envs that finished (``_auto_reset``), or in all (``reset``), then the
    trainer hands the finished episodes to :meth:`observe`: those envs ran ``running``, whose rows
    count the episodes (n_i, k_i), and the finished envs now run ``drawn``. A draw that no
    observe followed was a whole reset: the next :meth:`sample` first makes it ``running``."""

    def __init__(self, valid_sampler: TaskSampler, p: float = REPLAY_PROBABILITY, capacity: int = ARCHIVE_CAPACITY,
                 admission: str = "paper", mixing: str = "bernoulli", device: torch.device | str | None = None,
                 replay_from: str | None = None, archive_score: str = "none", archive_beta: float = ARCHIVE_BETA,
                 archive_rho: float = ARCHIVE_RHO):
        if archive_score not in ARCHIVE_SCORES:
            raise ValueError(f"archive_score must be one of {ARCHIVE_SCORES}, got {archive_score!r}")
        if not archive_beta > 0:
            raise ValueError(f"archive_beta must be > 0, got {archive_beta}")
        if not 0.0 <= archive_rho <= 1.0:
            raise ValueError(f"archive_rho must be in [0, 1], got {archive_rho}")
        self.archive_score, self.archive_beta, self.archive_rho = archive_score, float(archive_beta), float(archive_rho)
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
        no_rows = torch.zeros(0, dtype=torch.long, device=self.device)
        self.drawn, self.running = no_rows, no_rows.clone()  # row ids [E] (-1: Q_valid)
        self.drawn_pending = False  # no observe has followed the last draw yet

    def replay_weights(self) -> torch.Tensor | None:
        """The archive rows' replay probabilities [len] (None: uniform, ``archive_score="none"``)."""
        if self.archive_score == "none":
            return None
        return self.archive.learnability_weights(self.archive_beta, self.archive_rho)

    def sample(self, num_envs: int, generator: torch.Generator | None = None) -> TaskBatch:
        if self.drawn_pending and self.drawn.numel() == num_envs:  # unobserved: a whole reset took it
            self._take(torch.ones(num_envs, dtype=torch.bool, device=self.device))
        tasks = self.valid_sampler.sample(num_envs, generator)
        from_archive = torch.zeros(num_envs, dtype=torch.bool, device=self.device)
        drawn = torch.full((num_envs,), -1, dtype=torch.long, device=self.device)
        if len(self.archive) > 0:  # an empty archive gives all Q_valid
            if self.mixing == "bernoulli":
                from_archive = torch.rand(num_envs, generator=generator, device=self.device) < self.p
            else:  # release: num_cl = E - int(E * prob_random) leading envs, prob_random = 1 - p
                num_replay = num_envs - int(num_envs * (1 - self.p))
                from_archive = torch.arange(num_envs, device=self.device) < num_replay
            # draw a replay for every env and pick row-wise: no loop, no host sync
            index = self.archive.draw(num_envs, generator, self.replay_weights())
            tasks = tasks.where(from_archive, self.archive.rows[index])
            drawn = torch.where(from_archive, self.archive.row_id[index], drawn)
        self.last_from_archive = from_archive
        self.drawn, self.drawn_pending = drawn, True
        return tasks

    def _take(self, done: torch.Tensor) -> None:
        """Envs ``done`` [E] start the last draw's tasks: they run those rows from now (C_i = c)."""
        if not self.drawn_pending or self.drawn.numel() != done.numel():  # no draw for them: unknown
            self.running = torch.where(done, -1, self._running(done.numel()))
        else:
            self.running = torch.where(done, self.drawn, self._running(done.numel()))
            self.archive.stamp(torch.where(done, self.drawn, -1))
        self.drawn_pending = False

    def _running(self, num_envs: int) -> torch.Tensor:
        if self.running.numel() != num_envs:  # (episodes of another batch size: rows unknown)
            return torch.full((num_envs,), -1, dtype=torch.long, device=self.device)
        return self.running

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
        """Count the finished replays in their rows' statistics (n_i, k_i, from ``episode["captured"]``),
        advance the clock by the finished episodes, let the finished envs run the last draw's rows,
        then admit what the criterion selects from ``episode``; return the number of rows stored.
        (Statistics first: the rows admitted here may evict the rows those episodes replayed.)"""
        done = episode["done"].to(self.device)
        self.archive.record(torch.where(done, self._running(done.numel()), -1), episode["captured"])
        self.archive.clock = self.archive.clock + done.sum()
        self._take(done)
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
        return {"archive": self.archive.state_dict(), "last_from_archive": self.last_from_archive.clone(),
                "drawn": self.drawn.clone(), "running": self.running.clone(),
                "drawn_pending": torch.tensor(self.drawn_pending)}

    def load_state_dict(self, d: dict) -> None:
        """Also one saved before the replay statistics: no env's row is known (its next finished
        episodes count nowhere), the archive's statistics start at zero."""
        self.archive.load_state_dict(d["archive"])
        self.last_from_archive = d["last_from_archive"].to(self.device).clone()
        none = torch.zeros(0, dtype=torch.long)
        self.drawn = d.get("drawn", none).to(self.device, torch.long).clone()
        self.running = d.get("running", none).to(self.device, torch.long).clone()
        self.drawn_pending = bool(d.get("drawn_pending", False))
