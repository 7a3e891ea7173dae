"""The training loop: config, rollouts and updates, logging, periodic evaluation, checkpoints, signals.

A frame is one env-step (all 4 drones of one environment copy advanced once); ``frames`` counts
them. One iteration = ``ppo.rollout_steps`` x ``ppo.num_envs`` frames followed by one PPO update.

Run folder (``--run-dir``): ``config.yaml`` (resolved config), ``metrics.csv`` (one row per
update), ``eval.csv`` (one row per periodic evaluation), ``checkpoint.pt`` / ``checkpoint.json``
(see dualcl.train.checkpoint), ``final_eval.json``, ``train.log`` when run with nohup, and
TensorBoard events under ``tb/`` when ``torch.utils.tensorboard`` imports.

Checkpoints are taken at iteration boundaries, every ``checkpoint_minutes`` and at the end; they
hold everything the next iteration depends on: weights, Adam state, value / observation
normalisers, the learner's generator (action noise, minibatch order), the environment's full
state and generator (the sampler draws from it), the torch global RNG, counters and the config.
So a resumed run's next update is the uninterrupted run's next update, bit for bit.
SIGINT / SIGTERM: the current iteration finishes, a checkpoint is written, the run exits 0.

Evaluations (periodic and final) play the policy as trained, actions sampled from its Gaussian
with a seeded generator of their own (``eval_deterministic: true`` plays clip(mean) instead); they
never touch the training generators, so they do not change the training run.
"""
from __future__ import annotations

import csv
import dataclasses
import json
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch
import yaml
from tqdm import tqdm

from dualcl.env.pursuit import OBS_DIM, STATE_DIM, EnvConfig, PursuitEvasionEnv, RewardConfig
from dualcl.sim.crazyflie import CrazyflieParams
from dualcl.train import checkpoint as ckpt
from dualcl.train.mappo import MAPPO, MAPPOConfig, RolloutStorage, collect_rollout, from_dict, to_dict
from dualcl.yamlio import read_yaml_mapping


@dataclass
class TaskConfig:
    scenario: str = "train"  # "train" = the training distribution (0-3 obstacles), or a test scenario / YAML file
    catch_radius: float = 0.12  # d_c [m]
    evader_speed: float = 2.4  # v_e [m/s]


@dataclass
class TrainConfig:
    seed: int = 0
    frames: int = 200_000_000  # env-steps to train for
    device: str = "cpu"
    threads: int = 0  # torch intra-op threads; 0 = torch's default
    episode_length: int = 800  # T
    task: TaskConfig = field(default_factory=TaskConfig)
    rewards: RewardConfig = field(default_factory=RewardConfig)
    ppo: MAPPOConfig = field(default_factory=MAPPOConfig)
    compile_env: bool = False  # torch.compile the environment step
    eval_every_frames: int = 5_000_000  # periodic evaluation (0 = off)
    eval_episodes: int = 200
    eval_seeds: list[int] = field(default_factory=lambda: [1000])
    final_eval_episodes: int = 1000  # after the last update (0 = off)
    final_eval_seeds: list[int] = field(default_factory=lambda: [0, 1, 2])
    eval_deterministic: bool = False  # evaluate clip(mean) instead of the sampled policy as trained
    checkpoint_minutes: float = 5.0
    max_minutes: float = 0.0  # stop after this much training wall-clock (0 = only ``frames`` stops)


# Keys that may change between a run and its resumption without making it another run.
RUN_LOCAL_KEYS = ("frames", "device", "threads", "eval_every_frames", "eval_episodes", "eval_seeds",
                  "final_eval_episodes", "final_eval_seeds", "checkpoint_minutes", "max_minutes", "eval_deterministic")


def load_config(path: str | Path | None, overrides: dict | None = None) -> TrainConfig:
    """TrainConfig from a YAML file (unknown keys refused, naming the key) plus overrides."""
    data = {}
    if path is not None:
        data = read_yaml_mapping(path, "config file")
    for key, value in (overrides or {}).items():
        *parents, leaf = key.split(".")
        node = data
        for part in parents:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ValueError(f"override {key!r}: {part!r} is not a config section")
        node[leaf] = value
    return from_dict(TrainConfig, data)


def config_diff(a: dict, b: dict, prefix: str = "") -> list[str]:
    """Dotted keys whose values differ (ignoring RUN_LOCAL_KEYS at the top level)."""
    out = []
    for k in sorted(set(a) | set(b)):
        if not prefix and k in RUN_LOCAL_KEYS:
            continue
        va, vb = a.get(k), b.get(k)
        if isinstance(va, dict) and isinstance(vb, dict):
            out += config_diff(va, vb, f"{prefix}{k}.")
        elif va != vb:
            out.append(f"{prefix}{k}: {va!r} there, {vb!r} here")
    return out


def make_sampler(task: TaskConfig, device):
    from dualcl.env.scenarios import TrainingTaskSampler, get_scenario
    if task.scenario == "train":
        return TrainingTaskSampler(task.catch_radius, task.evader_speed, device=device)
    return get_scenario(task.scenario, task.catch_radius, task.evader_speed, device=device)


def env_config(cfg: TrainConfig) -> EnvConfig:
    return EnvConfig(episode_length=cfg.episode_length, rewards=dataclasses.replace(cfg.rewards))


# ---------------------------------------------------------------------- trainer
class Trainer:
    def __init__(self, cfg: TrainConfig, run_dir: str | Path, resume: bool = False, progress: bool = True):
        self.cfg, self.run_dir, self.progress = cfg, Path(run_dir), progress
        if cfg.threads > 0:
            torch.set_num_threads(cfg.threads)
        self.device = torch.device(cfg.device)
        p = cfg.ppo
        self.sampler = make_sampler(cfg.task, self.device)
        self.env = PursuitEvasionEnv(p.num_envs, env_config(cfg), self.device, self.sampler, seed=cfg.seed)
        if cfg.compile_env:
            self.env.compile()
        self.learner = MAPPO(p, OBS_DIM, STATE_DIM, self.env.num_drones, device=self.device, seed=cfg.seed,
                             hover_thrust=CrazyflieParams().hover_thrust_action)
        self.storage = RolloutStorage(p.rollout_steps, p.num_envs, self.env.num_drones, OBS_DIM, STATE_DIM, 4,
                                      self.device)
        self.counters = {"frames": 0, "updates": 0, "episodes": 0, "wall_s": 0.0,
                         "next_eval_frames": cfg.eval_every_frames}
        self.last_train = {"capture_rate": float("nan"), "return": float("nan")}
        self.stop_signal = None
        if resume:
            self._restore()
        else:
            self.obs, self.state = self.env.reset()
            self.run_dir.mkdir(parents=True, exist_ok=True)
            (self.run_dir / "config.yaml").write_text(yaml.safe_dump(to_dict(cfg), sort_keys=False))
        self.tb = None

    # -- checkpoints
    def save(self) -> Path:
        tensors = {"learner": self.learner.state_dict(), "env": self.env.state_dict(), "obs": self.obs,
                   "state": self.state, "torch_rng": torch.get_rng_state()}
        meta = {"config": to_dict(self.cfg), "counters": dict(self.counters), "last_train": self.last_train,
                "torch_version": torch.__version__, "saved_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
        return ckpt.save_checkpoint(self.run_dir, tensors, meta)

    def _restore(self) -> None:
        tensors, meta = ckpt.load_checkpoint(self.run_dir, self.device)
        diff = config_diff(meta["config"], to_dict(self.cfg))
        if diff:
            raise ValueError(f"run directory {self.run_dir} belongs to another configuration: " + "; ".join(diff))
        try:
            self.learner.load_state_dict(tensors["learner"])
            self.env.load_state_dict(tensors["env"])
        except (KeyError, RuntimeError, TypeError) as e:
            raise ValueError(f"checkpoint in {self.run_dir} does not fit its config: {type(e).__name__}: {e}") from None
        self.obs, self.state = tensors["obs"], tensors["state"]
        torch.set_rng_state(tensors["torch_rng"])
        self.counters.update(meta["counters"])
        self.last_train = meta.get("last_train", self.last_train)
        # metrics rows written after the checkpoint belong to the lost iterations: drop them
        for name in ("metrics.csv", "eval.csv"):
            path = self.run_dir / name
            if path.exists():
                rows = list(csv.DictReader(path.open()))
                keep = [r for r in rows if int(r["update"]) <= self.counters["updates"]]
                if rows and len(keep) != len(rows):
                    with path.open("w", newline="") as f:
                        w = csv.DictWriter(f, fieldnames=list(rows[0]))
                        w.writeheader()
                        w.writerows(keep)

    # -- logging
    def _append(self, name: str, row: dict) -> None:
        path = self.run_dir / name
        new = not path.exists()
        with path.open("a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(row))
            if new:
                w.writeheader()
            w.writerow(row)
        if self.tb is not None:
            for k, v in row.items():
                if k not in ("update", "frames") and isinstance(v, (int, float)):
                    self.tb.add_scalar(f"{name.split('.')[0]}/{k}", v, row["frames"])

    def _on_episode(self, ep: dict) -> None:
        done = ep["done"]
        self.counters["episodes"] += int(done.sum())
        self.last_train = {"capture_rate": float(ep["captured"][done].float().mean()),
                           "return": float(ep["return"][done].mean())}

    def evaluate(self, episodes: int, seeds, label: str = "eval") -> dict:
        from dualcl.eval.evaluate import evaluate
        from dualcl.policies.networks import TrainedPolicy
        policy = TrainedPolicy(self.learner.actor, deterministic=self.cfg.eval_deterministic)
        result = evaluate(policy, make_sampler(self.cfg.task, self.device), episodes, tuple(seeds), self.device,
                        env_config(self.cfg), progress=False, label=label)
        self.learner.actor.train()
        return result

    def _handle(self, signum, frame):
        if self.stop_signal is not None:  # second signal: give up on the clean exit
            raise KeyboardInterrupt
        self.stop_signal = signum
        tqdm.write(f"{signal.Signals(signum).name}: finishing this iteration, then saving a checkpoint")

    # -- loop
    def run(self) -> dict:
        cfg, c = self.cfg, self.counters
        try:
            from torch.utils.tensorboard import SummaryWriter
            self.tb = SummaryWriter(str(self.run_dir / "tb"))
        except ImportError:
            self.tb = None
            print("note: torch.utils.tensorboard does not import here (no tensorboard package); "
                  "no TensorBoard events, metrics.csv only", file=sys.stderr)
        old = {s: signal.signal(s, self._handle) for s in (signal.SIGINT, signal.SIGTERM)}
        frames_per_iter = cfg.ppo.rollout_steps * cfg.ppo.num_envs
        bar = tqdm(total=cfg.frames, initial=min(c["frames"], cfg.frames), unit=" frames", unit_scale=True,
                   disable=not self.progress, dynamic_ncols=True, smoothing=0.3)
        last_ckpt = time.monotonic()
        wall0, start = c["wall_s"], time.monotonic()
        try:
            while c["frames"] < cfg.frames and self.stop_signal is None and not (
                    cfg.max_minutes > 0 and c["wall_s"] >= cfg.max_minutes * 60):
                t0 = time.perf_counter()
                self.obs, self.state = collect_rollout(self.env, self.learner, self.storage, self.obs, self.state,
                                                       self._on_episode)
                t1 = time.perf_counter()
                batch = self.learner.prepare(self.storage)
                stats = self.learner.update(batch)
                self.learner.update_obs_norm(self.storage)
                t2 = time.perf_counter()
                c["frames"] += frames_per_iter
                c["updates"] += 1
                c["wall_s"] = wall0 + time.monotonic() - start
                row = {"update": c["updates"], "frames": c["frames"], "wall_s": round(c["wall_s"], 2),
                       "sps": round(frames_per_iter / (t2 - t0), 1),
                       "rollout_sps": round(frames_per_iter / (t1 - t0), 1),
                       "update_sps": round(frames_per_iter / (t2 - t1), 1),
                       "episodes": c["episodes"], "train_capture_rate": self.last_train["capture_rate"],
                       "train_return": self.last_train["return"],
                       "mean_reward": float(self.storage.rewards.mean()),
                       **{k: round(v, 6) for k, v in stats.items()}}
                self._append("metrics.csv", row)
                bar.update(frames_per_iter)
                bar.set_postfix(sps=f"{row['sps']:.0f}", cap=f"{self.last_train['capture_rate']:.3f}",
                                ret=f"{self.last_train['return']:.1f}", refresh=False)
                if cfg.eval_every_frames > 0 and c["frames"] >= c["next_eval_frames"]:
                    res = self.evaluate(cfg.eval_episodes, cfg.eval_seeds)["summary"]
                    c["next_eval_frames"] += cfg.eval_every_frames
                    c["wall_s"] = wall0 + time.monotonic() - start
                    erow = {"update": c["updates"], "frames": c["frames"], "wall_s": round(c["wall_s"], 2),
                            **{k: round(v["mean"], 5) for k, v in res.items()}}
                    self._append("eval.csv", erow)
                    tqdm.write(f"eval @ {c['frames']:,} frames ({c['wall_s'] / 60:.1f} min): capture rate "
                               f"{res['capture_rate']['mean']:.3f}, capture step {res['capture_timestep']['mean']:.0f}")
                if time.monotonic() - last_ckpt > cfg.checkpoint_minutes * 60:
                    self.save()
                    last_ckpt = time.monotonic()
            c["wall_s"] = wall0 + time.monotonic() - start
            path = self.save()
        finally:
            bar.close()
            for s, h in old.items():
                signal.signal(s, h)
            if self.tb is not None:
                self.tb.close()
        result = {"frames": c["frames"], "updates": c["updates"], "wall_s": c["wall_s"], "checkpoint": str(path),
                  "interrupted": self.stop_signal is not None}
        if self.stop_signal is not None:
            print(f"{signal.Signals(self.stop_signal).name}: checkpoint saved at {c['frames']:,} frames "
                  f"(update {c['updates']}); continue with: dualcl train --resume {self.run_dir}", file=sys.stderr)
            return result
        if cfg.final_eval_episodes > 0:
            t = time.perf_counter()
            res = self.evaluate(cfg.final_eval_episodes, cfg.final_eval_seeds, "final eval")
            res.update(frames=c["frames"], wall_s=c["wall_s"], eval_s=time.perf_counter() - t,
                       task=to_dict(cfg.task))
            (self.run_dir / "final_eval.json").write_text(json.dumps(res, indent=2) + "\n")
            result["final_eval"] = res["summary"]
            print("final eval (" + f"{len(cfg.final_eval_seeds)} seeds x {cfg.final_eval_episodes} episodes): "
                  + ", ".join(f"{k} {v['text']}" for k, v in res["summary"].items()), file=sys.stderr)
        return result
