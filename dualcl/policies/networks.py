"""Networks of the MAPPO learner: a shared Gaussian actor, a centralised critic, normalisers.

Actor: obs [.., OBS_DIM] -> MLP (default [256, 128, 128], each Linear -> LayerNorm -> ELU) ->
mean [.., 4]; the log standard deviation is a state-independent parameter. Actions are sampled
from N(mean, std) and sent to the environment unclipped (its world profile clips them to
[-1, 1], paper, or maps them as the release does: rates unclipped); the sample is what the
learner stores and scores (log-probabilities are those of the Gaussian, so the PPO ratio is
exact). ``TrainedPolicy`` (evaluation, rendering) samples the same way by default; the mean is
its deterministic mode. The thrust channel's
mean starts at the hover thrust (``action_bias``): an untrained actor hovers on average instead
of climbing at half throttle.

``CategoricalActor`` (``MAPPOConfig.action_type = "categorical"``, e.g. DACOOP's (mu, lambda) grid,
dualcl.policies.dacoop): the same MLP body with a logits head (gain 0.01: near uniform at the
start); the learner stores the sampled index as a float [.., 1].

Critic: centralised. Rewards differ per drone (the collision penalty), so the critic gives one
value per drone. Two input schemes (``MAPPOConfig.critic_input``):
  "state+id" (default): the global state concatenated with a one-hot drone id,
      state [E, STATE_DIM] -> input [E, N, STATE_DIM + N] -> MLP -> value [E, N];
  "heads": the global state alone through one MLP with N outputs, head i = drone i's value
      (the state lists the drones in a fixed order, so head i knows which drone is its own);
      4x fewer critic samples, so the update is about 1.6x faster on a CPU.
Values are in normalised units when value normalisation is on (``ValueNorm.denormalize``).

Initialisation: orthogonal, gain sqrt(2) for hidden layers, 0.01 for the actor's mean head,
1 for the value head, zero biases.
"""
from __future__ import annotations

import math

import torch
from torch import nn


def mlp(in_dim: int, hidden: list[int], out_dim: int, layernorm: bool = True, out_gain: float = 1.0) -> nn.Sequential:
    layers, d = [], in_dim
    for h in hidden:
        lin = nn.Linear(d, h)
        nn.init.orthogonal_(lin.weight, math.sqrt(2))
        nn.init.zeros_(lin.bias)
        layers += [lin] + ([nn.LayerNorm(h)] if layernorm else []) + [nn.ELU()]
        d = h
    head = nn.Linear(d, out_dim)
    nn.init.orthogonal_(head.weight, out_gain)
    nn.init.zeros_(head.bias)
    return nn.Sequential(*layers, head)


class RunningMeanStd(nn.Module):
    """Running mean / variance over all samples seen (parallel Welford), for observations."""

    def __init__(self, dim: int, eps: float = 1e-5, clip: float = 10.0):
        super().__init__()
        self.eps, self.clip = eps, clip
        self.register_buffer("mean", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("var", torch.ones(dim, dtype=torch.float64))
        self.register_buffer("count", torch.tensor(1e-4, dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        x = x.reshape(-1, self.mean.shape[0]).double()
        self.update_moments(x.mean(0), x.var(0, unbiased=False), x.shape[0])

    @torch.no_grad()
    def update_moments(self, m: torch.Tensor, v: torch.Tensor, n) -> None:
        """Merge a batch of ``n`` samples with mean ``m`` and (biased) variance ``v``."""
        m, v = m.double(), v.double()
        delta, tot = m - self.mean, self.count + n
        self.mean += delta * n / tot
        self.var.copy_((self.var * self.count + v * n + delta ** 2 * self.count * n / tot) / tot)
        self.count.copy_(tot)

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        std = (self.var + self.eps).sqrt().to(x.dtype)
        return ((x - self.mean.to(x.dtype)) / std).clamp(-self.clip, self.clip)


class ValueNorm(nn.Module):
    """Value normalisation as in MAPPO: exponential running mean and mean-of-squares of the
    return targets (weight ``beta`` on the old statistics), debiased like Adam's moments."""

    def __init__(self, beta: float = 0.995, eps: float = 1e-5):
        super().__init__()
        self.beta, self.eps = beta, eps
        self.register_buffer("running_mean", torch.zeros((), dtype=torch.float64))
        self.register_buffer("running_mean_sq", torch.zeros((), dtype=torch.float64))
        self.register_buffer("debias", torch.zeros((), dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        x = x.double()
        self.update_moments(x.mean(), (x ** 2).mean())

    @torch.no_grad()
    def update_moments(self, mean: torch.Tensor, mean_sq: torch.Tensor) -> None:
        b = self.beta
        self.running_mean.mul_(b).add_(mean * (1 - b))
        self.running_mean_sq.mul_(b).add_(mean_sq * (1 - b))
        self.debias.mul_(b).add_(1 - b)

    def stats(self) -> tuple[torch.Tensor, torch.Tensor]:
        d = self.debias.clamp(min=self.eps)
        mean, mean_sq = self.running_mean / d, self.running_mean_sq / d
        var = (mean_sq - mean ** 2).clamp(min=1e-2)
        return mean, var.sqrt()

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        mean, std = self.stats()
        return (x - mean.to(x.dtype)) / std.to(x.dtype)

    def denormalize(self, x: torch.Tensor) -> torch.Tensor:
        mean, std = self.stats()
        return x * std.to(x.dtype) + mean.to(x.dtype)


class Actor(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int = 4, hidden=(256, 128, 128), layernorm: bool = True,
                 init_log_std: float = -0.5, action_bias=None, obs_norm: bool = False):
        super().__init__()
        self.net = mlp(obs_dim, list(hidden), act_dim, layernorm, out_gain=0.01)
        self.log_std = nn.Parameter(torch.full((act_dim,), float(init_log_std)))
        bias = torch.zeros(act_dim) if action_bias is None else torch.as_tensor(action_bias, dtype=torch.float32)
        self.register_buffer("action_bias", bias)
        self.obs_norm = RunningMeanStd(obs_dim) if obs_norm else None

    def mean(self, obs: torch.Tensor) -> torch.Tensor:
        if self.obs_norm is not None:
            obs = self.obs_norm.normalize(obs)
        return self.net(obs) + self.action_bias

    def dist(self, obs: torch.Tensor) -> torch.distributions.Normal:
        mean = self.mean(obs).float()
        return torch.distributions.Normal(mean, self.log_std.exp().expand_as(mean))

    @staticmethod
    def log_prob(dist: torch.distributions.Normal, actions: torch.Tensor) -> torch.Tensor:
        return dist.log_prob(actions).sum(-1)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Deterministic action in [-1, 1] (evaluation)."""
        return self.mean(obs).float().clamp(-1, 1)


class CategoricalActor(nn.Module):
    """Discrete actor (DACOOP's (mu, lambda) grid): obs [.., OBS_DIM] -> the same MLP body as
    :class:`Actor` -> logits [.., num_actions]; the logits head starts with gain 0.01 (a near
    uniform policy). The learner stores the sampled index as a float [.., 1]."""

    def __init__(self, obs_dim: int, num_actions: int = 12, hidden=(256, 128, 128), layernorm: bool = True,
                 obs_norm: bool = False):
        super().__init__()
        if num_actions < 2:
            raise ValueError(f"a categorical actor needs >= 2 actions, got {num_actions}")
        self.num_actions = num_actions
        self.net = mlp(obs_dim, list(hidden), num_actions, layernorm, out_gain=0.01)
        self.obs_norm = RunningMeanStd(obs_dim) if obs_norm else None

    def logits(self, obs: torch.Tensor) -> torch.Tensor:
        if self.obs_norm is not None:
            obs = self.obs_norm.normalize(obs)
        return self.net(obs).float()

    def dist(self, obs: torch.Tensor) -> torch.distributions.Categorical:
        return torch.distributions.Categorical(logits=self.logits(obs))

    @staticmethod
    def log_prob(dist: torch.distributions.Categorical, actions: torch.Tensor) -> torch.Tensor:
        """Log-probabilities [..] of stored actions [.., 1] (float-encoded or long indices)."""
        return dist.log_prob(actions.squeeze(-1).long())

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Deterministic action (the most probable index) [.., 1] as float (evaluation)."""
        return self.logits(obs).argmax(-1, keepdim=True).float()


class Critic(nn.Module):
    def __init__(self, state_dim: int, num_agents: int, hidden=(256, 128, 128), layernorm: bool = True,
                 obs_norm: bool = False, input_mode: str = "state+id"):
        super().__init__()
        if input_mode not in ("state+id", "heads"):
            raise ValueError(f"critic input {input_mode!r}: expected 'state+id' or 'heads'")
        self.num_agents, self.heads = num_agents, input_mode == "heads"
        if self.heads:
            self.net = mlp(state_dim, list(hidden), num_agents, layernorm, out_gain=1.0)
        else:
            self.net = mlp(state_dim + num_agents, list(hidden), 1, layernorm, out_gain=1.0)
        self.register_buffer("agent_ids", torch.eye(num_agents))
        self.obs_norm = RunningMeanStd(state_dim) if obs_norm else None

    def inputs(self, state: torch.Tensor) -> torch.Tensor:
        """state [..., STATE_DIM] -> critic inputs: [..., N, STATE_DIM + N] per agent ("state+id"),
        or [..., STATE_DIM] ("heads")."""
        if self.obs_norm is not None:
            state = self.obs_norm.normalize(state)
        if self.heads:
            return state
        s = state.unsqueeze(-2).expand(*state.shape[:-1], self.num_agents, state.shape[-1])
        ids = self.agent_ids.to(state.dtype).expand(*state.shape[:-1], self.num_agents, self.num_agents)
        return torch.cat([s, ids], -1)

    def value_of_inputs(self, x: torch.Tensor) -> torch.Tensor:
        """Values [..., N] from ``inputs(state)``."""
        out = self.net(x)
        return (out if self.heads else out.squeeze(-1)).float()

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        """Normalised values [..., N] of every drone from the global state [..., STATE_DIM]."""
        return self.value_of_inputs(self.inputs(state))


class TrainedPolicy:
    """Callable obs [E, N, OBS_DIM] -> CTBR actions [E, N, 4], as the learner sends them: not
    clipped (the env's world profile clips them, paper, or maps them as the release does).

    ``deterministic=False`` (default): the policy as trained, actions sampled from N(mean, std),
    from its own generator seeded with ``seed``, restarted at ``seed + eval_seed`` by run_seed for
    every evaluation seed (so each seed's episodes are reproducible on their own);
    ``deterministic=True``: the mean. Policies trained here can depend on their noise: the
    Empty d_c = 0.3 run captured in 100% of episodes sampled and 29% with the mean
    (lab/mappo.md), so sampled is the default."""

    def __init__(self, actor: Actor, meta: dict | None = None, deterministic: bool = False, seed: int = 0):
        self.actor = actor.eval()
        self.meta = meta or {}
        self.device = next(actor.parameters()).device
        self.deterministic, self.seed = deterministic, seed
        self.generator = torch.Generator(device=self.device).manual_seed(seed)

    def reseed(self, eval_seed: int) -> None:
        """Restart the action noise for evaluation seed ``eval_seed`` (run_seed calls it): the noise of
        a fresh policy built with seed ``seed + eval_seed``."""
        self.generator = torch.Generator(device=self.device).manual_seed(self.seed + eval_seed)

    @torch.no_grad()
    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        x = obs.to(self.device)
        mean = self.actor.mean(x).float()
        if self.deterministic:
            return mean.to(obs.device)
        noise = torch.randn(mean.shape, generator=self.generator, device=self.device)
        return (mean + self.actor.log_std.exp() * noise).to(obs.device)
