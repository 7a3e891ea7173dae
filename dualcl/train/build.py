"""The factories of a training run, from its config: the task sampler (the training distribution or
a scenario), the curriculum's sampler, the env's config and the env itself (CTBR actions, or
wrapped to take DACOOP's grid indices), a fresh DACOOP actor's start, and the reward weight a
curriculum phase trains with."""
from __future__ import annotations

import dataclasses

from dualcl.curriculum import make_curriculum
from dualcl.curriculum.external import ARCHIVE_SCORES
from dualcl.env.profiles import WorldConfig
from dualcl.env.pursuit import EnvConfig, PursuitEvasionEnv
from dualcl.env.scenarios import sampler_for
from dualcl.policies.dacoop import DACOOPEnv, start_actor_at
from dualcl.train.config import TaskConfig, TrainConfig, check_proposer


def make_sampler(task: TaskConfig, device, world: WorldConfig | None = None):
    """The task sampler of ``task``: the training distribution (weighted as ``world`` says) or a scenario."""
    return sampler_for(task.scenario, task.catch_radius, task.evader_speed, device, world=world)


def phase_distance_weight(weight: float, phase: int, until_phase: int | None) -> float:
    """rewards.distance_weight at schedule row ``phase`` (IntrinsicCurriculum.base_phase):
    ``weight`` while phase < until_phase, 0.0 from it on; ``weight`` always when until_phase is None."""
    return float(weight) if until_phase is None or phase < until_phase else 0.0


def make_curriculum_sampler(cfg: TrainConfig, device):
    """The curriculum's task sampler (None for kind "none"): Q_valid is the training distribution
    at the task's d_c / v_e, weighted as the world profile says."""
    cc = cfg.curriculum
    check_proposer(cfg)
    if cc.archive_score not in ARCHIVE_SCORES:  # (refused whatever the kind)
        raise ValueError(f"curriculum.archive_score must be one of {ARCHIVE_SCORES}, got {cc.archive_score!r}")
    if cc.kind == "none":
        return None
    if cfg.task.scenario != "train":
        raise ValueError(f"curriculum.kind = {cc.kind!r} needs task.scenario = 'train' (its Q_valid is the "
                         f"training distribution), got {cfg.task.scenario!r}")
    if cc.rows is not None and cc.schedule is not None:
        raise ValueError(f"curriculum.rows and curriculum.schedule = {cc.schedule!r} both given: rows is a "
                         "schedule of its own, leave schedule unset")
    return make_curriculum(cc.kind, cc.mode, schedule=cc.rows if cc.rows is not None else cc.schedule,
                           threshold=cc.threshold, start_phase=cc.start_phase, p=cc.p, capacity=cc.capacity,
                           admission=cc.admission, mixing=cc.mixing, replay_from=cc.replay_from,
                           archive_score=cc.archive_score, archive_beta=cc.archive_beta, archive_rho=cc.archive_rho,
                           adaptive_after=cc.adaptive_after, min_step=tuple(cc.min_step), grow_after=cc.grow_after,
                           failing_class_share=cc.failing_class_share,
                           catch_radius=cfg.task.catch_radius, evader_speed=cfg.task.evader_speed,
                           valid_sampler=make_sampler(cfg.task, device, cfg.world), device=device)


def env_config(cfg: TrainConfig) -> EnvConfig:
    """The env's config: episode length, world profile and rewards (copies, so the env may change its own)."""
    return EnvConfig(episode_length=cfg.episode_length, world=dataclasses.replace(cfg.world),
                     rewards=dataclasses.replace(cfg.rewards))


def make_env(cfg: TrainConfig, num_envs: int, device, sampler, seed: int):
    """The training env: CTBR actions (policy mappo), or wrapped to take DACOOP grid indices."""
    env = PursuitEvasionEnv(num_envs, env_config(cfg), device, sampler, seed=seed)
    if cfg.policy == "dacoop":
        env = DACOOPEnv(env, cfg.dacoop.grid())
    return env


def start_actor(cfg: TrainConfig, actor, env) -> None:
    """A fresh run's actor as ``dacoop.start`` says (call it for a new run only, not on resume or
    init_from): unchanged for ``uniform`` or policy mappo; for ``tuned``, logits log p for every
    observation, p = start_prob on the grid index of ``env``'s APF (the world profile's tuned
    weights, which DACOOPEnv flies) and the rest even. A grid without that (mu, lam) is refused
    here, before the first env-step, naming both."""
    if cfg.policy != "dacoop":
        return
    probs = cfg.dacoop.start_probs(env.apf)
    if probs is not None:
        start_actor_at(actor, probs)
