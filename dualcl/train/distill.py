"""``dualcl distill``: teach a trained actor a scripted skill by DAgger, keeping what it already does.

Why it exists: the DualCL run in the paper's world never learned to catch in the open arena (0.160 at
d_c 0.198, 0.001 at the target) although its archive was full of open-arena tasks, while a scripted
team of wall posts and a chaser catches ~0.9 there at d_c 0.198 (lab/dualcl.md). This copies
that skill into the trained actor so that PPO can go on from it (``dualcl train --set init_from=OUT``).
It is not part of the paper's method: a run warm-started from a distilled actor is "DualCL with a
demonstration", and its results pages say so.

The teacher, per episode: the built-in ``teacher`` policy (default ``posts``,
dualcl.policies.scripted.WallPostsPolicy, the kept runs' teacher; ``posts-assigned``, its roles kept
stable, catches more: 0.97 against 0.89 in the open arena at d_c 0.198, AMD EPYC) where the layout has no obstacle, the ``central_teacher``
(e.g. ``cage``, CentralCagePolicy; none by default) where one tall cylinder stands alone in the centre
(only where the training distribution draws that layout: a share played in 1-Central Tower, a test
scenario, is refused; it is measured each round, never played for labels), the ``low_central_teacher``
(e.g. ``lid``) over one low central cylinder alone (a ``low_central_share`` played there), and the source actor's own
mean action elsewhere (so the obstacle skill is a target too, not something to forget; or another
trained actor's, ``obstacle_source``). With ``extra_catch_radius`` a share of the training tasks is
played at a second d_c (the observation holds no d_c: states that only a smaller d_c reaches are
labelled only if they are played). ``anchor_scenarios`` (scenario layout files of one's own, e.g. with 4
or 5 obstacles, which the training distribution never holds; never a test scenario nor a file that
repeats one's obstacles: test layouts measure generalisation) are played too and labelled as the
other obstacle layouts, so the student keeps what the source does there. DAgger (Ross
et al. 2011): round 0 plays the teacher; every later round plays the student (its sampled actions),
labels the states it visits with the teacher's actions, and adds them to the data; the student's mean
is fitted to all the data so far by mean squared error over the four action components (Adam, cosine
learning-rate decay). Plain behaviour cloning (round 0 alone) does not work here: the clone catches
0.01 in the open arena, because its small errors put the drones in states the teacher never visits;
with the student's states labelled it catches 0.48 after round 2 and 0.87 after round 3 (an
open-arena-only run, d_c 0.198; lab/dualcl.md, "DualCL with a demonstration").

Everything is saved as it is produced: after every round OUT/checkpoint.pt (a run folder that
``dualcl eval --policy OUT`` and ``init_from`` read: the source checkpoint with the actor replaced and
the optimiser state dropped) and a row of OUT/distill.csv. An interrupted distillation is started again
(it takes minutes, not hours).
"""
from __future__ import annotations

import copy
import csv
import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from tqdm import tqdm

from dualcl.env.profiles import WorldConfig
from dualcl.env.pursuit import OBS_LAYOUT, EnvConfig, PursuitEvasionEnv
from dualcl.env.scenario_specs import Obstacle, ScenarioSpec
from dualcl.env.scenarios import ScenarioSampler, TrainingTaskSampler
from dualcl.env.task import TaskBatch
from dualcl.eval.evaluate import evaluate, run_metadata
from dualcl.env.scenarios import sampler_for
from dualcl.policies.checkpoint import TrainedPolicy
from dualcl.sim.geometry import ARENA_HEIGHT, LOW_HEIGHT, MAX_OBSTACLES
from dualcl.policies import checkpoint as ckpt_format
from dualcl.train import checkpoint as ckpt

CSV_NAME = "distill.csv"
CSV_FIELDS = ["round", "samples", "mse", "open_capture_rate", "mixed_capture_rate", "central_capture_rate",
              "low_central_capture_rate", "extra_radius_capture_rate", "wall_s"]
#: the layout the central teacher takes: one tall cylinder in the centre cell and nothing else
CENTRAL_SCENARIO = "1-central-tower"
#: the layout the low-central teacher takes: one low cylinder (flown over) in the centre cell alone, a
#: layout of the training distribution (~2.5 % of it) that no named test scenario holds
LOW_CENTRAL_SPEC = ScenarioSpec("low-central-cylinder", (Obstacle(0.0, 0.0, LOW_HEIGHT),))


@dataclass
class DistillConfig:
    # defaults: the run kept in runs-kept/distill-posts-s0 (its README)
    source: str  # run folder / checkpoint of a trained MAPPO actor: the student's start and the obstacle teacher
    teacher: str = "posts"  # built-in policy that teaches the obstacle-free layouts
    # built-in policy that labels the layouts of one tall central cylinder alone (e.g. cage; None: the
    # source's own actions there), where the training distribution draws that layout. central_share
    # must stay 0: that layout is 1-Central Tower's, a test scenario, and test layouts never enter a
    # distillation (the kept runs distill-cage-s0 / -assigned* / -lid-s0 played 0.25 there before this
    # rule; their READMEs say so). The field stays so that those runs' recorded configs still read.
    central_teacher: str | None = None
    central_share: float = 0.0
    # the same for one low cylinder (0.6 m) alone in the centre (e.g. lid; None: the source's actions)
    low_central_teacher: str | None = None
    low_central_share: float = 0.15
    # the trained actor whose mean action labels the layouts with obstacles (None: the source). A
    # distillation from a distilled student can so keep an earlier policy's obstacle skill as the target
    obstacle_source: str | None = None
    # a second d_c for a share of the training-distribution episodes (None: all at catch_radius). The
    # observation holds no d_c, so the states of the longer episodes at a smaller d_c (the target's) are
    # unlabelled unless they are played: distilled at 0.198 alone, 5-Central Tower at the target fell
    # 0.88 -> 0.64 (AMD EPYC; lab/dualcl.md, "The posts' roles kept stable")
    extra_catch_radius: float | None = None
    extra_radius_share: float = 0.5
    # named test scenarios played too, at catch_radius, labelled as every layout with obstacles is (the
    # obstacle source's mean action): 4-Curve Search and 5-Central Tower hold 4 and 5 obstacles, which the training
    # distribution (0-3) never does, so a distillation never labels them and the student's skill there
    # drifts (5-Central Tower at the target 0.995 -> 0.893 -> 0.481 over two distillations without them)
    anchor_scenarios: tuple[str, ...] = ()
    anchor_share: float = 0.2  # of each round's episodes, split evenly among the anchor scenarios
    catch_radius: float = 0.198  # d_c of the tasks played (phase 19 of the paper schedule)
    evader_speed: float = 2.4
    rounds: int = 8  # DAgger rounds (round 0 plays the teacher)
    envs: int = 1024  # episodes per round, all in parallel
    sample_every: int = 2  # keep every k-th step's observations
    epochs: int = 3  # passes over all the data so far, per round
    batch_size: int = 2048
    lr: float = 1e-3  # Adam, cosine-decayed to 0 within each round
    # log std of the yaw-rate noise in the DAgger rollouts (the teacher holds its heading; the source's
    # is 1.70 = e^0.53); None: the source's. The student keeps the source's std (only its mean is fitted):
    # with the yaw-rate std of 0.05 kept, fp32 PPO from the distilled actor clipped 28-57 % of its samples,
    # with the source's 11-24 %, and the distilled actor catches the same with either (0.845 / 0.835 in
    # the open arena at d_c 0.198, 200 episodes; AMD EPYC, lab/dualcl.md)
    rollout_yaw_log_std: float | None = -3.0
    eval_episodes: int = 200  # per evaluation (open arena and the whole training distribution), sampled actions
    seed: int = 0

    def check(self) -> None:
        """ValueError naming the bad value, before any work starts."""
        for name in ("rounds", "envs", "sample_every", "epochs", "batch_size", "eval_episodes"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"distill: {name} must be >= 1, got {getattr(self, name)}")
        if not (self.catch_radius > 0 and math.isfinite(self.catch_radius)):
            raise ValueError(f"distill: catch_radius must be a positive number of metres, got {self.catch_radius}")
        if not (self.evader_speed >= 0 and math.isfinite(self.evader_speed)):
            raise ValueError(f"distill: evader_speed must be >= 0, got {self.evader_speed}")
        from dualcl.env.scenarios import check_plausible  # one step crossing an obstacle or the arena's radius
        check_plausible(self.catch_radius, self.evader_speed, TrainingTaskSampler(self.catch_radius, self.evader_speed),
                        where="the training distribution", flag="distill: evader_speed")
        if not (self.lr > 0 and math.isfinite(self.lr)):
            raise ValueError(f"distill: lr must be > 0, got {self.lr}")
        for name in ("central_share", "low_central_share"):
            if not 0 <= getattr(self, name) < 1:
                raise ValueError(f"distill: {name} must be in [0, 1), got {getattr(self, name)}")
        if self.central_share > 0:
            raise ValueError(f"distill: central_share = {self.central_share:g} would play that share of each round in "
                             f"{CENTRAL_SCENARIO!r}, a test scenario: test layouts never enter a distillation (they "
                             "measure generalisation); the central teacher labels that layout only where the "
                             "training distribution draws it (central_share 0)")
        if not 0 <= self.anchor_share < 1:
            raise ValueError(f"distill: anchor_share must be in [0, 1), got {self.anchor_share}")
        from dualcl.env.scenario_specs import SCENARIO_NAMES, load_scenario_file, test_layout_of
        for name in self.anchor_scenarios:  # layout files of one's own; never a test layout
            if name in SCENARIO_NAMES:
                raise ValueError(f"distill: anchor scenario {name!r} is a test scenario: test layouts never enter a "
                                 "distillation (they measure generalisation); give a layout file of your own")
            spec = load_scenario_file(name)  # FileNotFoundError / ValueError name a bad file
            same = test_layout_of(spec)
            if same is not None:
                raise ValueError(f"distill: anchor layout {name} repeats the test scenario {same!r}'s obstacles: test "
                                 "layouts never enter a distillation (they measure generalisation)")
        if self.extra_catch_radius is not None and not (self.extra_catch_radius > 0 and math.isfinite(self.extra_catch_radius)):
            raise ValueError(f"distill: extra_catch_radius must be a positive number of metres, got {self.extra_catch_radius}")
        if not 0 <= self.extra_radius_share <= 1:
            raise ValueError(f"distill: extra_radius_share must be in [0, 1], got {self.extra_radius_share}")


def open_layout(obs: torch.Tensor) -> torch.Tensor:
    """[E, N] bool: the drone's layout has no active obstacle (its observation's obstacle slots)."""
    slots = obs[..., OBS_LAYOUT["obstacles"]].reshape(*obs.shape[:2], MAX_OBSTACLES, -1)
    return slots[..., -1].sum(-1) == 0


def central_tower_layout(obs: torch.Tensor, tol: float = 0.05, tall: bool = True) -> torch.Tensor:
    """[E, N] bool: the layout is one tall cylinder (reaching the ceiling; with ``tall=False`` one lower
    than that, flown over) at the arena's centre and nothing else (the slots hold each obstacle's
    position relative to the drone)."""
    slots = obs[..., OBS_LAYOUT["obstacles"]].reshape(*obs.shape[:2], MAX_OBSTACLES, -1)
    active = slots[..., -1] > 0.5
    centre = (slots[..., :2] + obs[..., None, OBS_LAYOUT["pos"]][..., :2]).norm(dim=-1) < tol
    height_ok = slots[..., 2] >= ARENA_HEIGHT - tol
    return (active.sum(-1) == 1) & (active & centre & (height_ok if tall else ~height_ok)).any(-1)


class MixedTeacher:
    """``open_teacher`` in obstacle-free layouts, ``central_teacher`` (if any) where one tall cylinder
    stands alone in the centre, ``low_central_teacher`` (if any) where one low cylinder does, ``actor``'s
    mean action elsewhere."""

    def __init__(self, open_teacher, actor, central_teacher=None, low_central_teacher=None):
        self.open_teacher, self.actor, self.central_teacher = open_teacher, actor, central_teacher
        self.low_central_teacher = low_central_teacher

    @torch.no_grad()
    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        out = torch.where(open_layout(obs)[..., None], self.open_teacher(obs), self.actor.mean(obs).float())
        if self.central_teacher is not None:
            out = torch.where(central_tower_layout(obs)[..., None], self.central_teacher(obs), out)
        if self.low_central_teacher is not None:
            out = torch.where(central_tower_layout(obs, tall=False)[..., None], self.low_central_teacher(obs), out)
        return out


class SharedSampler:
    """``share`` of each batch (rounded) from ``extra``, the rest from ``base``, in that order."""

    def __init__(self, base, extra, share: float):
        self.base, self.extra, self.share = base, extra, share

    def sample(self, n: int, generator: torch.Generator):
        k = int(round(self.share * n))
        parts = [self.base.sample(n - k, generator)] + ([self.extra.sample(k, generator)] if k else [])
        return TaskBatch.cat(parts) if len(parts) > 1 else parts[0]


def collect(student, teacher, sampler, envs: int, seed: int, config: EnvConfig, sample_every: int,
            play_teacher: bool, rollout_yaw_log_std: float | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """One round's data: ``envs`` episodes of tasks from ``sampler`` (seeded), played by the teacher
    or by the student's sampled actions; returns (observations [M, OBS_DIM], teacher actions [M, 4])
    of every ``sample_every``-th step."""
    tasks = sampler.sample(envs, torch.Generator().manual_seed(seed))
    env = PursuitEvasionEnv(envs, config, seed=seed)
    obs, _ = env.reset(tasks, seed=seed)
    noise = torch.Generator().manual_seed(seed + 1)
    std = student.log_std.detach().exp().clone()
    if rollout_yaw_log_std is not None:  # the student's own std is kept; only the rollouts fly steadier
        std[2] = math.exp(rollout_yaw_log_std)
    xs, ys = [], []
    for t in range(config.episode_length):
        label = teacher(obs)
        if t % sample_every == 0:
            xs.append(obs.reshape(-1, obs.shape[-1]).clone())
            ys.append(label.reshape(-1, label.shape[-1]).clone())
        if play_teacher:
            action = label
        else:
            with torch.no_grad():
                mean = student.mean(obs).float()
            action = mean + std * torch.randn(mean.shape, generator=noise)
        obs = env.step(action).obs
    return torch.cat(xs), torch.cat(ys)


def fit(student, x: torch.Tensor, y: torch.Tensor, epochs: int, batch_size: int, lr: float, seed: int) -> float:
    """Fit the student's mean to y by MSE; returns the last epoch's mean loss."""
    params = [p for n, p in student.named_parameters() if n != "log_std"]
    opt = torch.optim.Adam(params, lr=lr)
    steps = epochs * math.ceil(len(x) / batch_size)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
    g = torch.Generator().manual_seed(seed)
    student.train()
    for _ in range(epochs):
        perm, total = torch.randperm(len(x), generator=g), 0.0
        for i in range(0, len(x), batch_size):
            idx = perm[i:i + batch_size]
            loss = ((student.mean(x[idx]).float() - y[idx]) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += loss.item() * len(idx)
    student.eval()
    return total / len(x)


def save_student(out: Path, student, tensors: dict, meta: dict, cfg: DistillConfig, row: dict) -> None:
    """The source checkpoint with the student's actor (no optimiser state) and where it came from."""
    learner = {k: v for k, v in tensors["learner"].items() if k != "optimizer"}
    learner["actor"] = copy.deepcopy(student.state_dict())
    meta = dict(meta, distilled={"config": asdict(cfg), "round": row})
    ckpt.save_checkpoint(out, {**tensors, "learner": learner}, meta)


def build_teacher(cfg: DistillConfig, source: TrainedPolicy) -> MixedTeacher:
    """The round's labeller: cfg.teacher in the open arena, cfg.central_teacher round a lone central
    tower, cfg.low_central_teacher over a lone low central cylinder, the obstacle source's (default: the
    source's) mean action elsewhere."""
    from dualcl.policies.registry import resolve_policy
    central = resolve_policy(cfg.central_teacher) if cfg.central_teacher else None
    low_central = resolve_policy(cfg.low_central_teacher) if cfg.low_central_teacher else None
    obstacle_source = resolve_policy(cfg.obstacle_source) if cfg.obstacle_source else source
    if not isinstance(obstacle_source, TrainedPolicy):
        raise ValueError(f"distill: obstacle_source {cfg.obstacle_source!r} is not a trained MAPPO actor")
    return MixedTeacher(resolve_policy(cfg.teacher), copy.deepcopy(obstacle_source.actor).eval(), central,
                        low_central)


def build_sampler(cfg: DistillConfig, config: EnvConfig):
    """The rounds' tasks: the training distribution at catch_radius (an extra_radius_share of it at
    extra_catch_radius, when given), then a low_central_share over a lone low central cylinder when a
    low-central teacher is given, then the anchor layouts (files of one's own). No test scenario: a
    central teacher labels 1-Central Tower's layout only where the training distribution draws it."""
    weighting = config.world.layout_weighting
    sampler = TrainingTaskSampler(cfg.catch_radius, cfg.evader_speed, layout_weighting=weighting)
    if cfg.extra_catch_radius is not None and cfg.extra_radius_share > 0:
        sampler = SharedSampler(sampler, TrainingTaskSampler(cfg.extra_catch_radius, cfg.evader_speed,
                                                             layout_weighting=weighting), cfg.extra_radius_share)
    if cfg.low_central_teacher is not None and cfg.low_central_share > 0:
        # of the whole batch: the samplers so far get the rest (their shares are of what they get)
        sampler = SharedSampler(sampler, low_central_sampler(cfg.catch_radius, cfg.evader_speed),
                                cfg.low_central_share)
    if cfg.anchor_scenarios and cfg.anchor_share > 0:
        # the anchors last, anchor_share of the whole batch in all: the k-th of n wraps takes its share of
        # what the later wraps leave, so each scenario gets anchor_share / n of the batch
        n = len(cfg.anchor_scenarios)
        for k, name in enumerate(cfg.anchor_scenarios):
            left = 1 - cfg.anchor_share * (n - 1 - k) / n  # the share of the batch this wrap sees
            sampler = SharedSampler(sampler, sampler_for(name, cfg.catch_radius, cfg.evader_speed, config=config),
                                    cfg.anchor_share / n / left)
    return sampler


def low_central_sampler(catch_radius: float, evader_speed: float) -> ScenarioSampler:
    """Tasks over a lone low central cylinder (grid spawns, as in training)."""
    return ScenarioSampler(LOW_CENTRAL_SPEC, catch_radius, evader_speed)


def distill(cfg: DistillConfig, out: Path, threads: int | None = None, progress: bool = True) -> list[dict]:
    """Run the DAgger rounds; returns the rows of OUT/distill.csv."""
    cfg.check()
    if threads is not None and int(threads) < 1:  # torch.set_num_threads(-2) is a RuntimeError traceback
        raise ValueError(f"distill: threads must be >= 1, got {threads}")
    from dualcl.policies.registry import BUILTIN_POLICIES, resolve_policy, shipped_path
    for name in ("teacher", "central_teacher", "low_central_teacher"):
        if getattr(cfg, name) is not None and getattr(cfg, name) not in BUILTIN_POLICIES:
            raise ValueError(f"distill: {name} {getattr(cfg, name)!r} is not a built-in policy "
                             f"({', '.join(sorted(BUILTIN_POLICIES))})")
    source = resolve_policy(cfg.source)  # FileNotFoundError / ValueError name a bad source
    if not isinstance(source, TrainedPolicy):
        raise ValueError(f"distill: source {cfg.source!r} is not a trained MAPPO actor")
    tensors, meta = ckpt_format.load_checkpoint(Path(shipped_path(cfg.source)))
    out = Path(out)
    if (out / ckpt.CHECKPOINT_NAME).exists():
        raise ValueError(f"distill: {out} already holds a checkpoint; choose a new folder")
    if threads:
        torch.set_num_threads(threads)
    torch.manual_seed(cfg.seed)
    world = WorldConfig(**(meta["config"].get("world") or {"profile": "paper"}))
    config = EnvConfig(world=world)
    teacher = build_teacher(cfg, source)
    central, low_central = teacher.central_teacher, teacher.low_central_teacher
    student = copy.deepcopy(source.actor)
    sampler = build_sampler(cfg, config)
    named = lambda name, radius: sampler_for(name, radius, cfg.evader_speed, config=config)  # noqa: E731
    evals = [("open_capture_rate", named("training:0", cfg.catch_radius)),
             ("mixed_capture_rate", named("training", cfg.catch_radius))]
    if central is not None:
        evals.append(("central_capture_rate", named(CENTRAL_SCENARIO, cfg.catch_radius)))
    if low_central is not None:
        evals.append(("low_central_capture_rate", low_central_sampler(cfg.catch_radius, cfg.evader_speed)))
    if cfg.extra_catch_radius is not None:
        evals.append(("extra_radius_capture_rate", named("training", cfg.extra_catch_radius)))
    out.mkdir(parents=True, exist_ok=True)
    (out / "distill.json").write_text(json.dumps({"config": asdict(cfg), **run_metadata("cpu")}, indent=2) + "\n")
    rows, xs, ys, start = [], [], [], time.perf_counter()
    with open(out / CSV_NAME, "w", newline="") as f:
        writer = csv.DictWriter(f, CSV_FIELDS)
        writer.writeheader()
        for r in tqdm(range(cfg.rounds), desc="distill", unit=" round", disable=not progress):
            x, y = collect(student, teacher, sampler, cfg.envs, cfg.seed + 1000 * r, config, cfg.sample_every,
                           play_teacher=(r == 0), rollout_yaw_log_std=cfg.rollout_yaw_log_std)
            xs.append(x)
            ys.append(y)
            mse = fit(student, torch.cat(xs), torch.cat(ys), cfg.epochs, cfg.batch_size, cfg.lr, cfg.seed + r)
            rates = {}
            for key, eval_sampler in evals:
                policy = TrainedPolicy(copy.deepcopy(student), deterministic=False, seed=cfg.seed)
                s = evaluate(policy, eval_sampler, episodes=cfg.eval_episodes, seeds=(cfg.seed + 7,), config=config,
                             progress=False)
                rates[key] = round(s["summary"]["capture_rate"]["mean"], 4)
            row = {"round": r, "samples": sum(len(a) for a in xs), "mse": round(mse, 6), "central_capture_rate": "",
                   "low_central_capture_rate": "", "extra_radius_capture_rate": "", **rates, "wall_s": round(time.perf_counter() - start, 1)}
            save_student(out, student, tensors, meta, cfg, row)
            writer.writerow(row)
            f.flush()
            rows.append(row)
            tqdm.write(f"round {r}: {row['samples']:,} samples, mse {mse:.4f}, capture rate open arena "
                       f"{rates['open_capture_rate']:.3f}, training distribution {rates['mixed_capture_rate']:.3f}"
                       + (f", central tower {rates['central_capture_rate']:.3f}" if central is not None else "")
                       + (f", low central cylinder {rates['low_central_capture_rate']:.3f}"
                          if low_central is not None else "")
                       + (f", training distribution at d_c {cfg.extra_catch_radius} {rates['extra_radius_capture_rate']:.3f}"
                          if cfg.extra_catch_radius is not None else "") + " "
                       f"(d_c {cfg.catch_radius}, v_e {cfg.evader_speed}; {row['wall_s']:.0f} s)")
    return rows
