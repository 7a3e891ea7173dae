"""The batched multi-UAV pursuit-evasion environment.

Every parallel copy is reset from an explicit task (a row of a :class:`TaskBatch`); the
environment never chooses tasks itself. With a ``task_sampler`` it resets finished copies
automatically from that sampler (a training distribution, a test scenario, a curriculum);
without one it replays the tasks it was last reset with.

Per step: the four drones advance through the Crazyflie model (dualcl.sim.dynamics), landed
drones rest on the floor, obstacles are solid (the drone's collision cylinder against them), the
drones are solid against each other and the arena wall is open (``release`` world profile) or
the drones are points, pass through each other and the wall is solid (``paper``); the evader
moves at its constant speed along its law's direction (dualcl.sim.evader). Capture and collision
are judged on the new positions. The world profile (dualcl.env.profiles) sets every difference.

Units and frames: SI, world frame z up, arena axis on z; quaternions (w, x, y, z) body -> world;
angular velocity in the body frame. Observation layouts: :data:`OBS_LAYOUT`, :data:`STATE_LAYOUT`.

Sim-to-real switches (``WorldConfig`` mass_scale, thrust_scale, rotor_tau_scale, action_latency,
pos_noise, vel_noise; all off by default, and then nothing below draws or costs anything): the
body perturbations are drawn per drone, the latency per env, at every reset from the env's
generator (so ``reset(seed=...)`` replays them); a drone starts trimmed for the nominal body
(hover throttle of the nominal mass). With latency k the action of step t acts at step t + k; the
first k steps of an episode apply the nominal hover command (zero rates, hover thrust). The noise
is drawn every step and enters the observation only (every column derived from the drones'
positions / velocities, through the same feature function); the critic's state stays exact.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, fields

import numpy as np
import torch

from dualcl.env.profiles import PROFILE_REWARDS, WorldConfig
from dualcl.env.spaces import Box
from dualcl.env.task import TaskBatch
from dualcl.sim.crazyflie import CrazyflieParams
from dualcl.sim.dynamics import DT, CrazyflieDynamics, DroneComponents, DroneState
from dualcl.sim.evader import EVADER_LAW_FUNCTIONS, MIN_DISTANCE
from dualcl.sim.geometry import (DRONE_COLLISION_RADIUS, MAX_OBSTACLES, NUM_DRONES, Arena,
                                 confine_components, inflate_slots, obstacle_slots, separate_drones,
                                 surface_gap_components)
from dualcl.sim.vec import pack, quat_axes, unpack


DISTANCE_SHAPING_KINDS = ("drone", "team")


@dataclass
class RewardConfig:
    """The paper's rewards are on; the release's two penalties are on in the ``release`` world
    profile and off in ``paper`` (None = the profile's choice); distance shaping is off."""

    capture: float = 10.0  # to every drone, on each step where any drone is within d_c
    collision: float = -1.0  # to a drone within d_col of an obstacle surface
    speed_penalty: bool | None = None  # release: -100 per step when a drone flies faster than v_p
    speed_penalty_value: float = -100.0
    # what the speed penalty reads: "measured" (the release: the speed after the physics' clamp to
    # v_p, so it only catches what the clamp lets through: float rounding there, nothing here) or
    # "asked" (the speed the dynamics asked for before the clamp: punishes pushing against v_p)
    speed_penalty_reads: str | None = None
    # release: -100 per step beyond the wall and -100 above the ceiling (open arena); with a
    # solid arena, -100 per step when the wall or ceiling pushes the drone back
    out_of_arena_penalty: bool | None = None
    out_of_arena_value: float = -100.0
    distance_shaping: bool = False  # a distance reward per step (distance_shaping_kind says which)
    distance_weight: float = 1.0
    # "drone": -weight * each drone's own distance to the evader; "team" (the release's first
    # stages): -weight * the team's smallest distance, to every drone, while it is above d_c
    distance_shaping_kind: str = "drone"


@dataclass
class EnvConfig:
    episode_length: int = 800  # T, steps; no early termination on capture
    dt: float = DT  # s per step and action
    world: WorldConfig = field(default_factory=WorldConfig)  # profile "release" (default) or "paper"
    max_speed: float = 1.0  # v_p, hard limit on drone speed [m/s]
    collision_radius: float = DRONE_COLLISION_RADIUS  # d_col [m]
    arena: Arena = field(default_factory=Arena)
    rewards: RewardConfig = field(default_factory=RewardConfig)
    check_actions: bool = True  # raise on NaN/inf actions (one host sync per step)

    def __post_init__(self):
        # every field the profile sets is filled in here, so the config says what ran
        if isinstance(self.world, str):
            self.world = WorldConfig(self.world)
        # the control period is EnvConfig.dt or world.dt (reachable from training configs and
        # --world), whichever was set away from the default; both set, they must agree
        if self.world.dt != DT and self.dt != DT and self.world.dt != self.dt:
            raise ValueError(f"dt = {self.dt} and world.dt = {self.world.dt} disagree: set one")
        dt = self.world.dt if self.world.dt != DT else self.dt
        self.world = dataclasses.replace(self.world, dt=dt).resolved()
        self.dt = dt
        switches = PROFILE_REWARDS[self.world.profile]
        if self.rewards.distance_shaping_kind not in DISTANCE_SHAPING_KINDS:
            raise ValueError(f"rewards.distance_shaping_kind must be one of {DISTANCE_SHAPING_KINDS}, "
                             f"got {self.rewards.distance_shaping_kind!r}")
        if self.rewards.speed_penalty_reads not in (None, "asked", "measured"):
            raise ValueError(f"rewards.speed_penalty_reads must be 'asked' or 'measured', "
                             f"got {self.rewards.speed_penalty_reads!r}")
        self.rewards = type(self.rewards)(**{**self.rewards.__dict__, **{
            k: v for k, v in switches.items() if getattr(self.rewards, k) is None}})
        if self.episode_length < 1:
            raise ValueError(f"episode_length must be >= 1, got {self.episode_length}")
        if not self.dt > 0:
            raise ValueError(f"dt must be > 0, got {self.dt}")
        if not self.collision_radius > 0:
            raise ValueError(f"collision_radius must be > 0, got {self.collision_radius}")


def _layout(parts: list[tuple[str, int]]) -> dict[str, slice]:
    out, i = {}, 0
    for name, n in parts:
        out[name] = slice(i, i + n)
        i += n
    return out


OWN_STATE = [("pos", 3), ("quat", 4), ("vel", 3), ("ang_vel_body", 3), ("heading", 3), ("up", 3),
             ("throttle", 4)]
OWN_STATE_DIM = sum(n for _, n in OWN_STATE)  # 23
OBSTACLE_FEATURES = 5  # per slot: dx, dy (axis relative to the drone), height, radius, active
#: Observation of drone i, in this order. Inactive obstacle slots are all zeros.
OBS_LAYOUT = _layout(OWN_STATE + [
    ("evader_rel_pos", 3),  # x_e - x_i
    ("evader_rel_vel", 3),  # v_e - v_i
    ("others_rel_pos", 3 * (NUM_DRONES - 1)),  # x_j - x_i for j != i, increasing j
    ("evader_pos", 3), ("evader_vel", 3), ("time_fraction", 1),  # t / T
    ("obstacles", OBSTACLE_FEATURES * MAX_OBSTACLES),
])
OBS_DIM = max(s.stop for s in OBS_LAYOUT.values())  # 70
#: Centralised state for the critic: every drone's own state, evader, time, obstacles (absolute).
STATE_LAYOUT = _layout([("drones", OWN_STATE_DIM * NUM_DRONES), ("evader_pos", 3),
                        ("evader_vel", 3), ("time_fraction", 1),
                        ("obstacles", OBSTACLE_FEATURES * MAX_OBSTACLES)])  # x, y, height, radius, active
STATE_DIM = max(s.stop for s in STATE_LAYOUT.values())  # 124


@dataclass
class StepOutput:
    obs: torch.Tensor  # [E, N, OBS_DIM]
    state: torch.Tensor  # [E, STATE_DIM]
    reward: torch.Tensor  # [E, N]
    done: torch.Tensor  # [E] bool; True on the last step (t = T) of an episode; = terminated | truncated
    info: dict  # per-step flags; "episode" (finished episodes' stats) and "final_obs"/"final_state" when any done
    # Gymnasium's split of done: episodes never end early (a capture does not end one), so
    # terminated is all False and truncated is the time limit (t = T), equal to done
    terminated: torch.Tensor | None = None  # [E] bool
    truncated: torch.Tensor | None = None  # [E] bool


def move_evader(evader: tuple, direction: tuple, speed, dt: float, arena: Arena, slots_e) -> tuple[tuple, tuple]:
    """The evader's move over ``dt`` s: ``speed`` along its law's unit ``direction``, its height kept
    off floor and ceiling, pushed out of obstacles and inside the arena. Components (x, y, z) [E]
    in; returns (new position, velocity = displacement / dt). The env's step and the flight
    runner's virtual evader (dualcl.deploy.observe) both move it with this."""
    step = speed * dt
    ex, ey, ez = (c + step * u for c, u in zip(evader, direction))
    ez = ez.clamp(MIN_DISTANCE, arena.height - MIN_DISTANCE)
    zero = torch.zeros_like(ex)
    new, _, _ = confine_components((ex, ey, ez), (zero, zero, zero), arena, slots_e)
    return new, tuple((n - o) / dt for n, o in zip(new, evader))


class PursuitEvasionEnv:
    """``num_envs`` copies of the 4-drone pursuit-evasion task, stepped together.

    Internally the state is kept as component arrays (dualcl.sim.vec); ``drones``, ``evader_pos``
    and ``evader_vel`` give it batch-first.
    """

    def __init__(self, num_envs: int, config: EnvConfig | None = None, device: str | torch.device = "cpu",
                 task_sampler=None, seed: int = 0, params: CrazyflieParams = CrazyflieParams()):
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.num_envs, self.num_drones = num_envs, NUM_DRONES
        self.config = config or EnvConfig()
        self.device = torch.device(device)
        self.arena = self.config.arena
        w = self.world = self.config.world
        self.dynamics = CrazyflieDynamics(params, dt=self.config.dt, substeps=w.substeps,
                                          max_speed=self.config.max_speed, device=self.device,
                                          body_mass=w.body_mass, body_arm_length=w.body_arm_length,
                                          angular_damping=w.angular_damping, clip_actions=w.clip_actions,
                                          downwash=w.downwash)
        self._evader_law = EVADER_LAW_FUNCTIONS[w.evader_law]
        self.task_sampler = task_sampler
        # the env's only source of randomness (the physics is deterministic): the task sampler and
        # the automatic resets draw from it; reset(seed=...) reseeds it
        self.generator = torch.Generator(device=self.device).manual_seed(seed)
        self.dtype = torch.float32  # of the whole state; actions are cast to it
        N = NUM_DRONES
        # others[i] = the other drones of drone i, in increasing order: [N, N-1].
        self._others = torch.tensor([[j for j in range(N) if j != i] for i in range(N)], device=self.device)
        self.tasks: TaskBatch | None = None
        self._step_fn = self._advance  # replaced by a compiled version in compile()
        # sim-to-real switches (module docstring); each adds its per-env state only when on
        self._perturb = None  # (mass scale, thrust scale, rotor lag per substep) [E, N] each
        self._latency_max = w.action_latency[1]
        self._noisy = w.pos_noise > 0 or w.vel_noise > 0
        self._dr_fields = (("_perturb",) if w.randomises_body else ()) + (
            ("_cmd_buf", "_latency") if self._latency_max else ())

    # ------------------------------------------------------------------ public API
    @property
    def drones(self) -> DroneState:
        return self._drones.packed()

    @property
    def evader_pos(self) -> torch.Tensor:
        return pack(self._evader)

    @property
    def evader_vel(self) -> torch.Tensor:
        return pack(self._evader_vel)

    def compile(self, **kwargs) -> "PursuitEvasionEnv":
        """Use torch.compile for the tensor part of step() (opt-in speed path)."""
        self._step_fn = torch.compile(self._advance, **kwargs)
        return self

    # ------------------------------------------------------------------ spaces
    # Bounds that the simulation guarantees (up to float32 rounding, which Box.contains allows),
    # for tasks whose obstacles lie inside the arena (disc within the wall, height <= arena
    # height: every sampler, the plus-cell layouts and the built-in scenarios; TaskBatch itself
    # does not enforce it). Infinite where nothing bounds the value.
    def _drone_speed_bound(self) -> float:
        """The dynamics clamp each drone's speed to v_p; with drone contact an inelastic push can
        pass speed from one drone to another (a pair's kinetic energy never grows), so a drone
        can hold at most all N drones' energy: speed <= sqrt(N) v_p."""
        v = self.config.max_speed
        return v * math.sqrt(self.num_drones) if self.world.drone_contact else v

    def _drone_reach(self) -> tuple[float, float]:
        """(|x|, |y| bound, z upper bound) of a drone's position. Solid arena: the wall and the
        ceiling hold it, except on top of an obstacle as tall as the arena (its centre then sits
        half a body height above). Open arena (release): nothing holds it, so the bound is how
        far it can get in one episode: T dt at twice its speed bound (the spare half covers what
        obstacle push-outs and drone contacts add) beyond the arena."""
        R, H = self.arena.radius, self.arena.height
        if self.world.solid_arena:
            return R, H + self.world.drone_half_height
        margin = 2 * self._drone_speed_bound() * self.config.episode_length * self.config.dt
        return R + margin, H + margin

    def _own_bounds(self) -> list[tuple[float, float]]:
        P, Z = self._drone_reach()
        v, inf = self._drone_speed_bound(), math.inf
        b = {"pos": [(-P, P), (-P, P), (0.0, Z)],  # z >= 0: a spawn may sit on the floor
             "quat": [(-1.0, 1.0)] * 4,
             "vel": [(-v, v)] * 3,
             "ang_vel_body": [(-inf, inf)] * 3,  # no hard limit on body rates
             "heading": [(-1.0, 1.0)] * 3, "up": [(-1.0, 1.0)] * 3,  # unit vectors
             "throttle": [(0.0, 1.0)] * 4}
        return [x for name, _ in OWN_STATE for x in b[name]]

    def _space(self, bounds: list[tuple[float, float]], batch: tuple[int, ...]) -> Box:
        low, high = torch.tensor(bounds, dtype=self.dtype, device=self.device).T
        shape = batch + (len(bounds),)
        return Box(low.expand(shape), high.expand(shape), shape, self.dtype)

    @property
    def observation_space(self) -> Box:
        """Box of ``obs`` [num_envs, num_drones, OBS_DIM] (see :data:`OBS_LAYOUT`).

        Own state: position within the arena (:meth:`_drone_reach`: the arena radius, plus in an
        open arena the distance a drone can fly in an episode), quaternion, heading and up
        components in [-1, 1], velocity components within the speed bound (v_p; sqrt(N) v_p with
        drone contact, :meth:`_drone_speed_bound`), body rates unbounded (no hard limit),
        throttles in [0, 1]. The evader stays inside the arena (its wall is always solid); its
        velocity is unbounded: its speed is per task and the env accepts any, and push-outs of
        obstacles move it further than its speed. Time fraction in [0, 1]. Obstacle slots: axis
        offsets within arena radius + drone reach, height in [0, arena height], radius in
        [0, arena radius], active in {0, 1}; an inactive slot is all zeros (inside these ranges).
        """
        R, H = self.arena.radius, self.arena.height
        P, Z = self._drone_reach()
        inf = math.inf
        rel_xy = R + P  # evader or obstacle axis (inside the arena) minus a drone's position
        b = self._own_bounds()
        b += [(-rel_xy, rel_xy), (-rel_xy, rel_xy), (-Z, H)]  # evader_rel_pos
        b += [(-inf, inf)] * 3  # evader_rel_vel
        b += [(-2 * P, 2 * P), (-2 * P, 2 * P), (-Z, Z)] * (self.num_drones - 1)  # others_rel_pos
        b += self._evader_bounds()
        b += [(-rel_xy, rel_xy), (-rel_xy, rel_xy), (0.0, H), (0.0, R), (0.0, 1.0)] * MAX_OBSTACLES
        return self._space(b, (self.num_envs, self.num_drones))

    @property
    def state_space(self) -> Box:
        """Box of ``state`` [num_envs, STATE_DIM] (see :data:`STATE_LAYOUT`); the same bounds as
        :attr:`observation_space`, obstacles absolute (axis within the arena)."""
        R, H = self.arena.radius, self.arena.height
        b = self._own_bounds() * self.num_drones + self._evader_bounds()
        b += [(-R, R), (-R, R), (0.0, H), (0.0, R), (0.0, 1.0)] * MAX_OBSTACLES
        return self._space(b, (self.num_envs,))

    def _evader_bounds(self) -> list[tuple[float, float]]:
        """evader_pos, evader_vel, time_fraction."""
        R, H, inf = self.arena.radius, self.arena.height, math.inf
        return [(-R, R), (-R, R), (0.0, H)] + [(-inf, inf)] * 3 + [(0.0, 1.0)]

    @property
    def action_space(self) -> Box:
        """Box of the actions [num_envs, num_drones, 4] (roll, pitch, yaw rate, thrust): [-1, 1].
        The ``paper`` world clips actions to it; the ``release`` world (``clip_actions`` False)
        accepts values outside it too (rates scale on past pi rad/s, thrust saturates at the
        rotors): [-1, 1] is there the nominal range, not a limit."""
        return self._space([(-1.0, 1.0)] * 4, (self.num_envs, self.num_drones))

    # ------------------------------------------------------------------ rendering
    def render(self, mode: str = "rgb_array", env_index: int = 0):
        """Top view of copy ``env_index`` now: arena, obstacles, drones and evader, as an
        [H, W, 3] uint8 RGB array (drawn by dualcl.eval.render, as the episode figures)."""
        if mode != "rgb_array":
            raise ValueError(f"render mode {mode!r} is not supported; the env renders 'rgb_array' only")
        if self.tasks is None:
            raise RuntimeError("call reset() before render()")
        if not 0 <= env_index < self.num_envs:
            raise IndexError(f"env_index {env_index} is outside 0..{self.num_envs - 1}")
        # lazy: dualcl.eval imports this module
        from dualcl.eval.render import top_view_image
        from dualcl.eval.rollout import Episode
        i, task = env_index, self.tasks[env_index]
        act = task.obstacle_active[0]
        obstacles = [(float(x), float(y), float(h), float(r)) for (x, y), h, r in
                     zip(task.obstacle_xy[0][act].tolist(), task.obstacle_height[0][act].tolist(),
                         task.obstacle_radius[0][act].tolist())]
        # a one-state episode record: the episode drawing shows it as markers at the current poses
        ep = Episode(self.drones.pos[i:i + 1].cpu().numpy(), self.evader_pos[i:i + 1].cpu().numpy(),
                     captured=False, capture_step=0, collisions=int(self.ep_collisions[i]),
                     min_distance=float(self.ep_min_distance[i]), obstacles=obstacles,
                     catch_radius=float(task.catch_radius[0]), evader_speed=float(task.evader_speed[0]),
                     dt=self.config.dt, arena_radius=self.arena.radius, arena_height=self.arena.height)
        t = int(self.t[i])
        return top_view_image(ep, title=f"env {i}  |  t = {t * self.config.dt:.2f} s (step {t})")

    def reset(self, tasks: TaskBatch | None = None, seed=None) -> tuple[torch.Tensor, torch.Tensor]:
        """Start every copy from ``tasks`` (or from the sampler). Returns (obs, state).

        ``seed`` (an int) first reseeds the env's generator, from which the task sampler and the
        automatic resets draw: as the physics is deterministic, that reseeds the whole env (the same
        seed and actions replay the same run). A sampler's own random state, if it keeps one (a
        curriculum's archive), is not the env's and is not reseeded.

        ``seed`` as a list of ``num_envs`` ints (per-env seeds, as Gymnasium's vector envs take
        them): copy i's task is drawn by the sampler from a generator seeded with seed[i] alone (so
        it does not depend on the other copies' seeds); the env's generator (automatic resets,
        randomisation draws) is seeded from the whole list. This draws one task at a time: meant
        for small batches and adapters, not the training loop.
        """
        per_env = None
        if seed is not None:
            per_env = self._per_env_seeds(seed)
            if per_env is None:
                self.generator.manual_seed(int(seed))
            else:
                mixed = np.random.SeedSequence(per_env).generate_state(2, np.uint32)
                self.generator.manual_seed(int(mixed[0]) << 31 ^ int(mixed[1]))
        if tasks is None:
            if self.task_sampler is None:
                raise ValueError("reset() needs a TaskBatch when the env has no task_sampler")
            if per_env is None:
                tasks = self.task_sampler.sample(self.num_envs, self.generator)
            else:
                tasks = TaskBatch.cat([self.task_sampler.sample(1, torch.Generator(self.device).manual_seed(s))
                                       for s in per_env])
        if not isinstance(tasks, TaskBatch):
            raise TypeError(f"reset() takes a TaskBatch, got {type(tasks).__name__}")
        tasks._require_tensors()  # a float catch_radius / evader_speed set on the batch: [E]; TypeError otherwise
        if tasks.num_envs != self.num_envs:
            raise ValueError(f"TaskBatch has {tasks.num_envs} tasks for {self.num_envs} envs")
        if tasks.num_drones != self.num_drones:
            raise ValueError(f"TaskBatch has {tasks.num_drones} drones per task, the env flies {self.num_drones}")
        if tasks.max_obstacles != MAX_OBSTACLES:
            raise ValueError(f"TaskBatch has {tasks.max_obstacles} obstacle slots, the observation has {MAX_OBSTACLES}")
        tasks = tasks.to(self.device).validate(self.arena, clearance=0.0).ignoring_inactive()
        self.tasks = tasks
        self._slots_drones = obstacle_slots(tasks.obstacle_xy, tasks.obstacle_radius, tasks.obstacle_height,
                                            tasks.obstacle_active, self.num_drones)
        self._slots_evader = obstacle_slots(tasks.obstacle_xy, tasks.obstacle_radius, tasks.obstacle_height,
                                            tasks.obstacle_active)
        # what the drone's centre must stay out of: the obstacles grown by its collision cylinder
        self._slots_solid = inflate_slots(self._slots_drones, self.world.drone_radius, self.world.drone_half_height)
        self._drones = DroneComponents.of(self.dynamics.hover_state(tasks.drone_pos.float()))
        self._evader = unpack(tasks.evader_pos.float())
        self._evader_vel = tuple(torch.zeros_like(c) for c in self._evader)
        E = self.num_envs
        self.t = torch.zeros(E, dtype=torch.long, device=self.device)
        self.ep_captured = torch.zeros(E, dtype=torch.bool, device=self.device)
        self.ep_capture_step = torch.full((E,), self.config.episode_length, dtype=torch.long, device=self.device)
        self.ep_collisions = torch.zeros(E, device=self.device)
        self.ep_return = torch.zeros(E, device=self.device)
        self.ep_min_distance = torch.linalg.vector_norm(
            tasks.drone_pos - tasks.evader_pos[:, None], dim=-1).min(-1).values.float()
        self.ep_out_of_arena = torch.zeros(E, dtype=torch.bool, device=self.device)
        self.ep_drone_contacts = torch.zeros(E, device=self.device)
        # the team's closest approach so far: its step (0 = the spawn) and the positions then
        self.ep_closest_step = torch.zeros(E, dtype=torch.long, device=self.device)
        self.ep_closest_drone_pos = tasks.drone_pos.float().clone()
        self.ep_closest_evader_pos = tasks.evader_pos.float().clone()
        if self._dr_fields:
            self._draw_randomisation()
        return self._observe()

    def _per_env_seeds(self, seed) -> list[int] | None:
        """None for one int seed; the list of per-env seeds for a sequence; TypeError / ValueError
        (naming the value) otherwise."""
        if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            if seed < 0:
                raise ValueError(f"seed must be >= 0, got {seed}")
            return None
        if isinstance(seed, torch.Tensor):
            seed = seed.tolist()
        if not isinstance(seed, (list, tuple, np.ndarray)):
            raise TypeError(f"seed must be an int or a list of {self.num_envs} ints, got {type(seed).__name__}")
        seeds = list(seed)
        if len(seeds) != self.num_envs:
            raise ValueError(f"seed: {len(seeds)} per-env seeds for {self.num_envs} envs")
        for s in seeds:
            if isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 0:
                raise ValueError(f"seed: per-env seeds must be ints >= 0, got {s!r}")
        return [int(s) for s in seeds]

    def step(self, actions) -> StepOutput:
        """Advance every copy by one step with CTBR actions [num_envs, num_drones, 4] in [-1, 1]
        (see :attr:`action_space`): a torch tensor or numpy array of any floating dtype on any
        device, cast to the env's float32 and device (the state's dtype never changes)."""
        if self.tasks is None:
            raise RuntimeError("call reset() before step()")
        actions = self._check_actions(actions)
        if self._latency_max:
            actions = self._delay(actions)
        counters = tuple(getattr(self, k) for k in self._EPISODE_FIELDS)
        (self._drones, self._evader, self._evader_vel, self.t, counters, reward, captured, collision,
         hit, contacts, min_dist, obs, state) = self._step_fn(
            self._drones, self._evader, self.t, counters, actions, self.tasks.catch_radius,
            self.tasks.evader_speed, self._slots_drones, self._slots_solid, self._slots_evader, self._perturb)
        for k, v in zip(self._EPISODE_FIELDS, counters):
            setattr(self, k, v)
        if self._noisy:
            obs, state = self._observe((obs, state))
        done = self.t >= self.config.episode_length
        info = {"captured": captured, "collision": collision, "hit_boundary": hit, "drone_contacts": contacts,
                "min_distance": min_dist}
        if bool(done.any()):
            info["episode"] = {"done": done, "captured": self.ep_captured.clone(),
                               "capture_step": self.ep_capture_step.clone(),
                               "collisions": self.ep_collisions.clone(), "return": self.ep_return.clone(),
                               "min_distance": self.ep_min_distance.clone(),
                               # a drone was beyond the wall or above the ceiling at some step
                               "out_of_arena": self.ep_out_of_arena.clone(),
                               "drone_contacts": self.ep_drone_contacts.clone(),  # touching pair-steps
                               # the step at which min_distance was first reached (0: the spawn)
                               # and every drone's and the evader's position at that step: what a
                               # replay from the closest approach starts from
                               "closest_step": self.ep_closest_step.clone(),
                               "closest_drone_pos": self.ep_closest_drone_pos.clone(),
                               "closest_evader_pos": self.ep_closest_evader_pos.clone(),
                               # what every copy ran (finished ones: their episode's task), taken
                               # before the automatic reset replaces them: curricula listen here
                               "tasks": self.tasks.clone()}
            info["final_obs"], info["final_state"] = obs, state
            obs, state = self._auto_reset(done)
        # no early termination: time limit only (a fresh tensor each, like done)
        return StepOutput(obs, state, reward, done, info, terminated=torch.zeros_like(done), truncated=done.clone())

    _EPISODE_FIELDS = ("ep_captured", "ep_capture_step", "ep_collisions", "ep_return", "ep_min_distance",
                       "ep_out_of_arena", "ep_drone_contacts", "ep_closest_step", "ep_closest_drone_pos",
                       "ep_closest_evader_pos")
    _STATE_FIELDS = ("_drones", "_evader", "_evader_vel", "t") + _EPISODE_FIELDS

    def state_dict(self) -> dict:
        """Everything a later step depends on (tasks, physical state, episode counters, the
        sampler generator), as tensors and nested lists: for checkpoints."""
        plain = lambda x: [plain(v) for v in x] if isinstance(x, tuple) else x  # noqa: E731
        d = {k: plain(getattr(self, k)) for k in self._STATE_FIELDS}
        d["tasks"] = {f.name: getattr(self.tasks, f.name) for f in fields(TaskBatch)}
        d["generator"] = self.generator.get_state()
        for k in self._dr_fields:  # the sim-to-real draws and the command buffer, when on
            d[k] = plain(getattr(self, k))
        return d

    def load_state_dict(self, d: dict) -> None:
        """Restore what :meth:`state_dict` returned; the next step continues exactly."""
        self.reset(TaskBatch(**d["tasks"]))  # sets the tasks and the derived obstacle slots
        self._drones = DroneComponents(*[tuple(c) for c in d["_drones"]])
        self._evader, self._evader_vel = tuple(d["_evader"]), tuple(d["_evader_vel"])
        for k in self._STATE_FIELDS[3:]:
            if k in d:  # (counters added later default to their reset values)
                setattr(self, k, d[k])
        for k in self._dr_fields:
            if k in d:
                setattr(self, k, tuple(d[k]) if isinstance(d[k], list) else d[k])
        self.generator.set_state(d["generator"])

    # ------------------------------------------------------------------ internals
    def _check_actions(self, actions) -> torch.Tensor:
        """Validate the actions and return them as the env's dtype on its device."""
        E, N = self.num_envs, self.num_drones
        if isinstance(actions, np.ndarray):
            if not np.issubdtype(actions.dtype, np.floating):
                raise TypeError(f"actions must be floating point, got numpy {actions.dtype}")
            actions = torch.from_numpy(actions)
        elif not isinstance(actions, torch.Tensor):
            raise TypeError(f"actions must be a torch.Tensor or a numpy array, got {type(actions).__name__}")
        if tuple(actions.shape) != (E, N, 4):
            raise ValueError(f"actions have shape {tuple(actions.shape)}, expected ({E}, {N}, 4) "
                             "= [num_envs, num_drones, (roll rate, pitch rate, yaw rate, thrust)]")
        if not actions.is_floating_point():
            raise TypeError(f"actions must be floating point, got {actions.dtype}")
        # A float64 action would otherwise promote the whole state to float64 for the rest of the
        # run; .to() is a no-op (no copy) for float32 actions already on the device.
        actions = actions.to(device=self.device, dtype=self.dtype)
        if self.config.check_actions:
            bad = ~torch.isfinite(actions)
            if bool(bad.any()):
                idx = tuple(int(i) for i in bad.nonzero()[0])
                raise ValueError(f"actions hold a non-finite value {actions[idx].item()} at "
                                 f"[env, drone, channel] = {list(idx)}")
        return actions

    def _auto_reset(self, done: torch.Tensor):
        """Restart finished copies from the sampler (or their old tasks); keep the others."""
        new = self.task_sampler.sample(self.num_envs, self.generator) if self.task_sampler else self.tasks
        if bool(done.all()):
            return self.reset(new)
        running = {k: getattr(self, k) for k in self._STATE_FIELDS + self._dr_fields}
        self.reset(self.tasks.where(done, new.to(self.device)))

        def merge(fresh, old):
            if isinstance(fresh, torch.Tensor):
                m = done.view(-1, *([1] * (fresh.dim() - 1)))
                return torch.where(m, fresh, old)
            merged = [merge(f, o) for f, o in zip(fresh, old)]
            return type(fresh)(*merged) if hasattr(fresh, "_fields") else tuple(merged)
        for k, old in running.items():
            setattr(self, k, merge(getattr(self, k), old))
        return self._observe()

    # ------------------------------------------------------------------ sim-to-real switches
    def _uniform(self, lo_hi: list, shape: tuple) -> torch.Tensor:
        """U(lo, hi) of ``shape`` from the env's generator; a fixed value (lo = hi) draws nothing."""
        lo, hi = lo_hi
        if lo == hi:
            return torch.full(shape, float(lo), device=self.device, dtype=self.dtype)
        return lo + (hi - lo) * torch.rand(shape, generator=self.generator, device=self.device, dtype=self.dtype)

    def _draw_randomisation(self) -> None:
        """New draws for every copy (the automatic reset keeps the running copies' ones)."""
        w, E, N = self.world, self.num_envs, self.num_drones
        if w.randomises_body:
            mass = self._uniform(w.mass_scale, (E, N))
            thrust = self._uniform(w.thrust_scale, (E, N))
            alpha = self.dynamics.rotor_alpha_for(self._uniform(w.rotor_tau_scale, (E, N)))
            self._perturb = (mass, thrust, alpha)
        if self._latency_max:
            lo, hi = w.action_latency
            self._latency = (torch.randint(lo, hi + 1, (E,), generator=self.generator, device=self.device)
                             if lo < hi else torch.full((E,), lo, dtype=torch.long, device=self.device))
            # the commands of the last k steps, newest first; before any action: the hover command
            hover = torch.zeros(4, device=self.device, dtype=self.dtype)
            hover[3] = self.dynamics.hover_thrust_action
            self._cmd_buf = hover.expand(E, self._latency_max + 1, N, 4).clone()

    def _delay(self, actions: torch.Tensor) -> torch.Tensor:
        """Push this step's actions into each copy's command buffer; return the ones k steps old."""
        self._cmd_buf = torch.cat([actions[:, None], self._cmd_buf[:, :-1]], 1)
        return self._cmd_buf[torch.arange(self.num_envs, device=self.device), self._latency]

    def _observe(self, obs_state: tuple | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """(obs, state) now: the observation as measured (with the world's pose / velocity noise,
        through the same feature function), the critic's state exact. ``obs_state``: the exact
        pair when already computed."""
        if obs_state is None:
            obs_state = self._features(self._drones, self._evader, self._evader_vel, self.t, self._slots_drones,
                                       self._slots_evader)
        if not self._noisy:
            return obs_state
        w, d = self.world, self._drones
        shape = (3,) + tuple(d.pos[0].shape)

        def noisy(comps, std):
            if not std:
                return comps
            n = torch.randn(shape, generator=self.generator, device=self.device, dtype=self.dtype)
            return tuple(c + std * n[k] for k, c in enumerate(comps))
        measured = d._replace(pos=noisy(d.pos, w.pos_noise), vel=noisy(d.vel, w.vel_noise))
        obs, _ = self._features(measured, self._evader, self._evader_vel, self.t, self._slots_drones,
                                self._slots_evader)
        return obs, obs_state[1]

    def _advance(self, drones: DroneComponents, evader, t, counters, actions, catch_radius, evader_speed,
                 slots_d, slots_solid, slots_e, perturb=None):
        """The tensor part of a step: physics, contacts, evader, rewards, bookkeeping, observations."""
        cfg, arena, w = self.config, self.arena, self.world
        (ep_captured, ep_capture_step, ep_collisions, ep_return, ep_min_distance, ep_out, ep_contacts,
         ep_closest_step, ep_closest_drone, ep_closest_evader) = counters
        if w.evader_sees_drones == "before":  # the release reads the poses before the physics step
            direction = self._evader_law(evader, drones.pos, arena, slots_e)
        d, asked = self.dynamics.step_components(drones, actions, perturb)
        # The floor holds a landed drone still (its collision cylinder resting on it).
        (px, py, pz), (vx, vy, vz) = d.pos, d.vel
        floor = w.drone_half_height
        landed = pz <= floor
        pz = pz.clamp(min=floor)
        still = lambda c: torch.where(landed, torch.zeros_like(c), c)  # noqa: E731
        pos, vel, hit = confine_components((px, py, pz), (still(vx), still(vy), still(vz)), arena, slots_solid,
                                           w.solid_arena)
        contacts = torch.zeros_like(px[:, 0])
        if w.drone_contact:
            pos, vel, contacts = separate_drones(pos, vel, w.drone_radius, w.drone_half_height, floor=floor)
            # a contact may push a drone into an obstacle or the floor again: those win
            pos = (pos[0], pos[1], pos[2].clamp(min=floor))
            pos, vel, _ = confine_components(pos, vel, arena, slots_solid, w.solid_arena)
        drones = DroneComponents(pos, d.quat, vel, tuple(still(c) for c in d.ang_vel), d.throttle)

        # Evader: constant speed along its law's direction, kept inside the arena and out of obstacles.
        if w.evader_sees_drones == "after":
            direction = self._evader_law(evader, pos, arena, slots_e)
        e_new, evader_vel = move_evader(evader, direction, evader_speed, cfg.dt, arena, slots_e)

        t = t + 1
        dist = torch.sqrt((pos[0] - e_new[0][:, None]) ** 2 + (pos[1] - e_new[1][:, None]) ** 2
                          + (pos[2] - e_new[2][:, None]) ** 2)  # [E, N]
        min_dist = dist.min(-1).values
        captured = min_dist < catch_radius
        collision = surface_gap_components(pos, slots_d) < cfg.collision_radius  # [E, N]

        rw = cfg.rewards
        reward = rw.capture * captured[:, None].float() + rw.collision * collision.float()
        if rw.speed_penalty:
            speed = asked if rw.speed_penalty_reads == "asked" else torch.sqrt(vel[0] ** 2 + vel[1] ** 2 + vel[2] ** 2)
            reward = reward + rw.speed_penalty_value * (speed > cfg.max_speed + 1e-6).float()
        if rw.out_of_arena_penalty:
            if w.solid_arena:  # the wall or the ceiling pushed the drone back
                reward = reward + rw.out_of_arena_value * hit.float()
            else:  # the release: each of "beyond the wall" and "above the ceiling" costs the value
                beyond = (pos[0] ** 2 + pos[1] ** 2) > arena.radius ** 2
                reward = reward + rw.out_of_arena_value * (beyond.float() + (pos[2] > arena.height).float())
        if rw.distance_shaping and rw.distance_shaping_kind == "team":  # shared, until within d_c
            reward = reward - rw.distance_weight * (min_dist * (~captured).to(min_dist.dtype))[:, None]
        elif rw.distance_shaping:
            reward = reward - rw.distance_weight * dist

        first = captured & ~ep_captured
        closer = min_dist < ep_min_distance  # strictly: the first step that reaches the minimum keeps it
        counters = (ep_captured | captured, torch.where(first, t, ep_capture_step),
                    ep_collisions + collision.float().sum(-1), ep_return + reward.mean(-1),
                    torch.minimum(ep_min_distance, min_dist), ep_out | hit.any(-1), ep_contacts + contacts,
                    torch.where(closer, t, ep_closest_step),
                    torch.where(closer[:, None, None], torch.stack(pos, -1), ep_closest_drone),
                    torch.where(closer[:, None], torch.stack(e_new, -1), ep_closest_evader))
        obs, state = self._features(drones, e_new, evader_vel, t, slots_d, slots_e)
        return (drones, e_new, evader_vel, t, counters, reward, captured, collision, hit, contacts, min_dist,
                obs, state)

    def features(self, drones: DroneComponents, evader, evader_vel, t):
        """(observations [E, N, OBS_DIM], state [E, STATE_DIM]) of a given drone and evader state
        (components as the env holds them; ``t`` [E] steps into the episode) on this env's current
        tasks: the env's own observation code for states it did not simulate (the flight runner's
        estimates, dualcl.deploy.observe)."""
        return self._features(drones, evader, evader_vel, t, self._slots_drones, self._slots_evader)

    def _features(self, drones: DroneComponents, evader, evader_vel, t, slots_d, slots_e):
        """Observations [E, N, OBS_DIM] and centralised state [E, STATE_DIM] (see the layouts)."""
        px, py, pz = drones.pos
        E, N = px.shape
        heading, up = quat_axes(drones.quat)
        own = [*drones.pos, *drones.quat, *drones.vel, *drones.ang_vel, *heading, *up, *drones.throttle]
        frac = t.to(px.dtype) / self.config.episode_length
        glob = [*evader, *evader_vel, frac]  # [E] each
        per_env = lambda c: c[:, None].expand(E, N)  # noqa: E731
        rel = [evader[k][:, None] - drones.pos[k] for k in range(3)]
        rel += [evader_vel[k][:, None] - drones.vel[k] for k in range(3)]
        others = [drones.pos[k].index_select(1, self._others[:, j]) - drones.pos[k]
                  for j in range(N - 1) for k in range(3)]
        obst, obst_abs = [], []
        for o_d, o_e in zip(slots_d, slots_e):
            a_d, a_e = o_d.active.to(px.dtype), o_e.active.to(px.dtype)
            # Inactive slots read all zeros.
            obst += [(o_d.x - px) * a_d, (o_d.y - py) * a_d, o_d.height * a_d, o_d.radius * a_d, a_d]
            obst_abs += [o_e.x * a_e, o_e.y * a_e, o_e.height * a_e, o_e.radius * a_e, a_e]
        # Stacking on a new first axis is a plain copy; one transpose then gives batch-first (far
        # cheaper on a CPU than stacking 70 components on the last axis).
        feat = torch.stack(own + rel + others + [per_env(c) for c in glob] + obst, 0)  # [70, E, N]
        obs = feat.permute(1, 2, 0).contiguous()
        own_state = feat[:OWN_STATE_DIM].permute(1, 2, 0).reshape(E, -1)
        state = torch.cat([own_state, torch.stack(glob + obst_abs, 0).T], -1)
        return obs, state
