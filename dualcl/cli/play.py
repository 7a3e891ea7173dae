"""`dualcl render` (PNG + GIF of one episode, or of a flight log), `dualcl replay` (a 3D HTML page of
one episode) and `dualcl behaviour` (Fig. 6: roles, enclosure, closing distance)."""
from __future__ import annotations

import json
from pathlib import Path

import torch

from dualcl.cli.checks import (check_min, check_out_dir, check_out_file, check_seeds, check_task_values, check_video,
                               policy_label, profile_args, world_config)
from dualcl.cli.eval import DEFAULT_RESULTS
from dualcl.files import atomic_write_text, display_path
from dualcl.machine import pick_device


def cmd_render(args) -> int:
    from dualcl.env.pursuit import EnvConfig
    from dualcl.eval.specs import load_policy_spec
    from dualcl.eval.render import render_episode
    from dualcl.eval.rollout import record_episode

    if args.log is not None:  # a flight log of `dualcl fly`, drawn like a simulated episode
        from dualcl.deploy.flightlog import log_episode, read_log
        check_video(args.video)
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
    check_video(args.video)
    check_out_dir(args.out, "--out")
    config = EnvConfig(episode_length=args.steps, world=world_config(args))
    from dualcl.env.scenarios import sampler_for  # a name, a file, or training / train / training:K as in eval
    sampler = sampler_for(args.scenario, args.catch_radius, args.evader_speed, device, config)
    from dualcl.env.scenarios import check_plausible
    check_plausible(args.catch_radius, args.evader_speed, sampler)  # before the episode is played
    tasks = sampler.sample(1, torch.Generator(device=device).manual_seed(args.seed))
    policy, _ = load_policy_spec(args.policy, device, config=config, allow_profile_mismatch=args.allow_profile_mismatch)
    meta = {"scenario": args.scenario, "policy": args.policy, "seed": args.seed, "profile": args.profile}
    ep = record_episode(policy, tasks, config, meta=meta)
    paths = render_episode(ep, args.out, name=f"{Path(args.scenario).stem.replace(':', '-')}-{policy_label(args.policy)}",
                           video=None if args.video == "none" else args.video)
    metrics = {"scenario": args.scenario, "policy": args.policy, "seed": args.seed, "profile": args.profile,
               "catch_radius": round(ep.catch_radius, 6), "evader_speed": round(ep.evader_speed, 6), "captured": ep.captured,
               "capture_step": ep.capture_step, "capture_time_s": round(ep.capture_step * ep.dt, 3),
               "collisions": ep.collisions, "min_distance": round(ep.min_distance, 4),
               "files": {k: str(v) for k, v in paths.items()}}
    atomic_write_text(Path(args.out) / "metrics.json", json.dumps(metrics, indent=2))
    print(f"{args.scenario} / {args.policy} (seed {args.seed}, d_c = {ep.catch_radius:.3g} m, "
          f"v_e = {ep.evader_speed:.3g} m/s): " + (f"captured at step {ep.capture_step} "
                                                f"({ep.capture_step * ep.dt:.2f} s)" if ep.captured else
                                                f"not captured in {args.steps} steps"))
    print(f"  collisions (drone-steps): {ep.collisions}, closest approach {ep.min_distance:.3f} m")
    for kind, path in paths.items():
        print(f"  {kind}: {path}")
    return 0


def cmd_replay(args) -> int:
    from tqdm import tqdm

    from dualcl.eval.replay import import_plotly, shown_steps, write_replay
    from dualcl.env.pursuit import EnvConfig
    from dualcl.env.scenarios import check_plausible
    from dualcl.env.scenarios import sampler_for
    from dualcl.eval.specs import load_policy_spec
    from dualcl.eval.rollout import record_episode

    device = pick_device(args.device)
    check_min("--steps", args.steps)
    check_min("--stride", args.stride)
    check_seeds([args.seed], "--seed")
    check_task_values(args.catch_radius, args.evader_speed)
    if not str(args.out).lower().endswith((".html", ".htm")):
        raise ValueError(f"--out {args.out}: expected a .html file name")
    check_out_file(args.out, "--out")
    import_plotly()
    config = EnvConfig(episode_length=args.steps, world=world_config(args))
    sampler = sampler_for(args.scenario, args.catch_radius, args.evader_speed, device, config)  # aliases too
    check_plausible(args.catch_radius, args.evader_speed, sampler)
    tasks = sampler.sample(1, torch.Generator(device=device).manual_seed(args.seed))
    print(f"replay: playing {args.scenario} / {args.policy} (seed {args.seed}), one episode of {args.steps} steps",
          flush=True)
    policy, _ = load_policy_spec(args.policy, device, config=config, allow_profile_mismatch=args.allow_profile_mismatch,
                                 deterministic=args.deterministic)
    meta = {"scenario": args.scenario, "policy": policy_label(args.policy), "seed": args.seed,
            "profile": config.world.profile}
    # the bar counts the policy's calls: one per step (record_episode plays exactly the episode)
    with tqdm(total=args.steps, desc="playing", unit=" steps", leave=False, dynamic_ncols=True) as bar:
        def stepped(obs):
            action = policy(obs)
            bar.update(1)
            return action
        ep = record_episode(stepped, tasks, config, meta=meta)
    print(f"{args.scenario} / {args.policy} (seed {args.seed}, d_c = {ep.catch_radius:.3g} m, v_e = "
          f"{ep.evader_speed:.3g} m/s): " + (f"captured at step {ep.capture_step} ({ep.capture_step * ep.dt:.2f} s)"
                                            if ep.captured else f"not captured in {args.steps} steps"))
    shown = len(shown_steps(ep.drone_pos.shape[0], args.stride, ep.capture_step if ep.captured else None))
    print(f"replay: building the page ({shown} frames) and writing {args.out} ...", flush=True)
    path = write_replay(ep, args.out, args.stride, args.trail, progress=True)
    print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB, opens offline in any browser)")
    return 0


def cmd_behaviour(args) -> int:
    from dualcl.eval.behaviour import NOTES, markdown, nan_back, no_nan, plot, run
    device = pick_device(args.device)
    check_min("--episodes", args.episodes)
    check_min("--steps", args.steps)
    check_min("--threads", args.threads)
    check_seeds([args.seed], "--seed")
    check_task_values(args.catch_radius, args.evader_speed)
    if not args.window > 0:
        raise ValueError(f"--window {args.window}: must be > 0 seconds")
    compare = {}
    for f in args.compare or []:
        if not Path(f).is_file():
            raise FileNotFoundError(f"--compare {f}: no such file")
        data = json.loads(Path(f).read_text())
        if data.get("experiment") != "behaviour":
            raise ValueError(f"--compare {f}: not a `dualcl behaviour` JSON")
        compare[data.get("label", Path(f).stem)] = nan_back(data["summary"])
    check_out_dir(args.out, "--out")
    if args.threads:
        torch.set_num_threads(args.threads)
    label = args.label or policy_label(args.policy)
    result = run(args.policy, args.episodes, args.seed, args.scenario, args.catch_radius, args.evader_speed, args.steps,
                 device, world_config(args), args.window, args.deterministic, args.allow_profile_mismatch,
                 progress=not args.no_progress)
    parts = [f"--policy {args.policy}", f"--episodes {args.episodes}"]
    for flag, value, default in (("--scenario", args.scenario, "empty"), ("--catch-radius", args.catch_radius, 0.12),
                                 ("--evader-speed", args.evader_speed, 2.4), ("--seed", args.seed, 0),
                                 ("--steps", args.steps, 800), ("--window", args.window, 1.0),
                                 ("--label", args.label, None), ("--out", args.out, DEFAULT_RESULTS),
                                 ("--threads", args.threads, None), ("--profile", args.profile, "release")):
        if value != default:
            parts.append(f"{flag} {value:g}" if isinstance(value, float) else f"{flag} {value}")
    parts += [f"--world {w}" for w in args.world or []] + (["--deterministic"] if args.deterministic else [])
    parts += [f"--compare {display_path(f)}" for f in args.compare or []]
    command = "dualcl behaviour " + " ".join(parts)
    result["command"], result["label"] = command, label
    out = Path(args.out)
    js = atomic_write_text(out / f"behaviour-{label}.json", json.dumps(no_nan(result), indent=1, allow_nan=False,
                                                                       default=str))
    png = plot({label: result["summary"], **compare}, out / f"behaviour-{label}.png")
    meta = {**result["params"], "wall_s": result["wall_s"], "device_name": result["device_name"],
            "git_commit": result["git_commit"]}
    md = markdown(label, result["summary"], command, meta) + f"\n![behaviour]({png.name})\n\nData: [{js.name}]({js.name})\n"
    mdp = out / f"behaviour-{label}.md"
    if mdp.exists() and NOTES in mdp.read_text():  # a rerun keeps the hand-written reading of the numbers
        md += "\n" + NOTES + mdp.read_text().split(NOTES, 1)[1]
    atomic_write_text(mdp, md)
    s = result["summary"]
    print(f"{label}: capture rate {s['capture_rate']:.3f}; pursuit steps: split {s['pursuit']['split_share']:.3f}, "
          f"interceptors {s['pursuit']['mean_intercepting']:.2f}, largest gap {s['pursuit']['mean_largest_gap_rad']:.2f} rad, "
          f"enclosed {s['pursuit']['enclosed_share']:.3f}; {result['wall_s']:.0f} s")
    print(f"wrote {js}, {png}, {mdp}")
    return 0


# ---------------------------------------------------------------------- registration
def register_render(sub) -> None:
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
    profile_args(r)
    r.set_defaults(fn=cmd_render)


def register_replay(sub) -> None:
    from dualcl.eval.replay import MAX_FRAMES, TRAIL_SECONDS
    r = sub.add_parser("replay", help="play one episode and write a self-contained 3D HTML replay (plotly)",
                       description="Play one episode and write one HTML file that needs no network: arena, "
                                   "obstacles to scale, drones and evader with trails, play/pause, a time slider, "
                                   "an orbitable camera, the capture marked. Needs the 'replay' extra (plotly).")
    r.add_argument("--policy", required=True, help="built-in name (apf, janosov, angelani, chase, ...), dualcl (the "
                                                   "shipped DualCL policy) or a trained run folder / checkpoint")
    r.add_argument("--scenario", required=True, help="scenario name, 'training', or a .yaml scenario file")
    r.add_argument("--out", required=True, help="output .html file")
    r.add_argument("--seed", type=int, default=0, help="task seed (default 0)")
    r.add_argument("--catch-radius", type=float, default=0.12, help="d_c [m] (default 0.12)")
    r.add_argument("--evader-speed", type=float, default=2.4, help="v_e [m/s] (default 2.4)")
    r.add_argument("--steps", type=int, default=800, help="episode length T (default 800)")
    r.add_argument("--stride", type=int, default=2, help="a frame every STRIDE steps (raised to keep <= "
                                                         f"{MAX_FRAMES} frames; default 2)")
    r.add_argument("--trail", type=float, default=TRAIL_SECONDS, help=f"trail length [s] (default {TRAIL_SECONDS})")
    r.add_argument("--deterministic", action="store_true", help="trained policies: play the mean action")
    r.add_argument("--device", default="cpu", help="cpu, cuda or auto")
    profile_args(r)
    r.set_defaults(fn=cmd_replay)


def register_behaviour(sub) -> None:
    from dualcl.eval import behaviour
    b = sub.add_parser("behaviour", help="Fig. 6 behaviour analysis: roles (chasing / intercepting), enclosure, "
                                         "closing distance over many parallel episodes",
                       description=behaviour.__doc__.split("\n\n")[1] if behaviour.__doc__ else None)
    b.add_argument("--policy", required=True, help="built-in name (apf, ...), dualcl (shipped) or a trained run folder / checkpoint")
    b.add_argument("--episodes", type=int, default=1000, help="episodes, all in parallel (default 1000)")
    b.add_argument("--scenario", default="empty", help="scenario (default empty, as Fig. 6)")
    b.add_argument("--catch-radius", type=float, default=0.12, help="d_c [m] (default 0.12)")
    b.add_argument("--evader-speed", type=float, default=2.4, help="v_e [m/s] (default 2.4)")
    b.add_argument("--seed", type=int, default=0, help="task seed (default 0)")
    b.add_argument("--steps", type=int, default=800, help="episode length T (default 800)")
    b.add_argument("--window", type=float, default=1.0, help="final-approach window before capture [s] (default 1)")
    b.add_argument("--label", help="name in the output files (default: the policy's name / run folder)")
    b.add_argument("--compare", nargs="+", metavar="JSON", help="other behaviour-*.json to draw in the same plot")
    b.add_argument("--out", default=DEFAULT_RESULTS, help="output folder (default %(default)s)")
    b.add_argument("--deterministic", action="store_true", help="trained policies: play the mean action")
    b.add_argument("--device", default="cpu", help="cpu, cuda or auto")
    b.add_argument("--threads", type=int, help="torch CPU threads")
    b.add_argument("--no-progress", action="store_true")
    profile_args(b)
    b.set_defaults(fn=cmd_behaviour)
