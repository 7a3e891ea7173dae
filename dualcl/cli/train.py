"""`dualcl train` (start a MAPPO run from a config, or resume one from its run folder), `dualcl sweep`
(a grid of runs on Ray), `dualcl keep` (a run's resumable state to commit) and `dualcl distill`."""
from __future__ import annotations

import json
import os
from pathlib import Path

import yaml

EXAMPLES = """examples:
  dualcl train --config configs/mappo-empty-easy.yaml --run-dir runs/empty-easy
  dualcl train --config configs/mappo.yaml --task 3-central-tower --frames 50000000 --run-dir runs/t3
  dualcl train --resume runs/empty-easy                 # after Ctrl-C / SIGTERM / a crash
  dualcl train --resume runs/empty-easy --frames 30000000   # train on for longer
  torchrun --standalone --nproc-per-node 2 -m dualcl.cli train --config configs/mappo.yaml --run-dir runs/ddp
"""


def overrides(args) -> dict:
    out = {}
    for item in args.set or []:
        if "=" not in item:
            raise ValueError(f"--set {item!r}: expected KEY=VALUE, e.g. ppo.lr=3e-4")
        key, text = item.split("=", 1)
        out[key.strip()] = yaml.safe_load(text)  # plain YAML scalars/lists only, never evaluated
    for flag, key in (("frames", "frames"), ("task", "task.scenario"), ("catch_radius", "task.catch_radius"),
                      ("evader_speed", "task.evader_speed"), ("seed", "seed"), ("num_envs", "ppo.num_envs"),
                      ("device", "device"), ("workers", "workers")):
        v = getattr(args, flag)
        if v is not None:
            out[key] = v
    if args.bf16:
        out["ppo.bf16"] = True
    return out


#: A resumed run's changes of dualcl.train.trainer.RECORDED_KEYS (the phase judge, the optimiser's
#: hand-made schedule) go here (frames, key, old, new, UTC), so the run's record says from which
#: frame on the new value applied.
CHANGES_NAME = "changes.csv"


def record_judge_changes(run_dir: Path, saved_flat: dict, over: dict, frames: int) -> list[dict]:
    """Append one row per RECORDED_KEYS override that differs from the saved run's value; returns them."""
    import csv
    import time
    from dualcl.train.config import RECORDED_KEYS
    rows = [{"frames": frames, "key": k, "old": saved_flat.get(k), "new": over[k],
             "utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
            for k in RECORDED_KEYS if k in over and over[k] != saved_flat.get(k)]
    if rows:
        path = Path(run_dir) / CHANGES_NAME
        new = not path.exists()
        with path.open("a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            if new:
                w.writeheader()
            w.writerows(rows)
    return rows


def cmd_train(args) -> int:
    from dualcl.policies import checkpoint as ckpt
    from dualcl.train.config import RECORDED_KEYS, WORLD_SWITCH_KEYS, config_diff, load_config
    from dualcl.train.trainer import train
    from dualcl.config import to_dict

    over = overrides(args)
    if args.resume and args.run_dir and Path(args.resume).resolve() != Path(args.run_dir).resolve():
        raise ValueError(f"--resume {args.resume} --run-dir {args.run_dir}: a resumed run stays in its own folder; "
                         f"give --resume {args.resume} alone (or copy the folder first and resume the copy)")
    if args.resume:
        run_dir = Path(args.resume)
        _, meta = ckpt.load_checkpoint(run_dir)
        saved = meta["config"]
        allowed = {"frames", "device", "threads", "eval_every_frames", "eval_episodes", "final_eval_episodes",
                   "checkpoint_minutes", "max_minutes", "eval_deterministic", *RECORDED_KEYS}
        bad = [k for k in over if k not in allowed]
        if bad:
            raise ValueError(f"--resume continues the run as configured; cannot change {', '.join(bad)} "
                             f"(start a new --run-dir instead)")
        saved_flat, saved_frames = flatten(saved), meta["counters"]["frames"]
        switched = [k for k in WORLD_SWITCH_KEYS if k in over and over[k] != saved_flat.get(k)]
        if switched and not getattr(args, "switch_world", False):
            raise ValueError(f"--set {switched[0]}={over[switched[0]]} changes the game {run_dir} trained on "
                             f"(it has {saved_flat.get(switched[0])!r}); add --switch-world to switch it from "
                             f"frame {saved_frames:,} on (recorded in {CHANGES_NAME})")
        cfg = load_config(None, {**saved_flat, **over})
        if args.config:
            diff = config_diff(to_dict(load_config(args.config)), saved)
            if diff:
                raise ValueError(f"run directory {run_dir} belongs to another configuration than {args.config}: "
                                 + "; ".join(diff))
        check_scenario_digest(run_dir, cfg.task.scenario, getattr(args, "allow_changed_scenario", False))
        resume = True
    else:
        if not args.run_dir:
            raise ValueError("give --run-dir DIR for a new run (or --resume DIR to continue one)")
        cfg = load_config(args.config, over)
        from dualcl.train.config import check_curriculum_kind
        check_curriculum_kind(cfg.curriculum)  # a new run sets only what its kind reads (a resume: as saved)
        run_dir = Path(args.run_dir)
        if (run_dir / ckpt.CHECKPOINT_NAME).exists():
            _, meta = ckpt.load_checkpoint(run_dir)
            diff = config_diff(meta["config"], to_dict(cfg))
            if diff:
                raise ValueError(f"run directory {run_dir} belongs to another configuration ("
                                 + "; ".join(diff) + "); pick a new --run-dir")
            raise ValueError(f"run directory {run_dir} already holds this run at {meta['counters']['frames']:,} "
                             f"frames; continue it with --resume {run_dir} or pick a new --run-dir")
        resume = False
    check_train_config(cfg)
    if resume:  # checked, so the record names only changes that take effect
        record_judge_changes(run_dir, saved_flat, over, saved_frames)
    from dualcl.train.distributed import WorkerFailed
    try:
        result = train(cfg, run_dir, resume=resume, progress=not args.no_progress, launcher=args.launcher)
    except WorkerFailed as e:  # one line, not a traceback per rank (the failing rank printed its own)
        import sys
        print(f"dualcl train: error: {e}", file=sys.stderr)
        return 1
    if result:  # ({} on ranks other than 0)
        print(json.dumps({k: v for k, v in result.items() if k != "final_eval"}))
    from dualcl.train import distributed as W
    if args.launcher != "local" and W.under_torchrun() and int(os.environ["WORLD_SIZE"]) > 1:
        W.exit_skipping_finalisation(0)  # as the local launcher's children do (see there)
    return 0


def check_train_config(cfg) -> None:
    """Every value a run needs, checked before the first env-step (one line naming the value; the
    CLI exits 2). Options are named by their config keys (--set KEY=VALUE), flags where one exists."""
    import math

    from dualcl.cli.checks import SEED_MAX, check_seeds, check_task_values
    from dualcl.env.scenarios import check_plausible
    from dualcl.machine import pick_device
    from dualcl.train.build import make_sampler

    def at_least(key, value, minimum, what=""):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                or value < minimum:
            raise ValueError(f"{key} = {value!r}: must be a number >= {minimum}{what}")

    if isinstance(cfg.seed, bool) or not isinstance(cfg.seed, int) or not 0 <= cfg.seed <= SEED_MAX:
        raise ValueError(f"seed = {cfg.seed!r}: a seed must be an integer in 0 .. 2**63-1 ({SEED_MAX})")
    pick_device(cfg.device)
    if cfg.init_from and not Path(cfg.init_from).exists():
        raise FileNotFoundError(f"init_from {cfg.init_from}: no such run folder or checkpoint")
    at_least("threads", cfg.threads, 0, " (0 = torch's default)")
    at_least("frames", cfg.frames, 1)
    at_least("episode_length", cfg.episode_length, 1)
    at_least("eval_every_frames", cfg.eval_every_frames, 0, " (0 = no periodic evaluation)")
    at_least("final_eval_episodes", cfg.final_eval_episodes, 0, " (0 = no final evaluation)")
    at_least("checkpoint_minutes", cfg.checkpoint_minutes, 0, " (0 = after every update)")
    at_least("max_minutes", cfg.max_minutes, 0, " (0 = only frames stops the run)")
    if cfg.eval_every_frames > 0:
        at_least("eval_episodes", cfg.eval_episodes, 1, " while eval_every_frames > 0")
        if not cfg.eval_seeds:
            raise ValueError("eval_seeds = []: periodic evaluations need at least one seed "
                             "(or set eval_every_frames=0)")
        check_seeds(cfg.eval_seeds, "eval_seeds")
    if cfg.final_eval_episodes > 0:
        if not cfg.final_eval_seeds:
            raise ValueError("final_eval_seeds = []: the final evaluation needs at least one seed "
                             "(or set final_eval_episodes=0)")
        check_seeds(cfg.final_eval_seeds, "final_eval_seeds")
    check_task_values(cfg.task.catch_radius, cfg.task.evader_speed)  # task.catch_radius / evader_speed
    check_plausible(cfg.task.catch_radius, cfg.task.evader_speed, make_sampler(cfg.task, "cpu", cfg.world),
                    flag="--evader-speed", dt=cfg.world.dt)
    cc = cfg.curriculum
    if cc.kind != "none":
        if not 0 < cc.threshold <= 1:
            raise ValueError(f"curriculum.threshold = {cc.threshold!r}: a capture rate in (0, 1]")
        if not 0 <= cc.p <= 1:
            raise ValueError(f"curriculum.p = {cc.p!r}: a share of tasks in [0, 1]")
        at_least("curriculum.capacity", cc.capacity, 1)
        at_least("curriculum.eval_every_frames", cc.eval_every_frames, 1)
        at_least("curriculum.eval_episodes", cc.eval_episodes, 1)
        at_least("curriculum.start_phase", cc.start_phase, 0)
    from dualcl.curriculum.external import ARCHIVE_SCORES, REPLAY_FROM
    if cc.archive_score not in ARCHIVE_SCORES:
        raise ValueError(f"curriculum.archive_score = {cc.archive_score!r}: one of {', '.join(ARCHIVE_SCORES)}")
    if cc.replay_from is not None and cc.replay_from not in REPLAY_FROM:
        raise ValueError(f"curriculum.replay_from = {cc.replay_from!r}: one of {', '.join(REPLAY_FROM)}")
    from dualcl.train.config import check_proposer
    check_proposer(cfg)  # the proposer's options (adaptive steps, failing-class share, ...)


def check_scenario_digest(run_dir: Path, scenario: str, allow: bool) -> None:
    """Refuse to resume on a scenario file whose SHA-256 differs from the one recorded when the
    run started (run_dir/scenario.sha256), unless ``allow`` (then the new digest is recorded)."""
    from dualcl.train.config import SCENARIO_DIGEST_NAME, scenario_digest
    record = run_dir / SCENARIO_DIGEST_NAME
    if not record.exists():
        return  # a named scenario, or a run from before the digest was recorded
    saved = record.read_text().split()[0] if record.read_text().strip() else ""
    now = scenario_digest(scenario)
    if now is None:
        raise ValueError(f"--resume {run_dir}: its scenario file {scenario} is not found (from here); "
                         f"run from the folder the run was started in")
    if now == saved:
        return
    if not allow:
        raise ValueError(f"--resume {run_dir}: the scenario file {scenario} changed since the run started "
                         f"(SHA-256 {saved[:12]}... recorded in {record}, now {now[:12]}...); the run would go "
                         f"on in another layout. Restore the file, start a new --run-dir, or pass "
                         f"--allow-changed-scenario to resume on the edited file")
    print(f"note: scenario file {scenario} changed since the run started (SHA-256 {saved[:12]}... -> "
          f"{now[:12]}...); resuming on the edited file (--allow-changed-scenario)")
    record.write_text(f"{now}  {scenario}\n")


def flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(flatten(v, f"{prefix}{k}."))
        else:
            out[prefix + k] = v
    return out


def register_train(subparsers) -> None:
    import argparse
    t = subparsers.add_parser("train", help="train a MAPPO policy (shared actor, centralised critic)",
                              epilog=EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    t.add_argument("--config", help="YAML config (configs/mappo.yaml = the paper's defaults)")
    t.add_argument("--run-dir", help="run folder for a new run (config, metrics.csv, checkpoints)")
    t.add_argument("--resume", metavar="DIR", help="continue the run in DIR from its checkpoint")
    t.add_argument("--frames", type=int, help="total env-steps to train for")
    t.add_argument("--task", help="'train' (training distribution) or a test scenario name / YAML file")
    t.add_argument("--catch-radius", type=float, help="d_c [m]")
    t.add_argument("--evader-speed", type=float, help="v_e [m/s]")
    t.add_argument("--seed", type=int)
    t.add_argument("--num-envs", type=int, help="parallel environments (ppo.num_envs)")
    t.add_argument("--bf16", action="store_true", help="bf16 autocast in the PPO update (ppo.bf16)")
    t.add_argument("--workers", type=int, help="data-parallel training processes, one per core (workers)")
    t.add_argument("--device", help="cpu or cuda")
    t.add_argument("--launcher", choices=["auto", "local", "torchrun"], default="auto",
                   help="local: --workers N processes on this machine (gloo over loopback); torchrun: each "
                        "torchrun process is one rank, on one or many machines (gloo on CPU, NCCL on CUDA); "
                        "auto (default): torchrun when its RANK / WORLD_SIZE / LOCAL_RANK are set")
    t.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override any config key, e.g. --set ppo.lr=3e-4 --set rewards.distance_shaping=true")
    t.add_argument("--switch-world", action="store_true",
                   help="with --resume: let --set change a world field that changes the game (world.evader_law) "
                        "from the checkpoint's frame on, as a warm-started arm; recorded in RUN/changes.csv")
    t.add_argument("--allow-changed-scenario", action="store_true",
                   help="with --resume: go on although the scenario YAML file changed since the run started "
                        "(its SHA-256 is kept in RUN/scenario.sha256)")
    t.add_argument("--no-progress", action="store_true", help="no progress bar (log files)")
    t.set_defaults(fn=cmd_train)


# ---------------------------------------------------------------------- dualcl sweep
def cmd_sweep(args) -> int:
    import logging
    import signal
    import sys
    import time

    from dualcl.train.sweep import load_sweep, plan, train_task, write_manifest
    sweep = load_sweep(args.config)
    points = plan(sweep)
    todo = [p for p in points if p.status in ("new", "resume")]
    stale = [p.name for p in points if p.status == "stale"]
    for p in points:
        if p.status == "stale":
            print(f"{p.name}: not run: {p.run_dir} holds {p.args[0]} but no checkpoint (stopped before its first "
                  f"one); delete the folder to start that run anew")
            continue
        what = {"new": "start", "resume": f"resume at {p.done_frames:,} frames",
                "done": f"finished ({p.done_frames:,} frames), skipped"}[p.status]
        print(f"{p.name}: {what}" + (f" -> {p.frames:,} frames" if p.status != "done" else ""))
        if args.dry_run and p.status != "done":
            print("    dualcl train " + " ".join(p.args))
    if not args.address:
        for p in todo:
            need = sweep["cpus_per_run"] or p.workers
            if need > sweep["num_cpus"]:
                raise ValueError(f"{p.name} asks for {need:g} CPUs (cpus_per_run, or its workers) but the local Ray "
                                 f"instance gets num_cpus = {sweep['num_cpus']:g}: it would never be scheduled")
    if args.dry_run:
        return 0
    write_manifest(sweep, points)
    if not todo:
        print(f"sweep {sweep['out']}: all {len(points) - len(stale)} runs finished"
              + (f"; {len(stale)} not run (above)" if stale else ""))
        return 1 if stale else 0
    try:
        import ray
    except ImportError:
        raise ValueError("dualcl sweep needs Ray: pip install 'dualcl[sweep]' (or pip install ray)") from None
    if args.address:
        ray.init(address=args.address, logging_level=logging.WARNING, log_to_driver=False)
    else:
        ray.init(num_cpus=sweep["num_cpus"], include_dashboard=False, logging_level=logging.WARNING,
                 log_to_driver=False)
    logs = Path(sweep["out"]).resolve() / "logs"
    task = ray.remote(max_retries=0)(train_task)
    logs.mkdir(parents=True, exist_ok=True)
    stop_file = logs / f"stop-{os.getpid()}-{time.time_ns()}"  # this invocation's; a stale one stops nothing
    refs = {task.options(num_cpus=sweep["cpus_per_run"] or p.workers).remote(
        p.args, os.getcwd(), str(logs / f"{p.name}.log"), str(stop_file)): p for p in todo}
    print(f"sweep {sweep['out']}: {len(todo)} of {len(points)} runs on Ray "
          f"({args.address or 'local, ' + str(sweep['num_cpus']) + ' CPUs'}); logs in {logs}", flush=True)

    signals = []  # a handler that only counts: the loop acts on it between two waits

    def _stop(signum, frame):
        signals.append(signum)
    prev = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)
            if signal.getsignal(s) is not signal.SIG_IGN}
    failed, interrupted, pending = list(stale), False, list(refs)
    try:
        while pending:
            if len(signals) > 1:  # a second signal: leave now (the runs got their SIGTERM already)
                print("stopping without waiting for the runs", file=sys.stderr)
                break
            if signals and not interrupted:
                interrupted = True
                stop_file.touch()
                print("stopping: every run checkpoints at its next iteration ...", file=sys.stderr, flush=True)
            ready, pending = ray.wait(pending, num_returns=1, timeout=1.0)
            for r in ready:
                p = refs[r]
                try:
                    res = ray.get(r)
                except ray.exceptions.RayError as e:
                    failed.append(p.name)
                    print(f"{p.name}: task failed ({type(e).__name__}); see {logs / (p.name + '.log')}", flush=True)
                    continue
                if res["rc"] != 0:
                    failed.append(p.name)
                    print(f"{p.name}: dualcl train exited {res['rc']}; see {logs / (p.name + '.log')}", flush=True)
                else:
                    print(f"{p.name}: {'stopped at a checkpoint' if res['stopped'] else 'finished'} "
                          f"({res['wall_s']:.0f} s on {res['host']})", flush=True)
    finally:
        for sig, handler in prev.items():
            signal.signal(sig, handler)
        ray.shutdown()
        stop_file.unlink(missing_ok=True)
    if interrupted:
        print(f"sweep interrupted; continue it with: dualcl sweep --config {args.config}"
              + (f" --address {args.address}" if args.address else ""), file=sys.stderr)
        return 0 if not failed else 1
    if failed:
        print(f"sweep {sweep['out']}: {len(failed)} run(s) did not finish: {', '.join(failed)}", file=sys.stderr)
        return 1
    print(f"sweep {sweep['out']}: all {len(points)} runs finished")
    return 0


def register_sweep(subparsers) -> None:
    import argparse

    from dualcl.train import sweep
    epilog = ("examples:\n  dualcl sweep --config sweep.yaml --dry-run\n"
              "  dualcl sweep --config sweep.yaml                  # local Ray; again to resume\n"
              "  dualcl sweep --config sweep.yaml --address auto   # the Ray cluster of `ray start`\n"
              "  dualcl experiment table --runs-from runs/sweep-lr")
    s = subparsers.add_parser("sweep", help="a grid of training runs (methods x seeds x overrides) on Ray",
                              description=sweep.__doc__.split("\n", 1)[1], epilog=epilog,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    s.add_argument("--config", required=True, metavar="SWEEP.yaml", help="the sweep file (format above)")
    s.add_argument("--address", help="a running Ray cluster (e.g. HEAD:6379, or auto); default: a local instance")
    s.add_argument("--dry-run", action="store_true", help="print every run's status and command; run nothing")
    s.set_defaults(fn=cmd_sweep)


# ---------------------------------------------------------------------- dualcl keep
def cmd_keep(args) -> int:
    from dualcl.train.keep import continue_command, describe_run, keep_run
    out = keep_run(args.run, args.dest)
    if args.readme_command:
        (Path(args.dest) / "README.md").write_text(describe_run(args.dest, args.readme_command))
    print(f"kept {args.run} at {out['frames']} frames in {out['dest']} ({out['bytes'] / 1e6:.1f} MB checkpoint, "
          f"{len(out['files'])} files); continue it on a copy: {continue_command(out['dest'])}")
    return 0


def register_keep(subparsers) -> None:
    from dualcl.train import keep
    k = subparsers.add_parser(
        "keep", help="copy a run's resumable state (verified checkpoint, CSVs, config) to a folder to commit",
        description=keep.__doc__.split("\n\n", 1)[1])
    k.add_argument("run", help="run folder (e.g. runs/dualcl-paper-s0)")
    k.add_argument("dest", help="destination folder, replaced whole (e.g. runs-kept/dualcl-paper-s0)")
    k.add_argument("--readme-command", metavar="CMD",
                   help="also write DEST/README.md (describe_run: frames, phase, evaluations, machine) naming "
                        "CMD as the run's training command")
    k.set_defaults(fn=cmd_keep)


# ---------------------------------------------------------------------- dualcl distill
def cmd_distill(args) -> int:
    from dualcl.train.distill import DistillConfig, distill
    fields = {k: getattr(args, k) for k in ("teacher", "central_teacher", "central_share", "low_central_teacher",
                                            "low_central_share", "anchor_share", "obstacle_source",
                                            "extra_catch_radius", "extra_radius_share", "catch_radius",
                                            "evader_speed", "rounds", "envs", "epochs", "lr", "eval_episodes", "seed")
              if getattr(args, k) is not None}
    if args.anchor_scenarios:
        fields["anchor_scenarios"] = tuple(args.anchor_scenarios)
    # a share without what it is the share of would be ignored (a whole run played without it): refused
    for share, needs in (("extra_radius_share", "extra_catch_radius"), ("central_share", "central_teacher"),
                         ("low_central_share", "low_central_teacher"), ("anchor_share", "anchor_scenarios")):
        if getattr(args, share) is not None and not getattr(args, needs):
            flag, need_flag = "--" + share.replace("_", "-"), "--" + needs.replace("_", "-")
            raise ValueError(f"distill: {flag} {getattr(args, share):g} applies with {need_flag} only (the share "
                             f"of each round's episodes played that way); give {need_flag} or drop {flag}")
    if args.threads is not None and args.threads < 1:
        raise ValueError(f"distill: --threads {args.threads}: must be >= 1 (torch threads)")
    cfg = DistillConfig(source=args.source, **fields)
    rows = distill(cfg, Path(args.out), threads=args.threads, progress=not args.no_progress)
    print(json.dumps({"out": args.out, "last_round": rows[-1]}))
    return 0


def register_distill(subparsers) -> None:
    from dualcl.train import distill
    d = subparsers.add_parser(
        "distill", help="teach a trained actor the posts teacher's open-arena skill by DAgger (a warm start for training)",
        description=distill.__doc__.split("\n\n")[0] + " Then: dualcl train --config ... --set init_from=OUT.")
    d.add_argument("--source", required=True, help="trained run folder / checkpoint, or dualcl (the shipped policy)")
    d.add_argument("--out", required=True, help="new folder for the distilled checkpoint and distill.csv")
    d.add_argument("--teacher", help="built-in policy for the obstacle-free layouts (default posts; "
                   "posts-assigned catches more)")
    d.add_argument("--central-teacher", help="built-in policy for one tall central cylinder alone (e.g. cage; "
                   "default none: the source's own actions there)")
    d.add_argument("--central-share", type=float, help="withdrawn: any share above 0 is refused (it would play "
                   "1-Central Tower, a test scenario); the central teacher labels that layout only where the "
                   "training distribution draws it")
    d.add_argument("--low-central-teacher", help="built-in policy for one low central cylinder alone (e.g. lid; "
                   "default none: the source's own actions there)")
    d.add_argument("--low-central-share", type=float, help="share of each round's episodes in that layout when a "
                   "low-central teacher is given (default 0.15)")
    d.add_argument("--anchor-scenarios", nargs="+", help="scenario layout files (YAML; never a test scenario or "
                   "a copy of one's obstacles) also played (at --catch-radius) and "
                   "labelled as the layouts with obstacles, e.g. your own 4- or 5-obstacle layouts (default none)")
    d.add_argument("--anchor-share", type=float, help="their share of each round's episodes, split evenly "
                   "(default 0.2)")
    d.add_argument("--obstacle-source", help="trained run folder / checkpoint (or shipped name) whose mean action "
                   "labels the layouts with obstacles (default: the source)")
    d.add_argument("--extra-catch-radius", type=float, help="a second d_c for a share of the training-distribution "
                   "episodes, e.g. the target's 0.12 (default none)")
    d.add_argument("--extra-radius-share", type=float, help="that share (default 0.5)")
    d.add_argument("--catch-radius", type=float, help="d_c of the tasks played (default 0.198)")
    d.add_argument("--evader-speed", type=float, help="v_e (default 2.4)")
    d.add_argument("--rounds", type=int, help="DAgger rounds (default 8)")
    d.add_argument("--envs", type=int, help="episodes per round (default 1024)")
    d.add_argument("--epochs", type=int, help="epochs over the data per round (default 3)")
    d.add_argument("--lr", type=float, help="Adam learning rate (default 1e-3)")
    d.add_argument("--eval-episodes", type=int, help="episodes per evaluation (default 200)")
    d.add_argument("--seed", type=int)
    d.add_argument("--threads", type=int, help="torch threads (default: torch's)")
    d.add_argument("--no-progress", action="store_true")
    d.set_defaults(fn=cmd_distill)
