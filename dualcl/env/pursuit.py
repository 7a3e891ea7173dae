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
pos_noise, vel_noise; all off by default): dualcl.env.randomisation; the pose / velocity noise enters
the observation only, the critic's state stays exact. Rewards: dualcl.env.rewards; the spaces'
bounds: dualcl.env.bounds; the checks of what callers hand the env: dualcl.env.inputs.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field, fields

import numpy as np
import torch

from dualcl.env.bounds import observation_bounds, own_state_bounds, state_bounds
from dualcl.env.episode import Episode, active_obstacles
from dualcl.env.inputs import check_actions, check_task_shapes, per_env_seeds
from dualcl.env.profiles import PROFILE_REWARDS, WorldConfig
from dualcl.env.randomisation import delay, draw_body, draw_latency, measured_drones
from dualcl.env.rewards import RewardConfig, resolve_rewards, step_reward
from dualcl.env.spaces import Box
from dualcl.env.task import TaskBatch, TaskSampler
from dualcl.sim.crazyflie import CrazyflieParams
from dualcl.sim.dynamics import DT, CrazyflieDynamics, DroneComponents, DroneState
from dualcl.sim.evader import EVADER_LAW_FUNCTIONS, move_evader
from dualcl.sim.geometry import (DRONE_COLLISION_RADIUS, MAX_OBSTACLES, NUM_DRONES, Arena, confine_components,
                                 inflate_slots, obstacle_slots, separate_drones, surface_gap_components)
from dualcl.sim.vec import pack, quat_axes, unpack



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
        self.rewards = resolve_rewards(self.rewards, PROFILE_REWARDS[self.world.profile])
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


class PursuitEvasionEnv:
    """``num_envs`` copies of the 4-drone pursuit-evasion task, stepped together.

    Internally the state is kept as component arrays (dualcl.sim.vec); ``drones``, ``evader_pos``
    and ``evader_vel`` give it batch-first.
    """

    def __init__(self, num_envs: int, config: EnvConfig | None = None, device: str | torch.device = "cpu",
                 task_sampler: TaskSampler | None = None, seed: int = 0, params: CrazyflieParams = CrazyflieParams()):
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

    # ------------------------------------------------------------------ spaces (dualcl.env.bounds)
    def _own_bounds(self) -> list[tuple[float, float]]:
        b = own_state_bounds(self.config, self.num_drones)
        return [x for name, _ in OWN_STATE for x in b[name]]

    def _space(self, bounds: list[tuple[float, float]], batch: tuple[int, ...]) -> Box:
        low, high = torch.tensor(bounds, dtype=self.dtype, device=self.device).T
        shape = batch + (len(bounds),)
        return Box(low.expand(shape), high.expand(shape), shape, self.dtype)

    @property
    def observation_space(self) -> Box:
        """Box of ``obs`` [num_envs, num_drones, OBS_DIM] (see :data:`OBS_LAYOUT`); its bounds:
        :func:`dualcl.env.bounds.observation_bounds`."""
        return self._space(observation_bounds(self.config, self.num_drones, self._own_bounds()),
                           (self.num_envs, self.num_drones))

    @property
    def state_space(self) -> Box:
        """Box of ``state`` [num_envs, STATE_DIM] (see :data:`STATE_LAYOUT`); its bounds:
        :func:`dualcl.env.bounds.state_bounds`."""
        return self._space(state_bounds(self.config, self.num_drones, self._own_bounds()), (self.num_envs,))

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
        [H, W, 3] uint8 RGB array (drawn by dualcl.env.topview, as the episode figures)."""
        if mode != "rgb_array":
            raise ValueError(f"render mode {mode!r} is not supported; the env renders 'rgb_array' only")
        if self.tasks is None:
            raise RuntimeError("call reset() before render()")
        if not 0 <= env_index < self.num_envs:
            raise IndexError(f"env_index {env_index} is outside 0..{self.num_envs - 1}")
        from dualcl.env.topview import top_view_image  # matplotlib is loaded only by those who draw
        i, task = env_index, self.tasks[env_index]
        # a one-state episode record: the episode drawing shows it as markers at the current poses
        ep = Episode(self.drones.pos[i:i + 1].cpu().numpy(), self.evader_pos[i:i + 1].cpu().numpy(),
                     captured=False, capture_step=0, collisions=int(self.ep_collisions[i]),
                     min_distance=float(self.ep_min_distance[i]), obstacles=active_obstacles(task),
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
            per_env = per_env_seeds(seed, self.num_envs)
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
        check_task_shapes(tasks, self.num_envs, self.num_drones)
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

    def step(self, actions) -> StepOutput:
        """Advance every copy by one step with CTBR actions [num_envs, num_drones, 4] in [-1, 1]
        (see :attr:`action_space`): a torch tensor or numpy array of any floating dtype on any
        device, cast to the env's float32 and device (the state's dtype never changes)."""
        if self.tasks is None:
            raise RuntimeError("call reset() before step()")
        actions = check_actions(actions, self.num_envs, self.num_drones, self.device, self.dtype,
                                self.config.check_actions)
        if self._latency_max:
            self._cmd_buf, actions = delay(self._cmd_buf, actions, self._latency)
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
    def _draw_randomisation(self) -> None:
        """New draws for every copy (the automatic reset keeps the running copies' ones)."""
        w, E, N = self.world, self.num_envs, self.num_drones
        if w.randomises_body:
            self._perturb = draw_body(w, (E, N), self.generator, self.device, self.dtype, self.dynamics)
        if self._latency_max:
            self._latency, self._cmd_buf = draw_latency(w, E, N, self.generator, self.device, self.dtype,
                                                        self.dynamics.hover_thrust_action)

    def _observe(self, obs_state: tuple | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """(obs, state) now: the observation as measured (with the world's pose / velocity noise,
        through the same feature function), the critic's state exact. ``obs_state``: the exact
        pair when already computed."""
        if obs_state is None:
            obs_state = self._features(self._drones, self._evader, self._evader_vel, self.t, self._slots_drones,
                                       self._slots_evader)
        if not self._noisy:
            return obs_state
        measured = measured_drones(self._drones, self.world, self.generator, self.device, self.dtype)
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
        prev_dist = None  # each drone's distance to the evader before the step (the approach term's d_prev)
        if cfg.rewards.approach_weight:
            prev_dist = torch.sqrt(sum((p - e[:, None]) ** 2 for p, e in zip(drones.pos, evader)))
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

        reward = step_reward(cfg.rewards, cfg.max_speed, arena, w.solid_arena, captured, collision, asked, pos, vel,
                             hit, dist, min_dist, prev_dist, catch_radius)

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
