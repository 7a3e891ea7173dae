"""`dualcl`: one command with a subcommand per job. Run `dualcl SUBCOMMAND --help`."""
from __future__ import annotations

import argparse
import importlib
import json
import sys
from pathlib import Path

import torch


def pick_device(name: str) -> torch.device:
    """cpu, cuda, cuda:N or auto; ValueError (one line, naming the device) for anything else or for
    CUDA on a machine without it."""
    import re
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    m = re.fullmatch(r"cpu|cuda(?::(\d+))?", str(name))
    if m is None:
        raise ValueError(f"--device {name}: unknown device; use cpu, cuda, cuda:N or auto")
    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            raise ValueError(f"--device {name}: CUDA is not available on this machine (torch {torch.__version__})")
        if m.group(1) is not None and int(m.group(1)) >= torch.cuda.device_count():
            raise ValueError(f"--device {name}: this machine has {torch.cuda.device_count()} CUDA device(s)")
    return torch.device(name)


def _policy_label(spec: str) -> str:
    """A file-name-safe label: the name of a run folder, the stem of a checkpoint, or the built-in name."""
    p = Path(spec)
    return p.name if p.is_dir() else p.stem


def _check_video(video: str) -> None:
    """--video mp4 needs ffmpeg: refused before the episode is played when there is none."""
    if video == "mp4":
        from dualcl.eval import render as render_mod
        try:
            render_mod.find_ffmpeg()
        except RuntimeError as e:
            raise ValueError(f"--video mp4: {e}") from None


def cmd_render(args) -> int:
    from dualcl.env.pursuit import EnvConfig
    from dualcl.eval.experiments import load_policy_spec
    from dualcl.eval.render import render_episode
    from dualcl.eval.rollout import record_episode

    from dualcl.eval.commands import check_min, check_out_dir, check_seeds, check_task_values, world_config
    if args.log is not None:  # a flight log of `dualcl fly`, drawn like a simulated episode
        from dualcl.deploy.flightlog import log_episode, read_log
        _check_video(args.video)
        check_out_dir(args.out, "--out")
        flight = read_log(args.log)
        ep = log_episode(flight)
        paths = render_episode(ep, args.out, name=Path(args.log).stem, video=None if args.video == "none" else args.video)
        print(f"flight log {args.log}: {len(flight['cycles'])} cycles at {1 / ep.dt:g} Hz"
              + (" (the last line was torn: the flight was interrupted)" if flight["torn"] else "") + "; "
              + (f"captured at cycle {ep.capture_step} ({ep.capture_step * ep.dt:.2f} s)" if ep.captured
                 else "not captured") + f", closest approach {ep.min_distance:.3f} m")
        for kind, path in paths.items():
            print(f"  {kind}: {path}")
        return 0
    device = pick_device(args.device)
    check_min("--steps", args.steps)
    check_seeds([args.seed], "--seed")
    check_task_values(args.catch_radius, args.evader_speed)
    _check_video(args.video)
    check_out_dir(args.out, "--out")
    config = EnvConfig(episode_length=args.steps, world=world_config(args))
    from dualcl.eval.experiments import make_sampler  # a name, a file, or training / train / training:K as in eval
    sampler = make_sampler(args.scenario, args.catch_radius, args.evader_speed, device, config)
    from dualcl.env.scenarios import check_plausible
    check_plausible(args.catch_radius, args.evader_speed, sampler)  # before the episode is played
    tasks = sampler.sample(1, torch.Generator(device=device).manual_seed(args.seed))
    policy, _ = load_policy_spec(args.policy, device, config=config, allow_profile_mismatch=args.allow_profile_mismatch)
    meta = {"scenario": args.scenario, "policy": args.policy, "seed": args.seed, "profile": args.profile}
    ep = record_episode(policy, tasks, config, meta=meta)
    paths = render_episode(ep, args.out, name=f"{Path(args.scenario).stem.replace(':', '-')}-{_policy_label(args.policy)}",
                           video=None if args.video == "none" else args.video)
    metrics = {"scenario": args.scenario, "policy": args.policy, "seed": args.seed, "profile": args.profile,
               "catch_radius": round(ep.catch_radius, 6), "evader_speed": round(ep.evader_speed, 6), "captured": ep.captured,
               "capture_step": ep.capture_step, "capture_time_s": round(ep.capture_step * ep.dt, 3),
               "collisions": ep.collisions, "min_distance": round(ep.min_distance, 4),
               "files": {k: str(v) for k, v in paths.items()}}
    from dualcl.eval.experiments import atomic_write_text
    atomic_write_text(Path(args.out) / "metrics.json", json.dumps(metrics, indent=2))
    print(f"{args.scenario} / {args.policy} (seed {args.seed}, d_c = {ep.catch_radius:.3g} m, "
          f"v_e = {ep.evader_speed:.3g} m/s): " + (f"captured at step {ep.capture_step} "
                                                f"({ep.capture_step * ep.dt:.2f} s)" if ep.captured else
                                                f"not captured in {args.steps} steps"))
    print(f"  collisions (drone-steps): {ep.collisions}, closest approach {ep.min_distance:.3f} m")
    for kind, path in paths.items():
        print(f"  {kind}: {path}")
    return 0


def parse_widths(text: str) -> list[int]:
    """--hidden '256,128,128' -> [256, 128, 128]; every width a whole number >= 1."""
    try:
        widths = [int(w) for w in text.split(",")]
    except ValueError:
        raise ValueError(f"--hidden {text}: give layer widths as whole numbers joined by commas, "
                         "e.g. 256,128,128") from None
    if min(widths) < 1:
        raise ValueError(f"--hidden {text}: every layer width must be >= 1")
    return widths


def cmd_bench(args) -> int:
    # dualcl/bench/<what>.py holds each benchmark's main(args); its options are checked here first
    from dualcl.eval.commands import check_min, check_out_file
    pick_device(args.device)
    check_min("--steps", args.steps)
    check_min("--iters", args.iters)
    check_min("--envs", args.envs)
    check_min("--loop-envs", args.loop_envs)
    check_min("--train-envs", args.train_envs)
    check_min("--workers", args.workers)
    check_min("--threads", args.threads)
    check_min("--micro-batch", args.micro_batch, 0)
    if args.hidden:
        args.hidden = [parse_widths(h) for h in args.hidden]
    if args.json:
        check_out_file(args.json, "--json")
    return importlib.import_module(f"dualcl.bench.{args.what}").main(args)


# Each later part of the system registers its subcommands from its own module with a function
# `register(subparsers)`; list the module here.
SUBCOMMAND_MODULES: list[str] = ["dualcl.eval.commands", "dualcl.train.commands", "dualcl.deploy.commands",
                                   "dualcl.eval.replay", "dualcl.eval.behaviour", "dualcl.train.sweep",
                                   "dualcl.train.keep", "dualcl.train.distill"]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="dualcl", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    for name in SUBCOMMAND_MODULES:
        importlib.import_module(name).register(sub)
    train = sub.choices.get("train")
    for action in (train._actions if train is not None else []):
        if "--task" in action.option_strings:  # one name for the training distribution everywhere
            action.help = ("'train' or its alias 'training' (as in `dualcl eval --scenario`: the training "
                           "distribution), or a test scenario name / YAML file")

    r = sub.add_parser("render", help="play one episode and write a PNG (top + side view) and a GIF")
    r.add_argument("--scenario", default="3-central-tower", help="scenario name or YAML file, or training (alias "
                   "train; training:K: its layouts with K obstacles) for the training distribution, as in eval")
    r.add_argument("--policy", default="chase", help="built-in policy name, dualcl (the shipped DualCL policy), dualcl-posts (DualCL with a demonstration) or a trained run folder / checkpoint")
    r.add_argument("--out", default="runs/render", help="output folder")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--catch-radius", type=float, default=0.12, help="d_c [m]")
    r.add_argument("--evader-speed", type=float, default=2.4, help="v_e [m/s]")
    r.add_argument("--steps", type=int, default=800, help="episode length T")
    r.add_argument("--video", choices=["gif", "mp4", "none"], default="gif")
    r.add_argument("--device", default="cpu", help="cpu, cuda or auto")
    r.add_argument("--log", metavar="FILE", help="draw a flight log of `dualcl fly` instead of playing an episode")
    from dualcl.eval.commands import _profile_args
    _profile_args(r)
    r.set_defaults(fn=cmd_render)

    b = sub.add_parser("bench", help="print speed figures (env-steps/s)")
    b.add_argument("what", choices=["sim", "train", "deploy"])
    b.add_argument("--envs", type=int, nargs="+", default=[256, 1024, 4096])
    b.add_argument("--compile", action="store_true", help="also time torch.compile")
    b.add_argument("--steps", type=int, default=200, help="timed steps per setting")
    b.add_argument("--loop-envs", type=int, default=16, help="envs in the per-environment Python loop baseline")
    b.add_argument("--device", default="cpu")
    b.add_argument("--json", help="write the table here")
    b.add_argument("--profiles", nargs="+", default=["release", "paper"],
                   help="sim: world profiles timed side by side (default: release paper)")
    b.add_argument("--adapters", action="store_true", help="sim: also time the PettingZoo / Gymnasium / TorchRL / SB3 "
                   "adapters' step against the native step (dualcl.adapters; those whose library is installed)")
    # bench train (dualcl.bench.train): end-to-end MAPPO iterations
    b.add_argument("--train-envs", type=int, nargs="+", default=[1024], help="train: num_envs settings")
    b.add_argument("--iters", type=int, default=4, help="train: timed iterations (rollout + update) per mode")
    b.add_argument("--modes", nargs="+", default=None,
                   help="train: eager, bf16, bf16-all, compile, compile-bf16, heads, heads-bf16-all, "
                   "heads-compile-bf16, release, release-bf16-all, release-compile (ppo.model: release; default: all)")
    b.add_argument("--threads", type=int, help="train: torch CPU threads per process (default: torch's choice; "
                   "1 with --workers > 1)")
    b.add_argument("--workers", type=int, default=1, help="train: data-parallel processes (one per core)")
    b.add_argument("--micro-batch", type=int, default=0,
                   help="train: env-steps per forward/backward pass (ppo.micro_batch; 0 = whole minibatch)")
    b.add_argument("--hidden", nargs="+", default=None, metavar="W1,W2,...",
                   help="train: actor and critic MLP widths, each setting timed side by side "
                   "(default: the paper's 256,128,128)")
    b.set_defaults(fn=cmd_bench)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "train" and getattr(args, "task", None) == "training":
        args.task = "train"  # alias: `dualcl eval --scenario training` names the same distribution
    try:
        return args.fn(args)
    except (ValueError, FileNotFoundError) as e:
        print(f"dualcl {args.command}: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # a full, read-only or quota-bound disk while writing results
        import errno
        if e.errno not in (errno.ENOSPC, errno.EDQUOT, errno.EROFS):
            raise
        print(f"dualcl {args.command}: error: {e.strerror} while writing {e.filename or 'the results'}; "
              "the previous output files are kept (outputs are written to a temporary file, then renamed)",
              file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
