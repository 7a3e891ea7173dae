"""Networks of the MAPPO learner: a shared Gaussian actor, a centralised critic, normalisers.

Actor: obs [.., OBS_DIM] -> MLP (default [256, 128, 128], each Linear -> LayerNorm -> ELU) -> mean
[.., 4]; the log standard deviation is a state-independent parameter. Actions are sampled from
N(mean, std) and sent to the environment unclipped (its world profile clips them to [-1, 1], paper,
or maps them as the release does: rates unclipped); the sample is what the learner stores and scores
(log-probabilities are those of the Gaussian, so the PPO ratio is exact). TrainedPolicy
(dualcl.policies.checkpoint) samples the same way by default; the mean is its deterministic mode.
The thrust channel's mean starts at the hover thrust (``action_bias``): an untrained actor hovers.

``CategoricalActor`` (``NetworkConfig.action_type = "categorical"``, e.g. DACOOP's (mu, lambda) grid,
dualcl.policies.dacoop): the same MLP body with a logits head (gain 0.01: near uniform at the
start, unless dacoop.start: tuned); the learner stores the sampled index as a float [.., 1].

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

The release's networks (``MAPPOConfig.model = "release"``; issue 37 item 4): :class:`ReleaseActor`
and :class:`ReleaseCritic`, both an :class:`EntityAttentionEncoder` over the drone's own
observation (10 entity tokens: self, 3 teammates, frame, 5 obstacle slots; inactive slots masked)
then a linear head; the critic is per agent on that agent's observation (no centralised state),
log_std starts at 0 and there is no hover bias. See :class:`EntityAttentionEncoder` for the exact
layers and where they differ from the authors' release. :func:`make_actor` builds either actor.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import torch
from torch import nn

from dualcl.config import from_dict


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
    :class:`Actor` -> logits [.., num_actions]; head gain 0.01: near uniform (dacoop.start: tuned
    sets it otherwise, dacoop.start_actor_at). The learner stores the index as a float [.., 1]."""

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
    on_obs = False  # its input is the global state (ReleaseCritic: the agent's own observation)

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


# ---------------------------------------------------------------------- the release's networks
MODELS = ("mlp", "release")  # MAPPOConfig.model


def release_entities(obs_dim: int) -> dict:
    """How the release model splits observation columns into entity tokens (from ``OBS_LAYOUT``):
    ``self`` [29] = own state (23) + evader_rel_pos (3) + evader_rel_vel (3); ``team`` 3 tokens x 3
    (others_rel_pos, one per teammate); ``frame`` [7] = evader_pos, evader_vel, time_fraction;
    ``obstacles`` 5 tokens x 5 (dx, dy, height, radius, active). Each entry is (start, stop) of a
    contiguous column range, plus the token counts / widths and the active flag's index in a slot."""
    from dualcl.env.pursuit import OBS_DIM, OBS_LAYOUT, OBSTACLE_FEATURES, OWN_STATE

    if obs_dim != OBS_DIM:
        raise ValueError(f"the release model splits the {OBS_DIM}-column observation (OBS_LAYOUT) into "
                         f"entities; got obs_dim {obs_dim}")

    def span(names):
        start = OBS_LAYOUT[names[0]].start
        stop = start
        for n in names:
            if OBS_LAYOUT[n].start != stop:
                raise ValueError(f"OBS_LAYOUT: {names} are not contiguous (at {n!r})")
            stop = OBS_LAYOUT[n].stop
        return start, stop

    team, obst = span(["others_rel_pos"]), span(["obstacles"])
    n_obst = (obst[1] - obst[0]) // OBSTACLE_FEATURES
    return {"self": span([n for n, _ in OWN_STATE] + ["evader_rel_pos", "evader_rel_vel"]),
            "team": team, "team_tokens": (team[1] - team[0]) // 3, "team_dim": 3,
            "frame": span(["evader_pos", "evader_vel", "time_fraction"]),
            "obstacles": obst, "obstacle_tokens": n_obst, "obstacle_dim": OBSTACLE_FEATURES,
            "active_index": OBSTACLE_FEATURES - 1,  # per slot: dx, dy, height, radius, active
            "active_columns": [obst[0] + k * OBSTACLE_FEATURES + OBSTACLE_FEATURES - 1 for k in range(n_obst)]}


class PinnedRunningMeanStd(RunningMeanStd):
    """:class:`RunningMeanStd` whose ``pinned`` columns keep mean 0 and var + eps = 1, so
    ``normalize`` passes them through unchanged: the obstacle slots' active flags (0 / 1), which the
    release model's attention mask reads after normalisation. The same buffers (mean, var, count)
    as RunningMeanStd, so the export's normaliser formula (dualcl.deploy.export.MeanGraph) holds."""

    def __init__(self, dim: int, pinned, eps: float = 1e-5, clip: float = 10.0):
        super().__init__(dim, eps, clip)
        self.pinned = list(pinned)
        self._pin()

    @torch.no_grad()
    def _pin(self) -> None:
        self.mean[self.pinned] = 0.0
        self.var[self.pinned] = 1.0 - self.eps

    @torch.no_grad()
    def update_moments(self, m: torch.Tensor, v: torch.Tensor, n) -> None:
        super().update_moments(m, v, n)
        self._pin()


class EntityAttentionEncoder(nn.Module):
    """The release's PartialAttentionEncoder as this project builds it: obs [..., 70] -> [..., 128].

    Exactly (D = ``embed_dim`` = 128, F = ``ff_dim`` = 128; tokens from :func:`release_entities`):
      1. entity embeddings, one Linear -> LayerNorm(D) per entity type (weights shared within a type):
         self  Linear(29, D) on [own state 23, evader_rel_pos 3, evader_rel_vel 3]  -> e_0
         team  Linear(3, D) on each teammate's relative position                   -> e_1..e_3
         frame Linear(7, D) on [evader_pos 3, evader_vel 3, time_fraction 1]         -> e_4
         obstacle Linear(5, D) on each slot's (dx, dy, height, radius, active)      -> e_5..e_9
      2. one-head scaled dot-product attention, the self token as the only query, all 10 tokens as
         keys / values: q = W_q e_0 + b_q, k_j = W_k e_j, v_j = W_v e_j + b_v,
         w = softmax_j(q . k_j / sqrt(D)) over the valid tokens, a = W_o (sum_j w_j v_j) + b_o.
         An obstacle slot whose active flag is <= 0.5 is masked out of the keys (weight exactly 0,
         and its embedding is replaced by zeros before the sum, so whatever numbers an inactive slot
         holds, the output is bit-identical). The self token is always a key, so the softmax is
         never over an empty set (no obstacle at all: the weights spread over self, teammates and
         frame). Computed as w = softmax((E (W_k^T q)) / sqrt(D)), a = W_o (W_v (w^T E) + b_v) + b_o:
         the same numbers as the textbook form (the key bias only adds q . b_k to every score, which
         the softmax cancels, so it is left out; sum_j w_j = 1 carries b_v through), with the
         projections applied to one 128-vector per sample instead of 10.
      3. post-norm transformer block: h = LayerNorm(e_0 + a); out = LayerNorm(h + W_2 GELU(W_1 h + b_1) + b_2),
         W_1: D -> F, W_2: F -> D.
    Initialisation: PyTorch's default for the embeddings, the feed-forward and W_o; Xavier-uniform
    W_q, W_k, W_v and zero attention biases (what ``nn.MultiheadAttention`` does).

    Differences from the release, as far as ../shared/reference-notes.md and release-training.md say:
    its tokens are self [1, 32], others [3, 3], frame [1, 13], cylinders [5, 5]; ours are self [1, 29]
    (this env's own state has 23 numbers), others [3, 3], frame [1, 7] (evader position, velocity, time
    fraction) and obstacles [5, 5] (with an explicit active flag; the release masks inactive slots with
    a fixed value in the observation, and the notes do not say whether its attention masks them as
    ours does). The notes give "feed-forward 128" without its activation or norm placement; GELU and
    post-norm here (the usual transformer layer). The release has no observation normaliser that the
    notes name; ``obs_norm`` here is optional (off by default), with the active flags passed through.
    """

    def __init__(self, obs_dim: int, embed_dim: int = 128, ff_dim: int = 128):
        super().__init__()
        sp = release_entities(obs_dim)
        self.sp, D = sp, embed_dim
        ln = lambda i: nn.Sequential(nn.Linear(i, D), nn.LayerNorm(D))  # noqa: E731
        self.embed_self = ln(sp["self"][1] - sp["self"][0])
        self.embed_team = ln(sp["team_dim"])
        self.embed_frame = ln(sp["frame"][1] - sp["frame"][0])
        self.embed_obstacle = ln(sp["obstacle_dim"])
        self.q_proj, self.k_proj = nn.Linear(D, D), nn.Linear(D, D, bias=False)
        self.v_proj, self.out_proj = nn.Linear(D, D), nn.Linear(D, D)
        for lin in (self.q_proj, self.k_proj, self.v_proj):
            nn.init.xavier_uniform_(lin.weight)
        for lin in (self.q_proj, self.v_proj, self.out_proj):
            nn.init.zeros_(lin.bias)
        self.norm1, self.norm2 = nn.LayerNorm(D), nn.LayerNorm(D)
        self.ff = nn.Sequential(nn.Linear(D, ff_dim), nn.GELU(), nn.Linear(ff_dim, D))
        self.scale = 1.0 / math.sqrt(D)
        self.num_tokens = 1 + sp["team_tokens"] + 1 + sp["obstacle_tokens"]

    def tokens(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(tokens [..., 10, D] in the order self, teammates, frame, obstacles; valid [..., 10] bool)."""
        tokens, active = self._embed(obs)
        always = torch.ones_like(active[..., :1]).expand(*active.shape[:-1], self.num_tokens - active.shape[-1])
        return tokens, torch.cat([always, active], -1)

    def _embed(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(tokens [..., 10, D]; active [..., 5]: the obstacle slots that are keys)."""
        sp = self.sp
        e_self = self.embed_self(obs[..., sp["self"][0]:sp["self"][1]])
        team = obs[..., sp["team"][0]:sp["team"][1]].unflatten(-1, (sp["team_tokens"], sp["team_dim"]))
        e_frame = self.embed_frame(obs[..., sp["frame"][0]:sp["frame"][1]])
        slots = obs[..., sp["obstacles"][0]:sp["obstacles"][1]].unflatten(
            -1, (sp["obstacle_tokens"], sp["obstacle_dim"]))
        active = slots[..., sp["active_index"]] > 0.5
        e_obst = torch.where(active.unsqueeze(-1), self.embed_obstacle(slots), 0.0)
        tokens = torch.cat([e_self.unsqueeze(-2), self.embed_team(team), e_frame.unsqueeze(-2), e_obst], -2)
        return tokens, active

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        tokens, active = self._embed(obs)
        e_self, fixed = tokens[..., 0, :], self.num_tokens - self.sp["obstacle_tokens"]
        qk = self.q_proj(e_self) @ self.k_proj.weight  # [..., D]: q . (W_k e_j) = (W_k^T q) . e_j
        # products and sums, not batched matmuls: a [10, 128] x [128] bmm per sample is ~3.5x slower on a CPU
        scores = (tokens * qk.unsqueeze(-2)).sum(-1) * self.scale  # [..., 10]
        # self, teammates and frame always; obstacle slots where active (no shape-built mask: ONNX batch)
        scores = torch.cat([scores[..., :fixed], scores[..., fixed:].masked_fill(~active, float("-inf"))], -1)
        w = torch.softmax(scores, -1)
        ctx = (w.unsqueeze(-1).to(tokens.dtype) * tokens).sum(-2)  # sum_j w_j e_j
        h = self.norm1(e_self + self.out_proj(self.v_proj(ctx)))
        return self.norm2(h + self.ff(h))


class ReleaseActor(Actor):
    """The release's actor (``MAPPOConfig.model = "release"``): obs [.., 70] ->
    :class:`EntityAttentionEncoder` -> Linear(128, 4) (orthogonal, gain 0.01, zero bias) = the
    Gaussian mean; ``log_std`` a state-independent parameter starting at 0 (std 1); ``action_bias``
    a zero buffer (no hover bias). ``mean`` / ``dist`` / ``log_prob`` / ``forward`` are
    :class:`Actor`'s, so the learner, TrainedPolicy and the export use it as they use Actor
    (``net`` maps normalised obs to the mean before the bias)."""

    def __init__(self, obs_dim: int, act_dim: int = 4, obs_norm: bool = False, embed_dim: int = 128,
                 ff_dim: int = 128):
        nn.Module.__init__(self)
        head = nn.Linear(embed_dim, act_dim)
        nn.init.orthogonal_(head.weight, 0.01)
        nn.init.zeros_(head.bias)
        self.net = nn.Sequential(EntityAttentionEncoder(obs_dim, embed_dim, ff_dim), head)
        self.log_std = nn.Parameter(torch.zeros(act_dim))
        self.register_buffer("action_bias", torch.zeros(act_dim))
        self.obs_norm = (PinnedRunningMeanStd(obs_dim, release_entities(obs_dim)["active_columns"])
                         if obs_norm else None)


class ReleaseCritic(nn.Module):
    """The release's critic (``critic_input: obs``): per agent, on that agent's own observation.
    obs [..., N, 70] -> :class:`EntityAttentionEncoder` (its own weights) -> Linear(128, 1)
    (orthogonal, gain 1, zero bias) -> value [..., N]: agent i's value is a function of obs_i only.
    Same interface as :class:`Critic` (``inputs`` / ``value_of_inputs`` / ``forward``), fed the
    observations instead of the state (``on_obs``)."""

    on_obs, heads = True, False

    def __init__(self, obs_dim: int, obs_norm: bool = False, embed_dim: int = 128, ff_dim: int = 128):
        super().__init__()
        head = nn.Linear(embed_dim, 1)
        nn.init.orthogonal_(head.weight, 1.0)
        nn.init.zeros_(head.bias)
        self.net = nn.Sequential(EntityAttentionEncoder(obs_dim, embed_dim, ff_dim), head)
        self.obs_norm = (PinnedRunningMeanStd(obs_dim, release_entities(obs_dim)["active_columns"])
                         if obs_norm else None)

    def inputs(self, obs: torch.Tensor) -> torch.Tensor:
        """obs [..., N, OBS_DIM] -> critic inputs (the normalised obs, same shape)."""
        return obs if self.obs_norm is None else self.obs_norm.normalize(obs)

    def value_of_inputs(self, x: torch.Tensor) -> torch.Tensor:
        """Values [..., N] from ``inputs(obs)``."""
        return self.net(x).squeeze(-1).float()

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Normalised values [..., N] of every drone from their observations [..., N, OBS_DIM]."""
        return self.value_of_inputs(self.inputs(obs))


def check_model(model: str) -> str:
    if model not in MODELS:
        raise ValueError(f"model {model!r}: expected one of {', '.join(map(repr, MODELS))}")
    return model


def make_actor(model: str, obs_dim: int, act_dim: int = 4, hidden=(256, 128, 128), layernorm: bool = True,
               init_log_std: float = -0.5, action_bias=None, obs_norm: bool = False) -> Actor:
    """The Gaussian actor of ``model``: "mlp" -> :class:`Actor` (all arguments used); "release" ->
    :class:`ReleaseActor` (``hidden``, ``layernorm``, ``init_log_std`` and ``action_bias`` do not
    apply: log_std starts at 0 and the bias is zero, as in the release)."""
    if check_model(model) == "release":
        return ReleaseActor(obs_dim, act_dim, obs_norm)
    return Actor(obs_dim, act_dim, hidden, layernorm, init_log_std, action_bias, obs_norm)


@dataclass
class NetworkConfig:
    """The networks of a policy: the fields of the training config's ``ppo`` section that define them
    (YAML keys ppo.model, ppo.actor_hidden, ...; the paper's defaults), all a reader of a checkpoint or
    an export needs to rebuild its actor. ``model`` "release" ignores the MLP fields (see above)."""

    model: str = "mlp"  # "mlp" or "release" (MODELS)
    actor_hidden: list[int] = field(default_factory=lambda: [256, 128, 128])
    critic_hidden: list[int] = field(default_factory=lambda: [256, 128, 128])
    layernorm: bool = True
    critic_input: str = "state+id"  # or "heads" (see Critic)
    init_log_std: float = -0.5
    hover_bias: bool = True  # the thrust mean starts at the hover thrust
    obs_norm: bool = False
    action_type: str = "gaussian"  # "gaussian" (CTBR) or "categorical" (e.g. DACOOP's weight grid)
    num_actions: int = 12  # categorical only: number of discrete actions

    def __post_init__(self):
        if self.critic_input not in ("state+id", "heads"):
            raise ValueError(f"ppo.critic_input must be 'state+id' or 'heads', got {self.critic_input!r}")
        if self.action_type not in ("gaussian", "categorical"):
            raise ValueError(f"ppo.action_type must be 'gaussian' or 'categorical', got {self.action_type!r}")
        if self.num_actions < 2:
            raise ValueError(f"ppo.num_actions must be >= 2, got {self.num_actions}")
        if self.model not in MODELS:
            raise ValueError(f"ppo.model must be one of {', '.join(map(repr, MODELS))}, got {self.model!r}")
        if self.model == "release" and self.action_type != "gaussian":
            raise ValueError(f"ppo.model 'release' is a Gaussian (CTBR) actor; ppo.action_type "
                             f"{self.action_type!r} needs model 'mlp'")

    @classmethod
    def from_ppo(cls, ppo) -> "NetworkConfig":
        """The network fields of a ``ppo`` section: a saved config's dict (a key it lacks takes the default,
        as in a run from before the key; other keys are PPO's) or an object with these attributes."""
        names = [f.name for f in fields(cls)]
        if isinstance(ppo, dict):
            return from_dict(cls, {k: v for k, v in ppo.items() if k in names}, "ppo.")
        return cls(**{k: getattr(ppo, k) for k in names})

    @classmethod
    def from_export(cls, network: dict) -> "NetworkConfig":
        """The network of an export's policy.json ``network`` entry ("model": "mlp" where it predates the key)."""
        return cls(model=network.get("model", "mlp"), actor_hidden=list(network["hidden"]),
                   layernorm=network["layernorm"], init_log_std=0.0, obs_norm=network["obs_norm"])

    def make_actor(self, obs_dim: int, act_dim: int = 4, action_bias=None) -> nn.Module:  # a fresh actor
        if self.action_type == "categorical":
            return CategoricalActor(obs_dim, self.num_actions, self.actor_hidden, self.layernorm, self.obs_norm)
        return make_actor(self.model, obs_dim, act_dim, self.actor_hidden, self.layernorm, self.init_log_std,
                          action_bias, self.obs_norm)


def load_actor(network: NetworkConfig, state: dict, obs_dim: int, where: str | None = None, what: str = "actor"):
    """The actor of ``network`` holding the weights ``state`` (a checkpoint's learner.actor, an export's
    actor.safetensors): every reader of a trained actor builds it here. Weights that do not fit: a
    ValueError naming ``where`` (``what`` weights), torch's RuntimeError where ``where`` is None."""
    actor = network.make_actor(obs_dim)
    try:
        actor.load_state_dict(state)
    except (KeyError, RuntimeError) as e:
        if where is None:
            raise
        raise ValueError(f"{where}: {what} weights do not match its config: {e}") from None
    return actor
