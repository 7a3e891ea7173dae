"""`dualcl eval`: a policy's capture rate, capture timestep and collision rate; the records and
printouts that `dualcl eval`, `tune` and `experiment` share."""
from __future__ import annotations

import json
import os
from pathlib import Path

from dualcl.cli.checks import (check_out_file, check_task_values, check_weights_apply, common_args, parse_params,
                               scenario_name, setup, weights_arg, weights_file)
from dualcl.files import atomic_write_text

#: where experiment, tune and behaviour write when --out / --record is not given: never docs/ (the
#: committed results), which only an explicit --out docs/... writes
DEFAULT_RESULTS = "runs/results"

#: the machine a record was made on, beside its CPU model (records name the CPU they ran on)
MACHINE_NOTE = f"{os.cpu_count()} logical CPUs"


def write_json(data: dict, path: str | Path) -> Path:
    """Atomically (dualcl.files.atomic_write_text), NaN refused, other objects as text."""
    return atomic_write_text(path, json.dumps(data, indent=2, allow_nan=False, default=str))


def fmt_minutes(s: float) -> str:
    return f"{s:.0f} s ({s / 60:.1f} min)"


def command_line(sub: str, args, *parts) -> str:
    extra = [f"--episodes {args.episodes}", "--seeds " + " ".join(map(str, args.seeds))]
    if args.steps != 800:
        extra.append(f"--steps {args.steps}")
    if args.device != "cpu":
        extra.append(f"--device {args.device}")
    if args.threads:
        extra.append(f"--threads {args.threads}")
    if getattr(args, "compile", False):
        extra.append("--compile")
    if args.profile != "release":
        extra.append(f"--profile {args.profile}")
    extra += [f"--world {w}" for w in getattr(args, "world", None) or []]
    if getattr(args, "weights", "default") != "default":
        extra.append(f"--weights {args.weights}")
    return " ".join(["dualcl", sub, *parts, *extra])


# ---------------------------------------------------------------------- eval
def cmd_eval(args) -> int:
    from dualcl.env.scenario_specs import SCENARIO_NAMES
    from dualcl.eval.experiments import evaluate_spec

    device, config = setup(args)
    check_task_values(args.catch_radius, args.evader_speed)
    check_weights_apply(args.weights, [args.policy])
    if args.all_scenarios and args.scenario:
        raise ValueError("give either --scenario or --all-scenarios, not both")
    scenarios = list(SCENARIO_NAMES) if args.all_scenarios else (args.scenario or [])
    scenarios = [scenario_name(s) for s in scenarios]
    if not scenarios:
        raise ValueError("give --scenario NAME|FILE (one or more) or --all-scenarios; valid names: "
                         f"{', '.join(SCENARIO_NAMES)}, training")
    from dualcl.env.scenarios import check_plausible
    from dualcl.env.scenarios import sampler_for
    played = {}  # scenario -> (d_c, v_e) it actually plays (a scenario file's values win)
    for s in scenarios:  # fail on a bad name or an implausible speed before any episode is played
        sampler = sampler_for(s, args.catch_radius, args.evader_speed, device, config)
        check_plausible(args.catch_radius, args.evader_speed, sampler, dt=config.dt)
        played[s] = (float(sampler.catch_radius), float(sampler.evader_speed))
    if args.json:
        check_out_file(args.json, "--json")
    finished: dict = {}

    def keep(partial: dict) -> None:  # after each scenario: the record so far, on disk when --json is given
        finished.update(partial)
        if args.json:
            write_json({**partial, "complete": False,
                         "missing": [s for s in scenarios if s not in partial["results"]]}, args.json)
    try:
        with signals_raise() as stop:
            record = evaluate_spec(args.policy, scenarios, args.catch_radius, args.evader_speed, args.episodes,
                                   args.seeds, device, config, weights_file(args.weights),
                                   parse_params(args.param), progress=not args.no_progress,
                                   allow_profile_mismatch=args.allow_profile_mismatch,
                                   deterministic=args.deterministic, on_scenario=keep,
                                   compile_env=args.compile)
    except Interrupted:
        import sys
        done = list(finished.get("results", {}))
        missing = [s for s in scenarios if s not in done]
        if done:
            print_results(finished["results"], config.world)
        where = (f"the finished ones are in {args.json}" if args.json and done else
                 "nothing was finished" if not done else "give --json FILE to keep them on disk")
        print(f"{stop.name}: evaluation interrupted; finished: {', '.join(done) or 'none'}; "
              f"missing: {', '.join(missing)}; {where}", file=sys.stderr)
        return 128 + stop.signum
    record["complete"] = True
    info = record["policy"]
    src = ""
    if info["kind"] == "heuristic":
        src = f" (weights: {info['weights_file'] or 'dataclass defaults'})"
    for s, (d_c, v_e) in played.items():
        if (d_c, v_e) != (float(args.catch_radius), float(args.evader_speed)):
            print(f"note: scenario file {s} sets d_c = {d_c:g} m, v_e = {v_e:g} m/s: the scenario file's "
                  f"values win over the command line's (--catch-radius {args.catch_radius:g}, "
                  f"--evader-speed {args.evader_speed:g})")
    values = set(played.values())
    if len(values) == 1:
        d_c, v_e = next(iter(values))
        task_text = f"d_c = {d_c:g} m, v_e = {v_e:g} m/s"
    else:
        task_text = "d_c / v_e per scenario: " + ", ".join(f"{s} {d:g} m / {v:g} m/s"
                                                            for s, (d, v) in played.items())
    print(f"policy {args.policy}{src}; world profile {config.world.profile}; "
          f"{task_text}; "
          f"{len(args.seeds)} seed(s) x {args.episodes} episodes x {args.steps} steps; "
          + ("mean (std) over seeds" if len(args.seeds) > 1 else "one seed: no spread"))
    print_results(record["results"], config.world)
    print(f"total {record['wall_s']:.1f} s on {record['device']} ({record['device_name']})")
    if args.json:
        print(f"wrote {write_json(record, args.json)}")
    return 0


def boundary_label(world) -> tuple[str, str]:
    """(column header, definition) of the out_of_arena rate in ``world``: in a solid arena (paper) no
    drone can leave, the rate counts episodes in which the wall or ceiling stopped a drone; in an open
    one (release) it counts episodes in which a drone flew beyond the wall or above the ceiling."""
    if world.resolved().solid_arena:
        return "wall/ceiling", ("wall/ceiling: share of episodes in which a drone touched the wall or the "
                                "ceiling (solid in this world: no drone leaves)")
    return "left arena", "left arena: share of episodes in which a drone flew beyond the wall or above the ceiling"


#: what the collision rate printed beside a capture rate means (dualcl.eval.evaluate)
COLLISION_DEFINITION = ("collision rate: share of episodes with any drone-obstacle contact (at any step, "
                        "captured or not)")


def print_results(results: dict, world=None) -> None:
    from dualcl.env.profiles import WorldConfig
    header, definition = boundary_label(world or WorldConfig())
    w = max(16, *(len(s) for s in results))
    print(f"{'scenario':<{w}}  {'capture rate':>14}  {'capture timestep':>16}  {'collision rate':>14}  "
          f"{header:>14}  {'wall-clock':>10}")
    for s, r in results.items():
        m = r["summary"]
        print(f"{s:<{w}}  {m['capture_rate']['text']:>14}  {m['capture_timestep']['text']:>16}  "
              f"{m['collision_rate']['text']:>14}  {m['out_of_arena_rate']['text']:>14}  {r['wall_s']:9.1f}s")
    print(f"{COLLISION_DEFINITION}; {definition}")


class Interrupted(Exception):
    """SIGINT or SIGTERM arrived inside ``signals_raise()``."""


class signals_raise:
    """Context manager: SIGINT and SIGTERM raise Interrupted (``.name``, ``.signum`` say which), so a
    long evaluation can keep what it finished; the previous handlers come back on exit."""

    def __enter__(self):
        import signal
        self.name, self.signum = None, 0

        def handler(signum, frame):
            self.signum, self.name = signum, signal.Signals(signum).name
            raise Interrupted(self.name)
        self._old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
        return self

    def __exit__(self, *exc):
        import signal
        for s, h in self._old.items():
            signal.signal(s, h)
        return False


# ---------------------------------------------------------------------- registration
def register(sub) -> None:
    e = sub.add_parser("eval", help="evaluate a policy: capture rate, capture timestep, collision rate",
                       description="Play --episodes episodes per seed, all in parallel, and report capture "
                                   "rate, capture timestep (first capture step, T for a failed episode) and "
                                   "collision rate as mean (std) over seeds.")
    e.add_argument("--policy", required=True, help="built-in name (angelani, janosov, apf, chase, posts, posts-assigned, cage, cage-tight, lid, hover, random), "
                                                   "dualcl (the shipped DualCL policy), dualcl-posts / dualcl-assigned / dualcl-lid (DualCL with demonstrations; dualcl-lid: the run at the target phase) or a trained run folder / checkpoint")
    e.add_argument("--scenario", nargs="+", help="scenario name(s), 'training' (or its alias 'train', as in "
                                                 "`dualcl train --task`: the training distribution), or .yaml "
                                                 "scenario file(s)")
    e.add_argument("--all-scenarios", action="store_true", help="the six test scenarios")
    e.add_argument("--catch-radius", type=float, default=0.12, help="d_c [m] (default 0.12)")
    e.add_argument("--evader-speed", type=float, default=2.4, help="v_e [m/s] (default 2.4)")
    common_args(e)
    weights_arg(e)
    e.add_argument("--param", action="append", metavar="NAME=VALUE",
                   help="override one weight of a built-in policy (repeatable), e.g. --param c_inter=0.3")
    e.add_argument("--deterministic", action="store_true",
                   help="trained policies: play the mean action (a DACOOP run: its most probable grid index) instead of "
                        "sampling (the default, as trained)")
    e.add_argument("--json", help="write the full record (results, parameters, version, commit, device, time) here")
    e.set_defaults(fn=cmd_eval)
