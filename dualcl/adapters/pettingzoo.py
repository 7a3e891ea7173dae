"""PettingZoo ``ParallelEnv`` over one copy of the native env: one agent per drone.

    from dualcl.adapters.pettingzoo import parallel_env
    env = parallel_env(episode_length=800)          # keyword arguments: dualcl.adapters.native.make_native
    obs, infos = env.reset(seed=0)
    while env.agents:
        actions = {a: env.action_space(a).sample() for a in env.agents}
        obs, rewards, terminations, truncations, infos = env.step(actions)

Agents ``drone_0`` .. ``drone_3``. Observation of each: its row of the native observation
(``OBS_LAYOUT``, 70 float32), action: (roll rate, pitch rate, yaw rate, thrust) in [-1, 1] (nominal
in the release world, which accepts values outside it; the paper world clips). Reward: the
drone's own native reward. ``state()`` is the native centralised state (``STATE_LAYOUT``, 124).
Every drone finishes together: episodes end at the time limit only (truncation); a capture does
not end one, so termination is always False. The step that ends an episode returns that step's
observations and state (the native env's ``final_obs`` / ``final_state``) and empties
``agents``; call ``reset()`` for the next one. The native env has by then restarted the copy
from its sampler: ``reset()`` without a seed or tasks goes on from that restart, so a run of
episodes is the native env's run under the same actions (a seed or tasks reset it anew).

Every step's ``infos[agent]`` holds ``captured`` (the team, this step) and ``collision`` (the
drone); the episode's last step adds ``"episode_stats"``, the task metrics of the episode
(``dualcl.adapters.native.EPISODE_KEYS``: captured, capture_step, collisions, return,
min_distance, out_of_arena, drone_contacts), the same for every agent. ``step`` refuses an agent
name that is not live (``drone_9``) and an action whose shape is not (4,), naming the agent.
``render_mode``: ``"rgb_array"`` (top view) or ``"human"`` (the same frames in a matplotlib
figure, non-blocking). ``env(...)`` is the AEC form.

The observation and state spaces carry the native bounds widened by the float-rounding tolerance
that the native ``Box.contains`` allows (see :func:`dualcl.adapters.native.bounds`).
Requires the ``pettingzoo`` extra.
"""
from __future__ import annotations

import functools

import numpy as np
import torch
from gymnasium import spaces
from pettingzoo import ParallelEnv

from dualcl.adapters.native import HumanView, bounds, check_seed, episode_stats, one_copy


class PursuitEvasionParallelEnv(ParallelEnv):
    metadata = {"name": "dualcl_pursuit_evasion_v0", "render_modes": ["human", "rgb_array"],
                "is_parallelizable": True}

    def __init__(self, render_mode: str | None = None, **native_kwargs):
        self.render_mode = render_mode
        self.env, self.metadata = one_copy(render_mode, self.metadata, **native_kwargs)
        self.possible_agents = [f"drone_{i}" for i in range(self.env.num_drones)]
        self.agents: list[str] = []
        low, high = bounds(self.env.observation_space)
        self._obs_spaces = {a: spaces.Box(low[0, i], high[0, i], dtype=np.float32)
                            for i, a in enumerate(self.possible_agents)}
        alow, ahigh = bounds(self.env.action_space, widen=False)
        self._act_spaces = {a: spaces.Box(alow[0, i], ahigh[0, i], dtype=np.float32)
                            for i, a in enumerate(self.possible_agents)}
        slow, shigh = bounds(self.env.state_space)
        self.state_space = spaces.Box(slow[0], shigh[0], dtype=np.float32)
        self._state = None
        self._restarted = None  # (obs, state) of the copy the native env restarted at an episode's end
        self._view = HumanView(self.metadata["name"]) if render_mode == "human" else None

    # the same object on every call (PettingZoo's test asks for it: seeding a space must stick)
    @functools.lru_cache(maxsize=None)
    def observation_space(self, agent: str) -> spaces.Box:
        return self._obs_spaces[agent]

    @functools.lru_cache(maxsize=None)
    def action_space(self, agent: str) -> spaces.Box:
        return self._act_spaces[agent]

    def _split(self, obs: torch.Tensor) -> dict[str, np.ndarray]:
        rows = obs[0].detach().cpu().numpy()  # [N, 70]: a fresh array every step
        return {a: rows[i] for i, a in enumerate(self.possible_agents)}

    def reset(self, seed: int | None = None, options: dict | None = None):
        """``options={"tasks": TaskBatch}`` starts from that task (one row); otherwise the sampler draws."""
        tasks, seed = (options or {}).get("tasks"), check_seed(seed)
        if tasks is None and seed is None and self._restarted is not None:
            obs, state = self._restarted  # the native env restarted at the episode's end: go on from there
        else:
            obs, state = self.env.reset(tasks, seed=seed)
        self._restarted = None
        self.agents = list(self.possible_agents)
        self._state = state[0].detach().cpu().numpy()
        if self._view is not None:
            self.render()
        return self._split(obs), {a: {} for a in self.agents}

    def step(self, actions: dict):
        if not self.agents:
            raise RuntimeError("the episode is over (agents is empty): call reset()")
        unknown = [a for a in actions if a not in self.agents]
        if unknown:
            raise ValueError(f"actions name {unknown}, not agents of this env: the agents are {self.agents}")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"actions lack {missing}: the drones act together, every live agent needs one")
        rows = [np.asarray(actions[a], dtype=np.float32) for a in self.possible_agents]
        for a, row in zip(self.possible_agents, rows):
            if row.shape != (4,):
                raise ValueError(f"the action of {a} has shape {row.shape}, expected (4,) "
                                 "= (roll rate, pitch rate, yaw rate, thrust)")
        act = np.stack(rows)[None]
        out = self.env.step(act)  # [1, N, 4], cast and checked by the native env
        done = bool(out.done[0])
        obs, state = (out.info["final_obs"], out.info["final_state"]) if done else (out.obs, out.state)
        self._state = state[0].detach().cpu().numpy()
        rewards = out.reward[0].tolist()
        captured, collision = bool(out.info["captured"][0]), out.info["collision"][0].tolist()
        infos = {a: {"captured": captured, "collision": collision[i]} for i, a in enumerate(self.agents)}
        if done:
            stats = episode_stats(out.info["episode"], 0)
            for a in self.agents:
                infos[a]["episode_stats"] = dict(stats)  # (the name Gymnasium's wrappers leave free)
        agents = self.agents
        terminated = {a: bool(out.terminated[0]) for a in agents}
        truncated = {a: bool(out.truncated[0]) for a in agents}
        result = (self._split(obs), dict(zip(agents, rewards)), terminated, truncated, infos)
        if done:
            self.agents = []
            self._restarted = (out.obs, out.state)
        if self._view is not None:
            self.render()
        return result

    def state(self) -> np.ndarray:
        if self._state is None:
            raise RuntimeError("call reset() before state()")
        return self._state.copy()

    def render(self):
        """Top view (RGB array) of the native env now. After the step that ended an episode the
        native env has already restarted, so this shows the next episode's start.
        ``render_mode="human"``: the same frame shown in a matplotlib figure (non-blocking; drawn
        on every reset and step too, as the convention is), returning None."""
        if self.render_mode is None:
            return None
        frame = self.env.render()
        if self._view is None:
            return frame
        self._view.show(frame)
        return None

    def close(self):
        if self._view is not None:
            self._view.close()


def parallel_env(**kwargs) -> PursuitEvasionParallelEnv:
    """PettingZoo's constructor convention (``module.parallel_env(...)``)."""
    return PursuitEvasionParallelEnv(**kwargs)


def env(**kwargs):
    """The AEC form (PettingZoo's ``module.env(...)``): :func:`parallel_env` through PettingZoo's
    ``parallel_to_aec`` (what ``pettingzoo.test.render_test`` and ``api_test`` take)."""
    from pettingzoo.utils.conversions import parallel_to_aec
    return parallel_to_aec(parallel_env(**kwargs))
