"""The training config: its schema (``TrainConfig`` and its sections), loading a YAML file as a diff
(from the code's defaults, or from the file its ``base:`` names), the keys a resumed run may change,
the difference of two configs, and the checks of values that span sections.

A config file holds only what differs: with no ``base:`` key, from the defaults below; with
``base: PATH`` (relative to the file's own folder), from that file, itself read the same way (a
chain of bases, a cycle refused by name). Mappings merge key by key, lists and scalars replace;
the command line's ``--set KEY=VALUE`` overrides come last (``load_config``).
"""
from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Literal

from dualcl.config import from_dict
from dualcl.curriculum.dualcl import CURRICULA
from dualcl.env.profiles import GAME_FIELDS, WorldConfig
from dualcl.env.rewards import RewardConfig
from dualcl.files import read_yaml_mapping
from dualcl.policies.dacoop import DACOOPConfig, start_distribution
from dualcl.train.mappo import MAPPOConfig

@dataclass
class TaskConfig:
    scenario: str = "train"  # "train" = the training distribution (0-3 obstacles), or a test scenario / YAML file
    catch_radius: float = 0.12  # d_c [m]
    evader_speed: float = 2.4  # v_e [m/s]


@dataclass
class CurriculumConfig:
    """Which of the paper's four learners trains (dualcl.curriculum.make_curriculum)."""

    kind: str = "none"  # none (MAPPO at task's d_c / v_e) | intrinsic | external | dualcl
    mode: str = "paper"  # paper | release: the defaults of schedule, admission and mixing
    schedule: str | None = None  # intrinsic schedule: paper (21 phases) | release (20)
    # or explicit rows [[d_c, v_e], ...] (a custom schedule, advanced with >= like the paper's; e.g.
    # finer radius steps); when given, ``schedule`` must be unset
    rows: list | None = None
    threshold: float = 0.98  # capture rate that advances the phase (>= paper, > release)
    start_phase: int = 0
    eval_every_frames: int = 5_000_000  # phase evaluations (shared by the workers)
    eval_episodes: int = 1000
    eval_seed: int = 5000  # + the number of the evaluation: fresh tasks each time
    # the phase is judged on the sampled policy, as trained (the spec's default; the release's older
    # files judged the mean capture of training batches, its later scripts the mean action); true =
    # the mean action, which can hold a phase the sampled policy clears (evidence: lab/dualcl.md)
    eval_deterministic: bool = False
    # Not the paper (its Alg. 1 judges one mixed rate): the phase also needs the threshold in each
    # obstacle count 0-3 among the same evaluation episodes (~250 each of 1000), written to
    # RUN/curriculum-by-count.csv, so that no obstacle count carries a phase another fails
    # (evidence: lab/dualcl.md)
    judge_by_count: bool = False
    # The proposer the release's authors ran by hand (not the paper; all off by default; semantics
    # in dualcl.curriculum.intrinsic / dualcl.curriculum.dualcl): after this many failed evaluations
    # in a row, back off to the step's midpoint (an inserted row), never by a half step below
    # min_step [d_c m, v_e m/s] (0 = off)
    adaptive_after: int = 0
    min_step: list[float] = field(default_factory=lambda: [0.005, 0.05])
    grow_after: int = 0  # after this many phases passed at their first evaluation, double the step (0 = off)
    # share of the fresh (Q_valid) tasks drawn from the obstacle counts that failed the last judge by
    # count (the authors' open-arena-only stages, automated; needs judge_by_count; 0 = off)
    failing_class_share: float = 0.0
    # rewards.distance_weight is 0 from this schedule row on (its own rows: inserted ones count as the
    # row they lead to), as the release's first stages shaped and the later ones did not; None = never
    distance_reward_until_phase: int | None = None
    p: float = 0.7  # share of tasks replayed from the archive
    capacity: int = 2000  # archive rows (per worker)
    admission: str | None = None  # paper (uncaptured episodes) | release (closest approach rule)
    mixing: str | None = None  # bernoulli (paper) | split (release)
    # what an archived row replays: spawn (the paper's text: the hard task's start) | closest (the
    # release's code: the positions at the team's closest approach, at zero velocity); None: the
    # admission's own (release -> closest, paper -> spawn); dualcl.curriculum.external
    replay_from: str | None = None
    # Not the paper: how a replay picks its archive row. none (uniform: the paper's and the
    # release's) | learnability (PLR-style: rank weights of the row's capture-rate score p (1 - p),
    # p = (k + 1) / (n + 2) over its replays, mixed with staleness; dualcl.curriculum.external)
    archive_score: str = "none"
    archive_beta: float = 0.3  # rank temperature (Robust PLR / ACCEL)
    archive_rho: float = 0.3  # staleness share (Robust PLR / ACCEL)

    def options(self):
        """The options of this section's kind (dualcl.curriculum.CURRICULA: its options dataclass),
        from the fields it reads; ValueError naming an unknown kind."""
        if self.kind not in CURRICULA:
            raise ValueError(f"curriculum.kind = {self.kind!r}: one of {', '.join(CURRICULA)}")
        options_type = CURRICULA[self.kind][1]
        values = {f.name: getattr(self, f.name) for f in fields(options_type)}
        if "min_step" in values:
            values["min_step"] = tuple(values["min_step"])
        return options_type(**values)


#: The curriculum section's fields that no kind's options hold: which kind, the mode (the defaults
#: the options leave unset) and the phase judge's evaluations. Every kind accepts them; kind none
#: runs no phase judge, so it reads none of them (configs may still set them: nothing happens).
CURRICULUM_COMMON = ("kind", "mode", "eval_every_frames", "eval_episodes", "eval_seed", "eval_deterministic")


def unread_curriculum_fields(cc: CurriculumConfig) -> list[str]:
    """The fields of ``cc`` set away from their default that its kind does not read (neither in its
    options dataclass nor common), in the section's order."""
    read = {f.name for f in fields(CURRICULA[cc.kind][1])} | set(CURRICULUM_COMMON)
    default = CurriculumConfig()
    return [f.name for f in fields(CurriculumConfig)
            if f.name not in read and getattr(cc, f.name) != getattr(default, f.name)]


def check_curriculum_kind(cc: CurriculumConfig) -> None:
    """A new run's curriculum section sets only fields its kind reads: ValueError naming the first
    field that it does not read, its value and the kind (and an unknown kind). Not for a resumed run
    or a saved config, whose values load as they were."""
    cc.options()  # an unknown kind, named
    unread = unread_curriculum_fields(cc)
    if unread:
        key = unread[0]
        owners = [k for k, (_, t) in CURRICULA.items() if key in {f.name for f in fields(t)}]
        raise ValueError(f"curriculum.{key} = {getattr(cc, key)!r} is not read by curriculum.kind {cc.kind!r} "
                         f"(read by kind {' / '.join(owners)}); remove it, or pick a kind that reads it"
                         + (f" (also not read: {', '.join('curriculum.' + k for k in unread[1:])})"
                            if len(unread) > 1 else ""))


@dataclass
class DACOOPGridConfig:
    """DACOOP's discrete action (``policy: dacoop``, dualcl.policies.dacoop): index i ->
    (mu[i // len(lam)], lam[i % len(lam)]) of the APF; the release's grid by default."""

    mu: list[float] = field(default_factory=lambda: [0.0, 1.0])
    lam: list[float] = field(default_factory=lambda: [0.1, 0.3, 0.5, 0.7, 1.0, 1.5])
    # the fresh actor's first distribution (a new run only: resume and init_from load their actor):
    # uniform (near-uniform logits, DACOOP's own start) | tuned (ours, not DACOOP's: start_prob on
    # the grid index of the world profile's tuned APF, the rest even; dualcl.policies.dacoop)
    start: str = "uniform"
    start_prob: float | None = None  # needed by start: tuned (and only there), e.g. 0.9

    def __post_init__(self):
        if self.start not in DACOOP_STARTS:
            raise ValueError(f"dacoop.start = {self.start!r}: expected one of {', '.join(DACOOP_STARTS)}")
        p = self.start_prob
        if p is not None and (isinstance(p, bool) or not isinstance(p, (int, float)) or not 0.0 < p < 1.0):
            raise ValueError(f"dacoop.start_prob = {p!r}: a probability in (0, 1)")

    def grid(self):
        return DACOOPConfig(tuple(self.mu), tuple(self.lam))

    def start_probs(self, apf):
        """None (start: uniform), or float64 [A]: start_prob on the grid index of ``apf``'s own
        (mu, lam), the rest even (refused, naming both, when the grid lacks that pair). A new run
        calls it before its first env-step: start_prob must be given with tuned, and only then."""
        if (self.start_prob is None) != (self.start == "uniform"):
            raise ValueError(f"dacoop.start = {self.start!r} with dacoop.start_prob = {self.start_prob!r}: start "
                             "tuned needs a start_prob, start uniform takes none")
        if self.start == "uniform":
            return None
        return start_distribution(self.grid(), apf, float(self.start_prob))


DACOOP_STARTS = ("uniform", "tuned")


POLICY_KINDS = ("mappo", "dacoop")


@dataclass
class LoggingConfig:
    """Besides the CSVs: TensorBoard events always (dualcl.train.runlog); W&B in offline mode only."""

    wandb: Literal["off", "offline"] = "off"  # offline: the `wandb` extra; nothing leaves the machine

    def __post_init__(self):
        if self.wandb is False:  # YAML reads a bare `off` as false
            self.wandb = "off"
        if self.wandb not in ("off", "offline"):
            raise ValueError(f"logging.wandb must be 'off' or 'offline', got {self.wandb!r}")


@dataclass
class TrainConfig:
    seed: int = 0
    frames: int = 200_000_000  # env-steps to train for
    device: str = "cpu"
    threads: int = 0  # torch intra-op threads per process; 0 = torch's default (1 when workers > 1)
    workers: int = 1  # data-parallel processes, each with num_envs / workers envs (dualcl.train.distributed)
    episode_length: int = 800  # T
    world: WorldConfig = field(default_factory=WorldConfig)  # profile "release" (default) or "paper"
    task: TaskConfig = field(default_factory=TaskConfig)
    # what the actor's action drives: "mappo" = CTBR commands (Gaussian head), "dacoop" = each drone's
    # APF weights from the ``dacoop`` grid (categorical head, ppo.action_type categorical)
    policy: str = "mappo"
    dacoop: DACOOPGridConfig = field(default_factory=DACOOPGridConfig)
    # warm start: a run folder / checkpoint whose actor, critic and normalisers this new run starts
    # from (same networks and world; Adam state, counters, envs and curriculum start fresh), e.g. to
    # go on from a long run with another curriculum (as the release ran its stages from `model_dir`)
    init_from: str | None = None
    rewards: RewardConfig = field(default_factory=RewardConfig)
    ppo: MAPPOConfig = field(default_factory=MAPPOConfig)
    curriculum: CurriculumConfig = field(default_factory=CurriculumConfig)
    compile_env: bool = False  # torch.compile the environment step
    # measure bf16 against fp32 matmuls at start-up and set ppo.bf16 / ppo.bf16_rollout to the faster
    # (dualcl.train.precision; the choice goes to precision.json and may differ after a resume elsewhere)
    auto_precision: bool = False
    eval_every_frames: int = 5_000_000  # periodic evaluation (0 = off)
    eval_episodes: int = 200
    eval_seeds: list[int] = field(default_factory=lambda: [1000])
    final_eval_episodes: int = 1000  # after the last update (0 = off)
    final_eval_seeds: list[int] = field(default_factory=lambda: [0, 1, 2])
    eval_deterministic: bool = False  # evaluate the mean action instead of the sampled policy as trained
    checkpoint_minutes: float = 5.0
    max_minutes: float = 0.0  # stop after this much training wall-clock (0 = only ``frames`` stops)
    logging: LoggingConfig = field(default_factory=LoggingConfig)


# Keys that may change between a run and its resumption without making it another run.
RUN_LOCAL_KEYS = ("frames", "device", "threads", "eval_every_frames", "eval_episodes", "eval_seeds",
                  "final_eval_episodes", "final_eval_seeds", "checkpoint_minutes", "max_minutes", "eval_deterministic",
                  "logging")

#: the top-level key of a config file that names the file it is a diff from
BASE_KEY = "base"


def merge_config(base: dict, diff: dict) -> dict:
    """``diff`` over ``base`` (neither is changed): mappings merge key by key, recursively; a list
    or a scalar in ``diff`` replaces ``base``'s value whole."""
    out = dict(base)
    for key, value in diff.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge_config(out[key], value)
        else:
            out[key] = value
    return out


def read_config_file(path: str | Path) -> dict:
    """The mapping a config file stands for: its ``base:`` chain read first (each base relative to
    the folder of the file that names it), this file's keys merged over it; no ``base`` key left.
    A cycle of bases and a missing base file are refused, one line naming the files."""
    return _read_chain(Path(path), ())


def _read_chain(path: Path, chain: tuple[Path, ...]) -> dict:
    """read_config_file of ``path``, reached through the files ``chain`` (resolved paths)."""
    here = path.resolve()
    if here in chain:
        names = " -> ".join(str(p) for p in (*chain, here))
        raise ValueError(f"config file {path}: its base chain is a cycle: {names}")
    data = read_yaml_mapping(path, "config file")
    if BASE_KEY not in data:
        return data
    base = data.pop(BASE_KEY)
    if not isinstance(base, str) or not base.strip():
        raise ValueError(f"config file {path}: base = {base!r}: expected the path of a config file "
                         "(relative to this file's folder)")
    base_path = path.parent / base
    if not base_path.is_file():
        raise FileNotFoundError(f"config file {path}: its base {base_path} does not exist")
    return merge_config(_read_chain(base_path, (*chain, here)), data)


def load_config(path: str | Path | None, overrides: dict | None = None) -> TrainConfig:
    """TrainConfig from a YAML file (its ``base:`` chain merged, unknown keys refused, naming the
    key) plus overrides (dotted keys, applied last)."""
    data = {}
    if path is not None:
        data = read_config_file(path)
    for key, value in (overrides or {}).items():
        *parents, leaf = key.split(".")
        node = data
        for part in parents:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ValueError(f"override {key!r}: {part!r} is not a config section")
        node[leaf] = value
    return from_dict(TrainConfig, data)


#: Speed switches that change the arithmetic only, not the run: a resumed run may set them otherwise
#: (another machine: bf16 where it is native, fp32 elsewhere; compile where a compiler exists).
SPEED_KEYS = ("ppo.bf16", "ppo.bf16_rollout", "ppo.compile", "ppo.micro_batch", "compile_env")
#: How the curriculum judges a phase, not what the run has trained so far: `dualcl train --resume
#: RUN --set KEY=VALUE` may change them (recorded in RUN/changes.csv by dualcl.cli.train).
JUDGE_KEYS = ("curriculum.eval_deterministic", "curriculum.judge_by_count")
#: Optimiser settings a resumed run may change from its checkpoint's frame on: a schedule made by
#: hand (a learning-rate drop on a plateau; the paper's PPO runs at a constant rate). Recorded like
#: JUDGE_KEYS in RUN/changes.csv; the learner applies the new rate to the restored Adam state.
SCHEDULE_KEYS = ("ppo.lr", "ppo.entropy_coef", "ppo.actor_lr_scale")
#: What the curriculum feeds the learner from the change on (an arm of an experiment warm-started
#: from a run's checkpoint): what an archive row replays from, how a replay picks its row (the
#: rows' replay statistics are in the checkpoint either way). Recorded like JUDGE_KEYS.
CURRICULUM_KEYS = ("curriculum.replay_from", "curriculum.archive_score", "curriculum.archive_beta",
                   "curriculum.archive_rho")
#: The proposer's options a warm-started arm (or a resumed run) may switch on from the change on
#: (their state, inserted rows and failing counts included, is in the checkpoint either way).
PROPOSER_KEYS = ("curriculum.adaptive_after", "curriculum.min_step", "curriculum.grow_after",
                 "curriculum.failing_class_share", "curriculum.distance_reward_until_phase")
CURRICULUM_KEYS = CURRICULUM_KEYS + PROPOSER_KEYS
#: World fields a warm-started arm may switch from its checkpoint's frame on, which change the game
#: itself (the evader's law): a resumed run takes them only with `--switch-world` as well as
#: `--set`, and records them like JUDGE_KEYS. Everything else about the world stays the run's.
WORLD_SWITCH_KEYS = tuple(f"world.{f}" for f in GAME_FIELDS)  # ("world.evader_law",)
#: every key `dualcl train --resume RUN --set KEY=VALUE` may change and records
RECORDED_KEYS = JUDGE_KEYS + SCHEDULE_KEYS + CURRICULUM_KEYS + WORLD_SWITCH_KEYS


def config_diff(a: dict, b: dict, prefix: str = "") -> list[str]:
    """Dotted keys whose values differ (ignoring RUN_LOCAL_KEYS at the top level, SPEED_KEYS and RECORDED_KEYS).
    ``a`` is the saved config: a key it lacks (added to the code after the run started) counts as
    equal to ``b``'s value, so older runs resume with the new key at its current default."""
    out = []
    for k in sorted(set(a) | set(b)):
        if not prefix and k in RUN_LOCAL_KEYS or f"{prefix}{k}" in SPEED_KEYS + RECORDED_KEYS or k not in a:
            continue
        va, vb = a.get(k), b.get(k)
        if isinstance(va, dict) and isinstance(vb, dict):
            out += config_diff(va, vb, f"{prefix}{k}.")
        elif va != vb:
            out.append(f"{prefix}{k}: {va!r} there, {vb!r} here")
    return out



def check_proposer(cfg: TrainConfig) -> None:
    """The proposer's options (curriculum.adaptive_after ... distance_reward_until_phase): one
    ValueError naming the key and the value, whatever the kind; a non-default value needs an
    intrinsic curriculum (and failing_class_share the judge by count, distance_reward_until_phase
    the distance reward), since it would do nothing otherwise."""
    cc = cfg.curriculum
    for key in ("adaptive_after", "grow_after"):
        v = getattr(cc, key)
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise ValueError(f"curriculum.{key} = {v!r}: an integer >= 0 (0 = off)")
    m = cc.min_step
    if not (isinstance(m, (list, tuple)) and len(m) == 2 and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and x > 0 for x in m)):
        raise ValueError(f"curriculum.min_step = {m!r}: expected [d_c step > 0, v_e step > 0]")
    s = cc.failing_class_share
    if isinstance(s, bool) or not isinstance(s, (int, float)) or not 0.0 <= s <= 1.0:
        raise ValueError(f"curriculum.failing_class_share = {s!r}: a share of the fresh tasks in [0, 1] (0 = off)")
    u = cc.distance_reward_until_phase
    if u is not None and (isinstance(u, bool) or not isinstance(u, int) or u < 0):
        raise ValueError(f"curriculum.distance_reward_until_phase = {u!r}: a phase >= 0, or null (never)")
    on = {"adaptive_after": cc.adaptive_after != 0, "grow_after": cc.grow_after != 0,
          "failing_class_share": s != 0, "distance_reward_until_phase": u is not None}
    for key, value in on.items():
        if value and cc.kind not in ("intrinsic", "dualcl"):
            raise ValueError(f"curriculum.{key} = {getattr(cc, key)!r} needs an intrinsic curriculum: "
                             f"curriculum.kind intrinsic or dualcl, got {cc.kind!r}")
    if s != 0 and not cc.judge_by_count:
        raise ValueError(f"curriculum.failing_class_share = {s!r} needs curriculum.judge_by_count = true "
                         "(the judge by count names the failing obstacle counts)")
    if u is not None and not cfg.rewards.distance_shaping:
        raise ValueError(f"curriculum.distance_reward_until_phase = {u!r} needs rewards.distance_shaping = true "
                         "(there is no distance reward to switch off)")



def check_policy(cfg: TrainConfig) -> None:
    """``policy`` and ``ppo.action_type`` / ``ppo.num_actions`` must agree (one line naming the values)."""
    if cfg.policy not in POLICY_KINDS:
        raise ValueError(f"policy = {cfg.policy!r}: expected one of {', '.join(POLICY_KINDS)}")
    if cfg.policy == "dacoop":
        n = cfg.dacoop.grid().num_actions
        if cfg.ppo.action_type != "categorical" or cfg.ppo.num_actions != n:
            raise ValueError(f"policy = dacoop needs ppo.action_type = categorical and ppo.num_actions = {n} "
                             f"(the {len(cfg.dacoop.mu)} x {len(cfg.dacoop.lam)} grid), got "
                             f"{cfg.ppo.action_type!r} and {cfg.ppo.num_actions}")
    elif cfg.ppo.action_type != "gaussian":
        raise ValueError(f"ppo.action_type = {cfg.ppo.action_type!r} needs a discrete-action env: set policy = "
                         "dacoop (policy = mappo drives CTBR commands with the Gaussian head)")



def check_workers(cfg: TrainConfig) -> None:
    if cfg.workers < 1 or cfg.ppo.num_envs % cfg.workers:
        raise ValueError(f"workers = {cfg.workers}: must be >= 1 and divide ppo.num_envs = {cfg.ppo.num_envs}")
    local = cfg.ppo.num_envs // cfg.workers * cfg.ppo.rollout_steps
    if local < cfg.ppo.minibatches:
        raise ValueError(f"{cfg.workers} workers x {cfg.ppo.minibatches} minibatches: each worker's "
                         f"{local} env-steps per rollout cannot make {cfg.ppo.minibatches} minibatches")


SCENARIO_DIGEST_NAME = "scenario.sha256"  # the run's scenario file's SHA-256, "<hex>  <path>"


def scenario_digest(scenario) -> str | None:
    """SHA-256 (hex) of a .yaml/.yml scenario file, None for a named scenario or a missing file."""
    text = str(scenario)
    if not text.lower().endswith((".yaml", ".yml")) or not Path(text).is_file():
        return None
    return hashlib.sha256(Path(text).read_bytes()).hexdigest()

