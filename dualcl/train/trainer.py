"""The training loop: rollouts and updates, with hooks that log, evaluate, judge the curriculum and
checkpoint; signals; the launchers (``train``).

A frame is one env-step (all 4 drones of one environment copy advanced once); ``frames`` counts
them. One iteration = ``ppo.rollout_steps`` x ``ppo.num_envs`` frames followed by one PPO update.
The config is dualcl.train.config's, the env, sampler and curriculum come from dualcl.train.build,
the hooks are dualcl.train.hooks (``Logger``, ``Evaluator``, ``CurriculumJudge``) and
dualcl.train.checkpointer (``Checkpointer``).

Run folder (``--run-dir``): ``config.yaml`` (resolved config), ``metrics.csv`` (one row per
update), ``eval.csv`` (one row per periodic evaluation), ``checkpoint.pt`` / ``checkpoint.json``
(see dualcl.train.checkpoint), ``final_eval.json``, ``train.log`` when run with nohup, and
TensorBoard events under ``tb/`` (every CSV column, the config, hyperparameters, the learning
curve; W&B offline with ``logging.wandb: offline``): see dualcl.train.runlog.

Checkpoints are taken at iteration boundaries, every ``checkpoint_minutes`` and at the end; they
hold everything the next iteration depends on (dualcl.train.checkpointer), so a resumed run's next
update is the uninterrupted run's next update, bit for bit.
SIGINT / SIGTERM: the current iteration finishes, a checkpoint is written, the run exits 0.

Data parallelism (``workers: N``, dualcl.train.distributed: torch.distributed, gloo over loopback; or
one rank per torchrun process with ``--launcher torchrun``, one or many machines): N processes, each
with num_envs / N envs and one torch thread; gradients averaged before every optimiser step. Rank 0
(the process you started) writes the run folder, evaluates, takes the signals and tells the others,
through one small reduction per iteration, when to checkpoint and stop; a checkpoint then holds
every worker's environments and generators ("workers" list), so resuming is bitwise too.

Evaluations (periodic and final) play the policy as trained, actions sampled from its Gaussian
with a seeded generator of their own (``eval_deterministic: true`` plays the mean instead); they
never touch the training generators, so they do not change the training run.

Curricula (``curriculum.kind``: none | intrinsic | external | dualcl, dualcl.curriculum): the env
is handed a CurriculumSampler and knows nothing of it. Finished episodes go to its archive (each
worker's archive holds what its envs ran); every ``curriculum.eval_every_frames`` the workers
play ``curriculum.eval_episodes`` episodes of the phase's evaluation distribution, each its share
of the same tasks (dualcl.eval.evaluate.run_seed_shared, as the periodic evaluations), every worker
gets the capture rate through one reduction and advances (or not) the same way, so all workers stay
in one phase. ``curriculum.csv`` holds one row per such evaluation, ``curve.png`` (capture rate
against frames and wall-clock, phase changes marked) is redrawn at every checkpoint. A passed phase
and the best evaluation so far of the phase the run is in keep their checkpoints under ``phases/``
(dualcl.train.checkpointer).
"""
from __future__ import annotations

import dataclasses
import json
import os
import signal
import sys
import time
from pathlib import Path

import torch
import yaml
from tqdm import tqdm

from dualcl.config import to_dict
from dualcl.env.pursuit import OBS_DIM, STATE_DIM
from dualcl.train import distributed
from dualcl.train import lock as run_lock
from dualcl.train.build import make_curriculum_sampler, make_env, make_sampler, start_actor
from dualcl.train.checkpointer import Checkpointer
from dualcl.train.config import SCENARIO_DIGEST_NAME, TrainConfig, check_policy, check_workers, scenario_digest
from dualcl.train.distributed import SOLO, Group
from dualcl.train.hooks import CurriculumJudge, Evaluator, Logger
from dualcl.train.mappo import MAPPO
from dualcl.train.rollout import RolloutStorage, collect_rollout


class Trainer:
    """One training process. With ``workers > 1`` every worker builds one (``group`` = its place in
    the process group, see dualcl.train.distributed); rank 0 alone writes the run folder, runs the
    final evaluation and answers signals, and tells the others when to checkpoint and stop (the
    periodic and phase evaluations are shared by all workers)."""

    def __init__(self, cfg: TrainConfig, run_dir: str | Path, resume: bool = False, progress: bool = True,
                 group: Group = SOLO):
        check_workers(cfg)
        check_policy(cfg)
        self.cfg, self.run_dir, self.group = cfg, Path(run_dir), group
        # one owner per run folder (dualcl.train.lock), taken before anything is written, held until run() ends
        self.lock = run_lock.acquire(self.run_dir, create=not resume) if group.is_main else None
        try:
            if group.is_main and not resume:
                run_lock.refuse_used_folder(self.run_dir)
            self._setup(cfg, resume, progress, group)
        except BaseException:
            self.release_lock()
            raise

    def release_lock(self) -> None:
        if getattr(self, "lock", None) is not None:
            self.lock.release()

    def _setup(self, cfg: TrainConfig, resume: bool, progress: bool, group: Group) -> None:
        self.progress = progress and group.is_main
        if cfg.threads > 0 or cfg.workers > 1:
            torch.set_num_threads(cfg.threads if cfg.threads > 0 else 1)
        self.device = torch.device(cfg.device)
        if cfg.auto_precision:
            cfg = self.cfg = self._choose_precision(cfg)
        p = cfg.ppo
        self.num_envs = p.num_envs // group.size  # this worker's envs
        self.curriculum = make_curriculum_sampler(cfg, self.device)
        self.sampler = self.curriculum or make_sampler(cfg.task, self.device, cfg.world)
        self.env = make_env(cfg, self.num_envs, self.device, self.sampler, seed=cfg.seed + 104729 * group.rank)
        if cfg.compile_env:
            self.env.compile()
        self.learner = MAPPO(p, OBS_DIM, STATE_DIM, self.env.num_drones, device=self.device, seed=cfg.seed,
                             hover_thrust=self.env.dynamics.hover_thrust_action, group=group)
        if not resume and not cfg.init_from:  # a fresh actor: dacoop.start's first distribution
            start_actor(cfg, self.learner.actor, self.env)
        # one stored action per drone and step: 4 CTBR numbers, or 1 float-encoded index (categorical)
        self.storage = RolloutStorage(p.rollout_steps, self.num_envs, self.env.num_drones, OBS_DIM, STATE_DIM,
                                      self.learner.act_dim, self.device)
        self.counters = {"frames": 0, "updates": 0, "episodes": 0, "wall_s": 0.0,
                         "next_eval_frames": cfg.eval_every_frames,
                         "next_curriculum_eval_frames": cfg.curriculum.eval_every_frames, "curriculum_evals": 0,
                         "last_curriculum_rate": float("nan"),
                         "best_phase_rate": -1.0}  # the best evaluation of the current phase so far
        self.last_train = {"capture_rate": float("nan"), "return": float("nan")}
        self._episode_sums = torch.zeros(3, dtype=torch.float64)  # ended, captured, return sum (this iteration)
        self.stop_signal = None
        self.resumed = resume
        self.logger, self.evaluator, self.checkpointer = Logger(self), Evaluator(self), Checkpointer(self)
        self.judge = CurriculumJudge(self) if self.curriculum is not None else None
        if resume:
            # (config.yaml stays the config the run started with; changes.csv, the checkpoint's)
            self.checkpointer.restore()
        else:
            if cfg.init_from:
                self.checkpointer.warm_start(cfg.init_from)
            self.obs, self.state = self.env.reset()
            if group.is_main:
                self.run_dir.mkdir(parents=True, exist_ok=True)
                (self.run_dir / "config.yaml").write_text(yaml.safe_dump(to_dict(cfg), sort_keys=False))
                digest = scenario_digest(cfg.task.scenario)
                if digest is not None:  # `dualcl train --resume` refuses a resume on an edited file
                    (self.run_dir / SCENARIO_DIGEST_NAME).write_text(f"{digest}  {cfg.task.scenario}\n")
        if self.judge is not None:
            self.judge.apply_phase_rewards()  # (the env's reward config is not in the checkpoint: set from the phase)
        if cfg.auto_precision and group.is_main:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            (self.run_dir / "precision.json").write_text(json.dumps(self.precision, indent=2) + "\n")

    def _choose_precision(self, cfg: TrainConfig) -> TrainConfig:
        """auto_precision: bf16 or fp32 matmuls, whichever is faster here (dualcl.train.precision)."""
        from dualcl.train.precision import choose, layer_shapes  # (only when asked: it times matmuls)
        self.precision = choose(layer_shapes(OBS_DIM, cfg.ppo.actor_hidden), self.device)
        if self.group.is_main:
            print(f"precision: {'bf16' if self.precision['bf16'] else 'fp32'} (bf16 "
                  f"{self.precision['bf16_gflops']:.0f} GFLOP/s, fp32 {self.precision['fp32_gflops']:.0f} "
                  f"GFLOP/s at the actor's shapes on {self.precision['machine']['cpu']})", file=sys.stderr)
        return dataclasses.replace(cfg, ppo=dataclasses.replace(
            cfg.ppo, bf16=self.precision["bf16"], bf16_rollout=self.precision["bf16"]))

    # -- what the loop calls
    def _on_episode(self, ep: dict) -> None:
        done = ep["done"]
        if self.curriculum is not None:  # the archive listens; its random eviction draws from the env's generator
            self.curriculum.observe_episode(ep, self.env.generator)
        self._episode_sums += torch.stack([done.sum(), ep["captured"][done].sum(), ep["return"][done].sum()]
                                          ).double().cpu()

    def _collect_episode_stats(self, mean_reward: float) -> float:
        """Episodes ended this iteration, summed over workers -> counters and last_train;
        returns the mean reward over all workers."""
        tot = self.group.all_reduce_sum(torch.cat([self._episode_sums, torch.tensor([mean_reward],
                                                                                    dtype=torch.float64)]))
        self._episode_sums.zero_()
        n = int(tot[0])
        if n > 0:
            self.counters["episodes"] += n
            self.last_train = {"capture_rate": float(tot[1] / n), "return": float(tot[2] / n)}
        return float(tot[3] / self.group.size)

    def evaluate(self, episodes: int, seeds, label: str = "eval", split: bool = False) -> dict:
        """The policy on the task distribution (dualcl.train.hooks.Evaluator.evaluate)."""
        return self.evaluator.evaluate(episodes, seeds, label, split)

    def _handle(self, signum, frame):
        if self.stop_signal is not None:  # second signal: give up on the clean exit
            raise KeyboardInterrupt
        self.stop_signal = signum
        tqdm.write(f"{signal.Signals(signum).name}: finishing this iteration, then saving a checkpoint")

    def _flags(self, last_ckpt: float) -> tuple[bool, bool]:
        """(go on, checkpoint now): rank 0 decides, every worker gets its answer."""
        cfg, c = self.cfg, self.counters
        flags = torch.zeros(2, dtype=torch.float64)
        if self.group.is_main:
            go = c["frames"] < cfg.frames and self.stop_signal is None and not (
                cfg.max_minutes > 0 and c["wall_s"] >= cfg.max_minutes * 60)
            flags[0], flags[1] = float(go), float(time.monotonic() - last_ckpt > cfg.checkpoint_minutes * 60)
        flags = self.group.all_reduce_sum(flags)
        return bool(flags[0] > 0), bool(flags[1] > 0)

    # -- the loop
    def run(self) -> dict:
        try:
            return self._run()
        finally:
            self.logger.close()
            self.release_lock()

    def _run(self) -> dict:
        cfg, c, main, log = self.cfg, self.counters, self.group.is_main, self.logger
        log.open()  # (rank 0: TensorBoard, and W&B when asked)
        old = {s: signal.signal(s, self._handle) for s in (signal.SIGINT, signal.SIGTERM)} if main else {}
        frames_per_iter = cfg.ppo.rollout_steps * cfg.ppo.num_envs  # all workers together
        log.say_frames(frames_per_iter)
        updates0, bar = c["updates"], log.progress_bar()
        last_ckpt = time.monotonic()
        wall0, start = c["wall_s"], time.monotonic()
        try:
            while True:
                go, save_now = self._flags(last_ckpt)
                # (a phase just passed or bettered: every worker knows, from the same shared evaluation)
                if (save_now or (self.judge is not None and self.judge.keeps())) and go:  # (a stop saves below)
                    self.checkpointer.save()
                    last_ckpt = time.monotonic()
                if not go:
                    log.say_max_minutes(c["updates"] - updates0)
                    break
                first = c["updates"] == updates0  # this process's first iteration: torch.compile compiles in it
                log.say_compiling(first)
                t0 = time.perf_counter()
                self.obs, self.state = collect_rollout(self.env, self.learner, self.storage, self.obs, self.state,
                                                       self._on_episode)
                cur = self.curriculum.stats() if self.curriculum is not None else None  # what this rollout played
                t1 = time.perf_counter()
                stats = self.learner.update(self.learner.prepare(self.storage))
                self.learner.update_obs_norm(self.storage)
                t2 = time.perf_counter()
                log.say_compiled(first, t0, t1, t2)
                mean_reward = self._collect_episode_stats(float(self.storage.rewards.mean()))
                c["frames"] += frames_per_iter
                c["updates"] += 1
                c["wall_s"] = wall0 + time.monotonic() - start
                crow = None
                if self.judge is not None and self.judge.due():
                    crow = self.judge.step()  # (collective: every worker takes part)
                    c["wall_s"] = wall0 + time.monotonic() - start
                    self.judge.track(crow)
                res = None
                if self.evaluator.due():
                    res = self.evaluate(cfg.eval_episodes, cfg.eval_seeds, split=True)["summary"]  # (collective)
                    c["next_eval_frames"] += cfg.eval_every_frames
                if not main:
                    continue
                if crow is not None:
                    log.curriculum_row(crow, self.judge.backed_off)
                log.metrics_row(frames_per_iter, (t0, t1, t2), mean_reward, cur, stats, bar)
                if res is not None:
                    c["wall_s"] = wall0 + time.monotonic() - start
                    log.eval_row(res)
            c["wall_s"] = wall0 + time.monotonic() - start
            path = self.checkpointer.save()
        finally:
            bar.close()
            for s, h in old.items():
                signal.signal(s, h)
            log.flush()
        if not main:
            return {}
        result = {"frames": c["frames"], "updates": c["updates"], "wall_s": c["wall_s"], "checkpoint": str(path),
                  "interrupted": self.stop_signal is not None}
        if self.stop_signal is not None:
            print(f"{signal.Signals(self.stop_signal).name}: checkpoint saved at {c['frames']:,} frames "
                  f"(update {c['updates']}); continue with: dualcl train --resume {self.run_dir}", file=sys.stderr)
        elif cfg.final_eval_episodes > 0:
            self._final_eval(result)
        return result

    def _final_eval(self, result: dict) -> None:
        """After the last update (rank 0): final_eval.json, and its summary in ``result``. The
        checkpoint is written: a signal now stops the evaluation only (rc 0, one message)."""
        cfg, c = self.cfg, self.counters
        n = len(cfg.final_eval_seeds)
        print(f"final eval: {n} seed{'s' if n > 1 else ''} x {cfg.final_eval_episodes:,} episodes of "
              f"{cfg.episode_length} steps ...", file=sys.stderr, flush=True)
        t = time.perf_counter()

        class _Stop(BaseException):
            pass

        def _stop(signum, frame):
            raise _Stop(signum)
        try:
            prev = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
        except ValueError:  # not the main thread: no handlers can be installed
            prev = {}
        try:
            res = self.evaluate(cfg.final_eval_episodes, cfg.final_eval_seeds, "final eval")
        except _Stop as e:
            name = signal.Signals(e.args[0]).name
            print(f"{name}: interrupted during the final evaluation; the checkpoint is saved; evaluate "
                  f"it with: dualcl eval --policy {self.run_dir} --scenario {cfg.task.scenario} "
                  f"--catch-radius {cfg.task.catch_radius:g} --evader-speed {cfg.task.evader_speed:g} "
                  f"--episodes {cfg.final_eval_episodes} "
                  f"--seeds {' '.join(map(str, cfg.final_eval_seeds))} --steps {cfg.episode_length} "
                  f"--profile {cfg.world.profile}" + (" --deterministic" if cfg.eval_deterministic else ""),
                  file=sys.stderr)
            result["interrupted"] = True
            result["final_eval_interrupted"] = name
            return
        finally:
            for s, h in prev.items():
                signal.signal(s, h)
        res.update(frames=c["frames"], wall_s=c["wall_s"], eval_s=time.perf_counter() - t, task=to_dict(cfg.task))
        (self.run_dir / "final_eval.json").write_text(json.dumps(res, indent=2) + "\n")
        self.logger.runlog.log("final_eval", {k: v["mean"] for k, v in res["summary"].items()}, c["frames"])
        result["final_eval"] = res["summary"]
        print("final eval (" + f"{len(cfg.final_eval_seeds)} seeds x {cfg.final_eval_episodes} episodes): "
              + ", ".join(f"{k} {v['text']}" for k, v in res["summary"].items()), file=sys.stderr)


# ---------------------------------------------------------------------- launchers
def _train_worker(group: Group, cfg: TrainConfig, run_dir: str, resume: bool, progress: bool) -> dict:
    trainer = Trainer(cfg, run_dir, resume=resume, progress=progress, group=group)
    if group.is_main and resume:
        print(f"resuming {run_dir} at {trainer.counters['frames']:,} frames (update {trainer.counters['updates']})")
    return trainer.run()


LAUNCHERS = ("auto", "local", "torchrun")


def train(cfg: TrainConfig, run_dir: str | Path, resume: bool = False, progress: bool = True,
          launcher: str = "auto") -> dict:
    """Run (or resume) a training run; returns rank 0's result ({} on the other ranks).

    ``launcher`` (dualcl.train.distributed): "local" = ``cfg.workers`` processes started here (one: no
    process group at all), "torchrun" = this process is one rank of torchrun's group (``workers``
    becomes its WORLD_SIZE), "auto" = torchrun when its RANK / WORLD_SIZE / LOCAL_RANK are set."""
    if launcher not in LAUNCHERS:
        raise ValueError(f"--launcher {launcher!r}: expected one of {', '.join(LAUNCHERS)}")
    if launcher == "torchrun" or (launcher == "auto" and distributed.under_torchrun()):
        return _train_torchrun(cfg, str(run_dir), resume, progress)
    check_workers(cfg)
    check_policy(cfg)
    return distributed.launch(_train_worker, cfg.workers, (cfg, str(run_dir), resume, progress))


def _train_torchrun(cfg: TrainConfig, run_dir: str, resume: bool, progress: bool) -> dict:
    missing = [k for k in distributed.TORCHRUN_VARS if k not in os.environ]
    if missing:
        raise ValueError(f"--launcher torchrun: {', '.join(missing)} not set; start it as torchrun "
                         f"--nproc-per-node N -m dualcl.cli train ...")
    size, local = int(os.environ["WORLD_SIZE"]), int(os.environ["LOCAL_RANK"])
    if cfg.workers not in (1, size):
        raise ValueError(f"workers = {cfg.workers} but torchrun started {size} processes (WORLD_SIZE); "
                         f"leave workers at 1 or set it to {size} (torchrun's process count is the number of workers)")
    cfg = dataclasses.replace(cfg, workers=size)  # (a resumed run's saved workers must match: Checkpointer.restore)
    if str(cfg.device).startswith("cuda"):
        cfg = dataclasses.replace(cfg, device=f"cuda:{local}")  # one device per rank
    check_workers(cfg)
    check_policy(cfg)
    if size == 1:
        return _train_worker(SOLO, cfg, run_dir, resume, progress)
    group = distributed.from_torchrun(cfg.device)
    if not group.is_main:  # rank 0 takes the signals and stops the group at an iteration boundary
        for s in (signal.SIGINT, signal.SIGTERM):
            signal.signal(s, signal.SIG_IGN)
    try:
        return _train_worker(group, cfg, run_dir, resume, progress and group.is_main)
    finally:
        group.close()
