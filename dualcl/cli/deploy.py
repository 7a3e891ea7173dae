"""`dualcl export RUN --out DIR` (the trained actor as ONNX + safetensors + policy.json, see
dualcl.deploy.export) and `dualcl fly` (a policy flying a simulated plant or real Crazyflies)."""
from __future__ import annotations

import json

from dualcl.cli.checks import (check_out_dir, check_out_file, check_seeds, check_task_values, profile_line,
                               trained_game_fields)

EXAMPLES = """examples:
  dualcl export dualcl --out runs/export/dualcl            # the shipped DualCL policy
  dualcl export runs/empty-easy --out deploy/empty-easy
  dualcl export runs/empty-easy --out deploy/empty-easy --force --bench   # overwrite, print latency
"""


def cmd_export(args) -> int:
    from dualcl.deploy import export as ex
    if args.bench_runs < 1:
        raise ValueError(f"--bench-runs must be >= 1, got {args.bench_runs}")
    from pathlib import Path
    out = Path(args.out)
    check_out_dir(args.out, "--out")
    if args.actor_only:  # what a shipped policy keeps as package data (`make ship`); no ONNX
        if args.bench:
            raise ValueError("--bench times the ONNX graph, which --actor-only does not write")
        md = ex.export_actor(args.run, args.out, force=args.force, source=args.source_name)
        print(json.dumps({"weights": str(out / ex.WEIGHTS_NAME), "metadata": str(out / ex.META_NAME),
                          "profile": md["world"]["profile"], "weights_sha256": md["weights"]["sha256"],
                          "frames": (md["source"]["counters"] or {}).get("frames")}))
        return 0
    try:
        import onnx  # noqa: F401
        import onnxruntime  # noqa: F401
    except ImportError as e:
        raise ValueError(f"dualcl export needs the deploy extra (pip install -e '.[deploy]'): {e}") from None
    md = ex.export_run(args.run, args.out, force=args.force)
    summary = {"onnx": str(out / ex.ONNX_NAME), "weights": str(out / ex.WEIGHTS_NAME),
               "metadata": str(out / ex.META_NAME), "profile": md["world"]["profile"],
               "layout_sha256": md["observation"]["sha256"], "frames": (md["source"]["counters"] or {}).get("frames"),
               "check_max_abs_diff": md["export_check_max_abs_diff"]}
    if args.bench:
        summary["latency"] = ex.latency(out / ex.ONNX_NAME, runs=args.bench_runs)
    print(json.dumps(summary))
    return 0


def register(subparsers) -> None:
    import argparse
    e = subparsers.add_parser("export", help="export a run's actor: ONNX (mean), safetensors, policy.json",
                              epilog=EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    e.add_argument("run", metavar="POLICY", help="a shipped policy's name (dualcl, dualcl-posts, dualcl-assigned, "
                   "dualcl-lid), a kept baseline's name (mappo-target, ...) or a training run folder / checkpoint")
    e.add_argument("--out", required=True, metavar="DIR", help="output folder for policy.onnx, actor.safetensors, "
                                                               "policy.json")
    e.add_argument("--force", action="store_true", help="overwrite export files already in --out")
    e.add_argument("--bench", action="store_true", help="also print single-step latency for 4 drones "
                                                        "(onnxruntime vs PyTorch, CPU)")
    e.add_argument("--bench-runs", type=int, default=1000, help="timed steps for --bench")
    e.add_argument("--actor-only", action="store_true", help="write actor.safetensors + policy.json only (no ONNX; "
                   "needs no deploy extra): a shipped policy's package data")
    e.add_argument("--source-name", metavar="TEXT", help="record TEXT as the source run in policy.json instead of "
                   "its absolute path (package data must not name the building machine's paths)")
    e.set_defaults(fn=cmd_export)
    register_fly(subparsers)


# ---------------------------------------------------------------------- dualcl fly
FLY_EXAMPLES = """examples:
  # the shipped policy against a virtual evader, the simulator as the plant, in real time
  dualcl fly --backend sim --policy docs/results/mappo-runs/fast-paper-bf16-s0 --profile paper \\
      --scenario empty --catch-radius 0.3 --evader-speed 1.0 --log flights/sim.jsonl
  # the same through a simulated radio and motion-capture system
  dualcl fly --backend sim --policy deploy/policy.onnx --latency 0.01 --jitter 0.005 --drop 0.02 \\
      --pos-noise 0.001 --log flights/sim-noisy.jsonl
  # four Crazyflies, Vicon; first print the setpoints without sending anything
  dualcl fly --backend crazyflie --policy deploy/policy.onnx --scenario empty \\
      --uris radio://0/80/2M/E7E7E7E701 radio://0/80/2M/E7E7E7E702 radio://0/80/2M/E7E7E7E703 \\
      radio://0/80/2M/E7E7E7E704 --mocap vicon --mocap-host 192.168.1.10 --log flights/cf.jsonl --dry-run
  dualcl render --log flights/cf.jsonl --out flights/render
  # motors off at once on every listed drone (when no dualcl fly holds the radio; during a
  # flight a second Ctrl-C / SIGTERM / SIGHUP / SIGQUIT is the kill)
  dualcl fly --backend crazyflie --kill --uris radio://0/80/2M/E7E7E7E701 radio://0/80/2M/E7E7E7E702

The mean action flies by default; --sample draws the policy's action noise (as it was trained).
SIGINT (Ctrl-C), SIGTERM, SIGHUP and SIGQUIT land every drone and close the log with an "end"
event; a second signal stops every drone's motors at once.

exit status: 0 a flight that ended normally; 1 a safety landing (a signal, a safety check, an
emergency stop, an error in flight) or, with --kill, a drone that could not be reached; 2 a refused
option (nothing was started); 3 invalid: in real time the loop kept fewer than 95 % of its ticks (a
busy machine), so the policy did not fly at its rate (the log's "end" event records "valid" and the
kept share)
"""

def task_defaults(policy, args):
    task = policy.task or {}
    dc = args.catch_radius if args.catch_radius is not None else float(task.get("catch_radius", 0.12))
    ve = args.evader_speed if args.evader_speed is not None else float(task.get("evader_speed", 2.4))
    return dc, ve


def build_flight(args, clock=None, printer=print, policy=None):
    """(runner, log) of ``dualcl fly``'s arguments; every check happens before anything starts."""
    import dataclasses
    import math

    import torch

    from dualcl.deploy import flightlog, observe, runner, safety, sim
    from dualcl.deploy.policy import load_flight_policy
    from dualcl.env.profiles import GAME_FIELDS, WorldConfig, check_profile_match
    from dualcl.env.scenarios import check_plausible
    from dualcl.sim.crazyflie import GRAVITY

    if args.policy is None:
        raise ValueError("--policy is required (the policy to fly; only --kill goes without)")
    if args.log is None:
        raise ValueError("--log is required (the flight log file; only --kill goes without)")
    check_out_file(args.log, "--log")
    from pathlib import Path
    if Path(args.log).exists() and not args.force:
        raise ValueError(f"--log {args.log}: exists (an earlier flight's log?); pick another name or pass --force "
                         "to overwrite it")
    check_seeds([args.seed], "--seed")
    # every safety parameter finite and within its stated bounds (dualcl.deploy.safety.BOUNDS)
    for name in ("rate", "pose_timeout", "fence_margin", "kill_margin", "tumble_angle", "min_vbat",
                 "link_timeout", "gyro_timeout"):
        safety.check_bound(name, getattr(args, name))
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise ValueError(f"--duration {args.duration}: must be a finite number > 0 s")
    if args.dry_run_cycles < 1:
        raise ValueError(f"--dry-run-cycles {args.dry_run_cycles}: must be >= 1")
    if args.plant_dt is not None and not (math.isfinite(args.plant_dt) and 0 < args.plant_dt <= 0.05):
        raise ValueError(f"--plant-dt {args.plant_dt}: must be in (0, 0.05] s (a physics step)")
    from dualcl.deploy.estimate import AlphaBetaFilter
    try:
        AlphaBetaFilter(args.alpha)
    except ValueError as e:
        raise ValueError(f"--alpha {args.alpha}: {e}") from None
    if args.backend == "crazyflie" and not args.dry_run:
        if not args.uris:
            raise ValueError("--backend crazyflie needs --uris (one radio URI per drone)")
        if not (args.mocap and args.mocap_host):
            raise ValueError("--backend crazyflie needs --mocap TYPE and --mocap-host HOST (the drones' poses)")
    if args.backend == "sim" and (args.uris or args.mocap):
        raise ValueError("--uris / --mocap apply to --backend crazyflie only")
    if args.virtual_time and args.backend != "sim":
        raise ValueError("--virtual-time applies to --backend sim only")
    # the mean action unless --sample (--deterministic: the old spelling of the default, accepted)
    policy = policy or load_flight_policy(args.policy, deterministic=not args.sample, seed=args.seed)
    # the game fields the run switched (GAME_FIELDS: world.evader_law) fly as `dualcl eval` plays them,
    # under --profile too: the run's record (trained_game_fields), or an export's recorded overrides
    game = {**{k: v for k, v in policy.world_overrides.items() if k in GAME_FIELDS}, **trained_game_fields(args)}
    world = dataclasses.replace(policy.world(), **game)
    if args.profile is not None and args.profile != policy.profile:
        check_profile_match(policy.profile, args.profile, f"policy {args.policy!r}", args.allow_profile_mismatch)
        world = WorldConfig(args.profile, **game)
    printer(profile_line(world.profile, "--profile" if args.profile is not None else
                         f"the world {args.policy} was trained in", game))
    dc, ve = task_defaults(policy, args)
    check_task_values(dc, ve)
    from dualcl.env.pursuit import EnvConfig
    from dualcl.env.scenarios import sampler_for  # a name, a file, or training / train (the training distribution)
    sampler = sampler_for(args.scenario, dc, ve, "cpu", EnvConfig(world=world))
    check_plausible(dc, ve, sampler)
    task = sampler.sample(1, torch.Generator().manual_seed(args.seed))
    n = task.num_drones
    if hasattr(policy, "check_widths"):
        policy.check_widths(n)  # a wrong observation / action width: refused here, before take-off
    if args.uris and len(args.uris) != n:
        raise ValueError(f"--uris: {len(args.uris)} given, the task flies {n} drones")
    if args.bodies and len(args.bodies) != n:
        raise ValueError(f"--bodies: {len(args.bodies)} given, the task flies {n} drones")
    config = observe.flight_config(world, policy.dt, policy.episode_length)
    period = 1.0 / args.rate
    fworld = observe.FlightWorld(task, config, period)
    # a dry run sends nothing, so it need not keep time: the virtual clock gives exactly its cycles
    clock = clock or (runner.VirtualClock() if args.virtual_time or args.dry_run else runner.RealClock())
    hover_thrust = fworld.rotors.mass * GRAVITY
    calibration = None
    if args.calibration:
        import json
        from pathlib import Path
        try:
            calibration = json.loads(Path(args.calibration).read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise ValueError(f"--calibration {args.calibration}: cannot read a JSON {{uri: hover command}}: {e}") from None

    def sim_plant():
        return sim.SimPlant(task, world, clock, latency=args.latency, jitter=args.jitter, drop=args.drop,
                            pos_noise=args.pos_noise, rot_noise=args.rot_noise, gyro_noise=args.gyro_noise,
                            mocap_latency=args.mocap_latency, seed=args.seed, plant_dt=args.plant_dt)
    duration = args.duration
    if args.dry_run:
        from dualcl.deploy.thrust import ThrustMap
        from dualcl.deploy.dryrun import DRY_RUN_HOVER_CMD, DryRunSink
        uris = args.uris or [f"drone{i}" for i in range(n)]
        maps = [ThrustMap((calibration or {}).get(u, DRY_RUN_HOVER_CMD), hover_thrust, law=args.thrust_law)
                for u in uris]
        source, sink = sim_plant(), DryRunSink(args.backend, maps, printer)
        duration = (args.dry_run_cycles - 0.5) / args.rate
    elif args.backend == "sim":
        source = sink = sim_plant()
    else:
        from dualcl.deploy.crazyflie import CrazyflieSwarm
        from dualcl.deploy.sources import MocapSource
        bodies = args.bodies or [f"cf{i + 1}" for i in range(n)]
        source = MocapSource(args.mocap, args.mocap_host, bodies, clock)
        sink = CrazyflieSwarm(args.uris, clock, hover_thrust, calibration=calibration, pose_timeout=args.pose_timeout,
                              thrust_law=args.thrust_law, link_timeout=args.link_timeout,
                              gyro_timeout=args.gyro_timeout, check_gyro=args.rates == "gyro")
    act = task.obstacle_active[0]
    obstacles = [[float(x), float(y), float(h), float(r)] for (x, y), h, r in
                 zip(task.obstacle_xy[0][act].tolist(), task.obstacle_height[0][act].tolist(),
                     task.obstacle_radius[0][act].tolist())]
    from dualcl.deploy.export import layout_dict
    meta = {"scenario": args.scenario, "seed": args.seed, "backend": args.backend, "dry_run": args.dry_run,
            "rate_hz": args.rate, "policy": policy.describe(), "world": world.resolved().describe(),
            "task": {"catch_radius": float(task.catch_radius[0]), "evader_speed": float(task.evader_speed[0]),
                     "drone_pos": task.drone_pos[0].tolist(),
                     "evader_pos": task.evader_pos[0].tolist(), "obstacles": obstacles},
            "arena": {"radius": fworld.arena.radius, "height": fworld.arena.height},
            "collision_radius": config.collision_radius, "sink": sink.describe(),
            "safety": {"fence_margin": args.fence_margin, "kill_margin": args.kill_margin,
                       "pose_timeout": args.pose_timeout, "tumble_angle_deg": args.tumble_angle,
                       "min_vbat": args.min_vbat, "link_timeout": args.link_timeout,
                       "gyro_timeout": args.gyro_timeout, "kept_window_s": runner.KEPT_WINDOW_S,
                       "min_kept_ticks": runner.MIN_KEPT_TICKS},
            "thrust_law": args.thrust_law,
            "estimation": {"velocity": f"alpha-beta, alpha {args.alpha}", "rates": args.rates},
            "observation": layout_dict(), "uris": args.uris, "bodies": args.bodies,
            "units": "SI, world frame z up (arena axis on z), quaternions (w, x, y, z) body -> world, "
                     "setpoint = body rates rad/s + collective thrust N, command = cflib send_setpoint args"}
    log = flightlog.FlightLog(args.log, meta)
    run = runner.Runner(fworld, policy, source, sink, clock, rate=args.rate, duration=duration, log=log,
                        geofence=safety.Geofence(fworld.arena.radius, fworld.arena.height, args.fence_margin,
                                                 args.kill_margin),
                        watchdog=safety.Watchdog(args.pose_timeout), battery=safety.BatteryMonitor(args.min_vbat),
                        alpha=args.alpha, rates=args.rates, stop_on_capture=args.stop_on_capture,
                        tumble=safety.TumbleGuard(args.tumble_angle), kept_window=runner.KEPT_WINDOW_S)
    return run, log


#: `dualcl fly`'s exit status for a flight that ended normally but is invalid: on the wall clock the
#: loop kept too few of its ticks (dualcl.deploy.runner.MIN_KEPT_TICKS). 1 stays the safety landing's,
#: 2 a refused option's (dualcl.cli.main).
EXIT_INVALID = 3


def cmd_fly(args) -> int:
    import sys
    if args.kill:
        return cmd_kill(args)
    run, _ = build_flight(args)
    try:
        res = run.run()
    except Exception as e:  # noqa: BLE001 -- in flight: every drone was landed; one line, the safety code
        # (not 2: a bad option is refused by build_flight before anything starts)
        res = run.result
        print(f"flight ended: {res.ended}; {res.cycles} cycles; log: {args.log}")
        print(f"dualcl fly: safety landing: error: {type(e).__name__}: {e}", file=sys.stderr)
        return 1
    outcome = (f"captured after {res.capture_time:.2f} s (cycle {res.capture_cycle})" if res.captured
               else f"not captured (closest {res.min_distance:.3f} m)")
    print(f"flight ended: {res.ended}; {outcome}; {res.cycles} cycles at {args.rate:g} Hz, "
          f"{res.overruns} missed ticks; log: {args.log}")
    invalid = res.invalid_reason()  # a real-time loop that kept < runner.MIN_KEPT_TICKS of its ticks
    if invalid is not None:
        print(f"dualcl fly: {invalid}", file=sys.stderr)
    for drones, why in res.emergency:
        print(f"dualcl fly: EMERGENCY STOP of drone(s) {', '.join(map(str, drones))}: {why}", file=sys.stderr)
    if res.safety is not None:
        print(f"dualcl fly: safety landing: {res.safety}", file=sys.stderr)
        return 1
    return EXIT_INVALID if invalid is not None else 0


def cmd_kill(args, api=None, printer=print) -> int:
    """``dualcl fly --kill --uris ...``: the emergency stop of every listed drone (motors off at once)."""
    import sys

    from dualcl.deploy.radio import kill_swarm
    if args.backend != "crazyflie" or not args.uris:
        raise ValueError("--kill needs --backend crazyflie and --uris (the drones whose motors to stop)")
    missed = kill_swarm(args.uris, api=api, printer=printer)
    if missed:
        print(f"dualcl fly: --kill: {missed} of {len(args.uris)} drone(s) could not be reached", file=sys.stderr)
        return 1
    return 0


def register_fly(subparsers) -> None:
    import argparse

    from dualcl.env.profiles import PROFILE_NAMES
    f = subparsers.add_parser("fly", help="fly a policy: simulated plant or real Crazyflies, 50 Hz, virtual evader",
                              epilog=FLY_EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    f.add_argument("--backend", choices=["sim", "crazyflie"], default="sim")
    f.add_argument("--policy", metavar="POLICY",
                   help="a shipped policy's name (dualcl, dualcl-lid, ...), a kept baseline's name, an exported "
                        "policy.onnx (dualcl export) or a training run folder / checkpoint")
    f.add_argument("--scenario", default="empty", help="scenario name or YAML file, or training (alias train; "
                   "training:K: its layouts with K obstacles) for the training distribution (default empty)")
    f.add_argument("--catch-radius", type=float, help="d_c [m] (default: the policy's training task, else 0.12)")
    f.add_argument("--evader-speed", type=float, help="v_e [m/s] (default: the policy's training task, else 2.4)")
    f.add_argument("--seed", type=int, default=0, help="draws the task (spawns) and the policy's action noise")
    f.add_argument("--sample", action="store_true", help="sample the policy's actions (mean + its action noise, "
                   "as in training); default: the mean action")
    f.add_argument("--deterministic", action="store_true", help="the mean action: the default now, accepted for "
                   "older command lines (no effect)")
    f.add_argument("--profile", choices=PROFILE_NAMES, help="world profile (default: the one the policy was trained in)")
    f.add_argument("--allow-profile-mismatch", action="store_true")
    f.add_argument("--log", metavar="FILE", help="flight log (JSON lines, one per cycle); required")
    f.add_argument("--force", action="store_true", help="overwrite an existing --log file")
    f.add_argument("--kill", action="store_true", help="send the emergency stop (motors off at once) to every "
                   "--uris drone and exit; nothing else (no --policy, no --log)")
    f.add_argument("--rate", type=float, default=50.0, metavar="HZ", help="control rate (default 50; 10-100)")
    f.add_argument("--duration", type=float, metavar="S", help="flight time (default one training episode, T dt)")
    f.add_argument("--stop-on-capture", action="store_true", help="end the flight at the first capture")
    f.add_argument("--dry-run", action="store_true", help="print the first setpoints, send nothing (poses from the simulator)")
    f.add_argument("--dry-run-cycles", type=int, default=5)
    cf = f.add_argument_group("crazyflie backend")
    cf.add_argument("--uris", nargs="+", metavar="URI", help="one cflib radio URI per drone")
    cf.add_argument("--mocap", metavar="TYPE", help="motioncapture type: vicon, optitrack, qualisys, vrpn, ...")
    cf.add_argument("--mocap-host", metavar="HOST", help="the motion-capture server")
    cf.add_argument("--bodies", nargs="+", metavar="NAME", help="rigid-body names per drone (default cf1 cf2 ...)")
    cf.add_argument("--calibration", metavar="FILE", help="JSON {uri: hover command}: skip the hover calibration")
    cf.add_argument("--min-vbat", type=float, default=3.3, help="land a drone below this pm.vbat for 1 s [V] "
                    "(3.0-4.0)")
    cf.add_argument("--thrust-law", choices=["linear", "quadratic"], default="linear",
                    help="command -> thrust of the firmware: linear (battery-compensated thrust, "
                         "CONFIG_ENABLE_THRUST_BAT_COMPENSATED, the default build) or quadratic (Foerster's PWM "
                         "law, firmware built without it)")
    cf.add_argument("--link-timeout", type=float, default=0.25, help="a drone with no packet for this long has "
                    "lost its link: the others land [s] (0.05-2)")
    cf.add_argument("--gyro-timeout", type=float, default=0.1, help="oldest allowed gyro reading (--rates gyro): "
                    "older lands every drone [s] (0.02-0.5)")
    s = f.add_argument_group("sim backend (radio and motion capture)")
    s.add_argument("--latency", type=float, default=0.0, help="radio latency [s]")
    s.add_argument("--jitter", type=float, default=0.0, help="extra radio delay, uniform in [0, jitter] [s]")
    s.add_argument("--drop", type=float, default=0.0, help="probability that a setpoint packet is lost")
    s.add_argument("--pos-noise", type=float, default=0.0, help="motion-capture position noise std [m]")
    s.add_argument("--rot-noise", type=float, default=0.0, help="motion-capture orientation noise std [rad]")
    s.add_argument("--gyro-noise", type=float, default=0.0, help="gyro noise std [rad/s]")
    s.add_argument("--mocap-latency", type=float, default=0.0, help="motion-capture latency [s]")
    s.add_argument("--virtual-time", action="store_true", help="run on a virtual clock (as fast as it computes)")
    s.add_argument("--plant-dt", type=float, help="physics step of the simulated plant [s] (default: the world's "
                                                  "substep, 8 ms in paper, 16 ms in release)")
    g = f.add_argument_group("estimation and safety")
    g.add_argument("--alpha", type=float, default=0.7, help="alpha-beta velocity filter gain (beta: Benedict-Bordner)")
    g.add_argument("--rates", choices=["gyro", "poses"], default="gyro",
                   help="body rates from the gyro (log / simulated) or differentiated poses")
    g.add_argument("--fence-margin", type=float, default=0.2, help="geofence beyond the arena [m] (0-1)")
    g.add_argument("--kill-margin", type=float, default=0.5, help="a drone this far past the geofence gets the "
                   "emergency stop, the others land [m] (0.05-2)")
    g.add_argument("--tumble-angle", type=float, default=60.0, help="a drone tilted beyond this gets the emergency "
                   "stop, the others land [deg] (30-90)")
    g.add_argument("--pose-timeout", type=float, default=0.1, help="watchdog: oldest allowed pose [s] (0.005-0.5)")
    f.set_defaults(fn=cmd_fly)
