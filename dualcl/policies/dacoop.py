"""DACOOP: APF whose two weights are chosen per drone and per step by a (MAPPO) policy.

The policy's action is a discrete index into a grid of (obstacle weight mu, interaction weight
lambda) of :class:`~dualcl.policies.heuristics.APFPolicy`; index i -> (mu[i // L], lambda[i % L])
with L = len(lambda). The release's grid is mu in {0, 1} x lambda in {0.1, 0.3, 0.5, 0.7, 1.0, 1.5}
(12 actions, :class:`DACOOPConfig`).

:func:`dacoop_actions` turns the indices [E, N] into CTBR actions [E, N, 4]: every drone's APF
desired velocity with its own (mu, lambda), tracked by the APF's velocity controller. It is a
vectorised copy of :meth:`APFPolicy.desired_velocity_components` with per-drone weight tensors
[E, N] instead of floats, written with the same operations in the same order, so with a constant
index it gives exactly (bit for bit) APFPolicy's actions for that (mu, lambda).

:class:`DACOOPEnv` wraps a :class:`~dualcl.env.pursuit.PursuitEvasionEnv` so that ``step`` takes
the indices (integer, or float-encoded as the MAPPO learner stores them, [E, N] or [E, N, 1]):
the learner's rollout loop (:func:`dualcl.train.mappo.collect_rollout`) drives it unchanged.

:func:`start_distribution` and :func:`start_actor_at` give a fresh categorical actor the start
``dacoop.start: tuned`` asks for: probability ``start_prob`` on the grid index of the tuned APF's
own (mu, lambda) (:func:`tuned_index`), the rest spread evenly, the same for every observation.
That start is our addition, not DACOOP's (its D3QN starts from random weights and uniform-random
actions, below its fixed APF; lab/dacoop-sources.md): it makes the chooser start where the APF
is good, and its greedy action at step 0 is the tuned APF exactly.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from dualcl.policies.control import VelocityController
from dualcl.policies.heuristics import EPS, EVADER, OTHERS, POS, APFPolicy, ObsRows, unit, make_heuristic
from dualcl.sim.geometry import NUM_DRONES


@dataclass(frozen=True)
class DACOOPConfig:
    """The (mu, lambda) grid of the discrete action: index i -> (mu[i // len(lam)], lam[i % len(lam)])."""

    mu: tuple[float, ...] = (0.0, 1.0)
    lam: tuple[float, ...] = (0.1, 0.3, 0.5, 0.7, 1.0, 1.5)

    def __post_init__(self):
        object.__setattr__(self, "mu", tuple(float(m) for m in self.mu))
        object.__setattr__(self, "lam", tuple(float(x) for x in self.lam))
        if not self.mu or not self.lam:
            raise ValueError("dacoop: the mu and lam grids must not be empty")
        if any(m < 0 for m in self.mu) or any(x < 0 for x in self.lam):
            raise ValueError(f"dacoop: grid weights must be >= 0, got mu={self.mu}, lam={self.lam}")

    @property
    def num_actions(self) -> int:
        return len(self.mu) * len(self.lam)

    def weights(self, i: int) -> tuple[float, float]:
        """(mu, lambda) of action index ``i``."""
        if not 0 <= i < self.num_actions:
            raise IndexError(f"dacoop action {i} is outside 0..{self.num_actions - 1}")
        return self.mu[i // len(self.lam)], self.lam[i % len(self.lam)]

    def tables(self, device=None, dtype=torch.float32) -> tuple[torch.Tensor, torch.Tensor]:
        """(mu, lambda) per action index: two tensors [num_actions]."""
        pairs = [self.weights(i) for i in range(self.num_actions)]
        return (torch.tensor([p[0] for p in pairs], device=device, dtype=dtype),
                torch.tensor([p[1] for p in pairs], device=device, dtype=dtype))


def as_indices(index, num_envs: int, num_drones: int, num_actions: int, device) -> torch.Tensor:
    """Integer or float-encoded actions [E, N] or [E, N, 1] -> long indices [E, N] (checked)."""
    index = torch.as_tensor(index, device=device)
    if index.dim() == 3 and index.shape[-1] == 1:
        index = index.squeeze(-1)
    if tuple(index.shape) != (num_envs, num_drones):
        raise ValueError(f"dacoop actions must be [{num_envs}, {num_drones}] or [{num_envs}, {num_drones}, 1] "
                         f"indices, got {tuple(index.shape)}")
    if index.is_floating_point():
        rounded = index.round()
        if not torch.equal(rounded, index):
            raise ValueError("dacoop actions must be whole numbers (float-encoded indices)")
        index = rounded
    index = index.long()
    if bool(((index < 0) | (index >= num_actions)).any()):
        raise ValueError(f"dacoop actions must be in 0..{num_actions - 1}, got {index.min().item()}.."
                         f"{index.max().item()}")
    return index


def _interaction(apf: APFPolicy, pos, others, lam: torch.Tensor):
    """APFPolicy.interaction with a per-drone lambda [E, N] (same operations, same order:
    ``float / tensor`` is ``tensor.reciprocal() * float`` in torch)."""
    zero = torch.zeros_like(pos[0])
    sx, sy, sz = zero, zero, zero
    for dx, dy, dz, d in others:
        dd = d.clamp(min=apf.inter_min_distance)
        k = (0.5 - dd.reciprocal() * lam) / d.clamp(min=EPS) * (d < apf.inter_range)
        sx, sy, sz = sx + k * dx, sy + k * dy, sz + k * dz
    return sx, sy, sz


def apf_desired_velocity(obs: torch.Tensor, mu: torch.Tensor, lam: torch.Tensor, apf: APFPolicy) -> torch.Tensor:
    """APFPolicy.desired_velocity with per-drone weights mu, lam [E, N] (every other weight
    from ``apf``; its own ``mu`` and ``lam`` are not read) -> [E, N, 3]."""
    o = ObsRows(obs)
    pos = o.vec(POS)
    cx, cy, cz, _ = unit(*o.vec(EVADER))
    others = []
    for j in range(NUM_DRONES - 1):
        dx, dy, dz = o.vec(OTHERS + 3 * j)
        others.append((dx, dy, dz, torch.sqrt(dx * dx + dy * dy + dz * dz)))
    mu, lam = mu.to(cx.dtype), lam.to(cx.dtype)
    ix, iy, iz = _interaction(apf, pos, others, lam)
    bx, by, bz = apf.boundary_repulsion(o, pos, obstacle_weight=mu)  # a drone's mu 0: exact zeros
    fx, fy, fz = cx + ix + bx, cy + iy + by, cz + iz + bz
    ux, uy, uz, n = unit(fx, fy, fz)
    ok = n > EPS
    ux, uy, uz = torch.where(ok, ux, cx), torch.where(ok, uy, cy), torch.where(ok, uz, cz)
    return torch.stack((ux * apf.v_p, uy * apf.v_p, uz * apf.v_p), -1)


def dacoop_actions(obs: torch.Tensor, index, config: DACOOPConfig | None = None, apf: APFPolicy | None = None,
                   controller: VelocityController | None = None) -> torch.Tensor:
    """obs [E, N, OBS_DIM], action indices [E, N] (or [E, N, 1], integer or float-encoded) ->
    CTBR actions [E, N, 4]: each drone's APF with its (mu, lambda) from ``config``'s grid.

    ``apf``: the other APF weights (default: the tuned release APF of dualcl/policies/data/heuristics.yaml);
    ``controller``: tracks the desired velocity (default: ``apf.controller``)."""
    config = config or DACOOPConfig()
    apf = apf if apf is not None else make_heuristic("apf")
    controller = controller or apf.controller
    E, N = obs.shape[0], obs.shape[1]
    idx = as_indices(index, E, N, config.num_actions, obs.device)
    mu_table, lam_table = config.tables(obs.device, obs.dtype)
    v_des = apf_desired_velocity(obs, mu_table[idx], lam_table[idx], apf)
    return controller(obs, v_des)


class DACOOPEnv:
    """A :class:`PursuitEvasionEnv` whose actions are DACOOP grid indices.

    ``step(index)`` converts the indices [E, N] / [E, N, 1] into CTBR actions with
    :func:`dacoop_actions` on the current observation (the last one ``reset``/``step`` returned)
    and steps the inner env; its StepOutput is returned unchanged. ``config`` is the inner env's
    EnvConfig (the grid is ``dacoop``); num_envs, num_drones, device, generator, state_dict and
    load_state_dict pass through, and so does any other attribute of the inner env except its
    (CTBR) ``action_space``.
    """

    def __init__(self, env, dacoop: DACOOPConfig | None = None, apf: APFPolicy | None = None,
                 controller: VelocityController | None = None):
        self.env = env
        self.dacoop = dacoop or DACOOPConfig()
        self.apf = apf if apf is not None else make_heuristic("apf", world=env.config.world)
        self.controller = controller or self.apf.controller
        self.num_actions = self.dacoop.num_actions
        self._obs: torch.Tensor | None = None

    # -- passthrough
    @property
    def num_envs(self) -> int:
        return self.env.num_envs

    @property
    def num_drones(self) -> int:
        return self.env.num_drones

    @property
    def device(self):
        return self.env.device

    @property
    def generator(self):
        return self.env.generator

    @property
    def config(self):
        return self.env.config

    @property
    def action_space(self):
        raise AttributeError("DACOOPEnv takes discrete actions: integers in 0..num_actions - 1 "
                             "(the inner env's action_space is its CTBR box)")

    def __getattr__(self, name):
        if name in ("env", "__setstate__", "__getstate__"):
            raise AttributeError(name)
        return getattr(self.env, name)

    # -- the env
    def reset(self, *args, **kwargs):
        obs, state = self.env.reset(*args, **kwargs)
        self._obs = obs
        return obs, state

    def actions(self, index) -> torch.Tensor:
        """The CTBR actions [E, N, 4] that ``step(index)`` sends."""
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        return dacoop_actions(self._obs, index, self.dacoop, self.apf, self.controller)

    def step(self, index):
        out = self.env.step(self.actions(index))
        self._obs = out.obs
        return out

    def state_dict(self) -> dict:
        return self.env.state_dict()

    def load_state_dict(self, d: dict) -> None:
        self.env.load_state_dict(d)
        e = self.env
        self._obs, _ = e._features(e._drones, e._evader, e._evader_vel, e.t, e._slots_drones, e._slots_evader)


class DACOOPPolicy:
    """A trained DACOOP policy as a callable obs [E, N, OBS_DIM] -> CTBR actions [E, N, 4]: the
    categorical actor picks each drone's grid index (sampled from its softmax with its own generator
    seeded with ``seed``, as trained; the most probable index with ``deterministic``), and
    :func:`dacoop_actions` flies that drone's APF with those (mu, lambda)."""

    def __init__(self, actor, dacoop: DACOOPConfig | None = None, apf: APFPolicy | None = None,
                 meta: dict | None = None, deterministic: bool = False, seed: int = 0):
        self.actor = actor.eval()
        self.dacoop = dacoop or DACOOPConfig()
        if actor.num_actions != self.dacoop.num_actions:
            raise ValueError(f"dacoop: the actor has {actor.num_actions} actions, the grid "
                             f"{len(self.dacoop.mu)} x {len(self.dacoop.lam)} = {self.dacoop.num_actions}")
        self.apf = apf if apf is not None else make_heuristic("apf")
        self.meta = meta or {}
        self.device = next(actor.parameters()).device
        self.deterministic, self.seed = deterministic, seed
        self.generator = torch.Generator(device=self.device).manual_seed(seed)

    def reseed(self, eval_seed: int) -> None:
        """Restart the index sampling for evaluation seed ``eval_seed`` (as TrainedPolicy.reseed)."""
        self.generator = torch.Generator(device=self.device).manual_seed(self.seed + eval_seed)

    @torch.no_grad()
    def indices(self, obs: torch.Tensor) -> torch.Tensor:
        """The grid index [E, N] (long) of every drone for these observations."""
        logits = self.actor.logits(obs.to(self.device))
        if self.deterministic:
            return logits.argmax(-1)
        probs = torch.softmax(logits, -1)
        idx = torch.multinomial(probs.reshape(-1, probs.shape[-1]), 1, generator=self.generator)
        return idx.reshape(logits.shape[:-1])

    @torch.no_grad()
    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        idx = self.indices(obs).to(obs.device)
        return dacoop_actions(obs, idx, self.dacoop, self.apf)


def is_dacoop_meta(meta: dict) -> bool:
    """Whether a checkpoint's metadata is a DACOOP run's (``policy: dacoop`` in its config)."""
    return (meta.get("config") or {}).get("policy") == "dacoop"


def policy_from_checkpoint(tensors: dict, meta: dict, device="cpu", world=None, deterministic: bool = False,
                           seed: int = 0) -> DACOOPPolicy:
    """The DACOOPPolicy of a DACOOP run's checkpoint (``tensors``, ``meta`` as
    :func:`dualcl.policies.checkpoint.load_checkpoint` returns them). The APF's other weights are
    the tuned ones of ``world``'s profile (as the run's DACOOPEnv took them)."""
    from dualcl.env.pursuit import OBS_DIM
    from dualcl.policies.networks import NetworkConfig, load_actor

    cfg = meta["config"]
    ppo = NetworkConfig.from_ppo(cfg["ppo"])
    grid = cfg.get("dacoop") or {}
    dacoop = DACOOPConfig(**{k: tuple(grid[k]) for k in ("mu", "lam") if k in grid})
    if ppo.action_type != "categorical" or ppo.num_actions != dacoop.num_actions:
        raise ValueError(f"checkpoint: a DACOOP run needs ppo.action_type categorical with num_actions = "
                         f"{dacoop.num_actions}, its config has {ppo.action_type!r} / {ppo.num_actions}")
    try:
        state = tensors["learner"]["actor"]
    except KeyError as e:
        raise ValueError(f"checkpoint: DACOOP actor weights do not match its config: {e}") from None
    actor = load_actor(ppo, state, OBS_DIM, "checkpoint", "DACOOP actor")
    return DACOOPPolicy(actor.to(device), dacoop, make_heuristic("apf", world=world), meta,
                        deterministic=deterministic, seed=seed)


def tuned_index(config: DACOOPConfig, apf: APFPolicy) -> int:
    """The grid index whose (mu, lambda) are exactly ``apf``'s own (the tuned APF: greedy on it,
    DACOOP flies that APF bit for bit); ValueError naming both when the grid lacks them."""
    want = (float(apf.mu), float(apf.lam))
    for i in range(config.num_actions):
        if config.weights(i) == want:
            return i
    raise ValueError(f"dacoop.start = tuned: the grid mu {list(config.mu)} x lam {list(config.lam)} does not "
                     f"hold the tuned APF's (mu, lam) = {want} (the world profile's weights file); add them")


def start_distribution(config: DACOOPConfig, apf: APFPolicy, start_prob: float) -> torch.Tensor:
    """float64 [num_actions]: ``start_prob`` on :func:`tuned_index`, (1 - start_prob) / (A - 1) on each other."""
    if not 1.0 / config.num_actions < start_prob < 1.0:
        raise ValueError(f"dacoop.start_prob = {start_prob!r}: must lie in (1 / {config.num_actions}, 1) "
                         "(above uniform, so greedy picks the tuned APF; below 1, so every action is explored)")
    probs = torch.full((config.num_actions,), (1.0 - start_prob) / (config.num_actions - 1), dtype=torch.float64)
    probs[tuned_index(config, apf)] = start_prob
    return probs


@torch.no_grad()
def start_actor_at(actor, probs: torch.Tensor) -> None:
    """Make a categorical actor's logits log(``probs``) for every observation: its last layer's
    weights zeroed (the logits no longer depend on the input until PPO moves them), its bias log p."""
    head = actor.net[-1]
    if not isinstance(head, torch.nn.Linear) or head.out_features != len(probs):
        raise ValueError(f"dacoop start: the actor's last layer must be a Linear with {len(probs)} outputs, "
                         f"got {head}")
    head.weight.zero_()
    head.bias.copy_(probs.log().to(head.bias.dtype))


def fixed_index_policy(i: int, config: DACOOPConfig | None = None, **apf_overrides) -> APFPolicy:
    """The APFPolicy that DACOOP's action ``i`` for every drone flies (tuned APF, that (mu, lambda))."""
    mu, lam = (config or DACOOPConfig()).weights(i)
    return make_heuristic("apf", **apf_overrides, mu=mu, lam=lam)


__all__ = ["DACOOPConfig", "DACOOPEnv", "DACOOPPolicy", "policy_from_checkpoint", "is_dacoop_meta", "dacoop_actions", "apf_desired_velocity", "as_indices", "fixed_index_policy",
           "tuned_index", "start_distribution", "start_actor_at"]
