"""Subcommands `dualcl eval`, `dualcl tune` and `dualcl experiment` (registered by dualcl.cli)."""
from __future__ import annotations

import json
import time
from pathlib import Path

import torch

from dualcl.env.pursuit import EnvConfig

#: where experiment, tune and behaviour write when --out / --record is not given: never docs/ (the
#: committed results), which only an explicit --out docs/... writes
DEFAULT_RESULTS = "runs/results"
import os  # noqa: E402

#: the machine a record was made on, beside its CPU model (records name the CPU they ran on)
MACHINE_NOTE = f"{os.cpu_count()} logical CPUs"


def _device(name: str) -> torch.device:
    from dualcl.cli import pick_device
    return pick_device(name)


# ---------------------------------------------------------------------- argument checks (before any work)
SEED_MAX = 2 ** 63 - 1
TRAINING_ALIASES = ("training", "train")  # both names of the training distribution, in eval and train


def check_min(flag: str, value, minimum: int = 1) -> None:
    """Refuse an integer option below ``minimum`` (None = not given)."""
    if value is None:
        return
    for v in (value if isinstance(value, (list, tuple)) else [value]):
        if v < minimum:
            raise ValueError(f"{flag} {v}: must be >= {minimum}")


def check_seeds(seeds, flag: str = "--seeds") -> None:
    seen = set()
    for s in seeds:
        if not 0 <= s <= SEED_MAX:
            raise ValueError(f"{flag} {s}: a seed must lie in 0 .. 2**63-1 ({SEED_MAX})")
        if s in seen:
            raise ValueError(f"{flag} lists {s} twice: the std over seeds would be meaningless")
        seen.add(s)


def check_task_values(catch_radius=None, evader_speed=None, radius_flag="--catch-radius",
                      speed_flag="--evader-speed") -> None:
    """d_c > 0 and v_e >= 0, both finite."""
    import math
    if catch_radius is not None and not (math.isfinite(catch_radius) and catch_radius > 0):
        raise ValueError(f"{radius_flag} {catch_radius:g}: the catch radius d_c must be a finite number > 0")
    if evader_speed is not None and not (math.isfinite(evader_speed) and evader_speed >= 0):
        raise ValueError(f"{speed_flag} {evader_speed:g}: the evader speed v_e must be a finite number >= 0")


def check_out_file(path, flag: str) -> None:
    """Refuse an output file path that cannot be written: a folder, or a parent that cannot be
    created or written. Leaves nothing behind."""
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{flag} {path}: is a folder, expected a file name")
    _check_writable_dir(p.parent, flag, path)


def check_out_dir(path, flag: str) -> None:
    """Refuse an output folder that exists as a file or cannot be created / written."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValueError(f"{flag} {path}: is an existing file, expected a folder")
    _check_writable_dir(p, flag, path)


#: An output folder with less free space than this is refused before the work starts (results are
#: JSON, PNG, GIF: well under this for a table; a long GIF can exceed it, and then the write fails
#: with one line and the previous files are kept, see atomic_write_text / render_episode).
MIN_FREE_BYTES = 1 << 20


def _check_writable_dir(folder: Path, flag: str, path) -> None:
    import os
    import shutil
    import tempfile
    missing = []
    d = folder
    while not d.exists() and d != d.parent:
        missing.append(d)
        d = d.parent
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".dualcl-check-", suffix=".tmp")
        os.close(fd)
        os.unlink(tmp)
        free = shutil.disk_usage(folder).free
    except OSError as e:
        raise ValueError(f"{flag} {path}: cannot write there ({e.strerror or e})") from None
    finally:
        for m in missing:  # remove the folders this check created (deepest first)
            try:
                m.rmdir()
            except OSError:
                pass
    if free < MIN_FREE_BYTES:
        raise ValueError(f"{flag} {path}: only {free / 1024:.0f} KiB free there (need at least "
                         f"{MIN_FREE_BYTES >> 10} KiB for the results); free some space or write elsewhere")


def check_common(args) -> None:
    """The options of _common, checked before any work."""
    check_min("--episodes", args.episodes)
    check_min("--steps", args.steps)
    check_min("--threads", args.threads)
    check_seeds(args.seeds)
    _device(args.device)


def _common(p, episodes: int = 1000, seeds=(0, 1, 2)) -> None:
    p.add_argument("--episodes", type=int, default=episodes, help=f"episodes per seed, all in parallel (default {episodes})")
    p.add_argument("--seeds", type=int, nargs="+", default=list(seeds), help="seeds (default %(default)s)")
    p.add_argument("--steps", type=int, default=800, help="episode length T (default 800)")
    p.add_argument("--device", default="cpu", help="cpu, cuda or auto")
    p.add_argument("--threads", type=int, help="torch CPU threads (default: torch's choice)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--compile", action="store_true",
                   help="torch.compile the env step (the step training runs): ~30-150 s once, then the env's "
                        "part of each step ~6x faster at 1000 envs (Intel Xeon); pays on long evaluations (Table I, sweeps). Same "
                        "statistics, not the same episodes: float rounding differs and the chase amplifies "
                        "it (APF, 3-Central Tower, 400 tasks: 102 changed outcome, 50 one way, 52 the other)")
    _profile_args(p)


def _profile_args(p) -> None:
    from dualcl.env.profiles import PROFILE_NAMES
    p.add_argument("--profile", default=None, choices=PROFILE_NAMES,
                   help="world profile: release (the authors' code) or paper (the printed equations); default: "
                        "the one the trained policy was trained in, release for built-in policies")
    p.add_argument("--allow-profile-mismatch", action="store_true",
                   help="play a trained policy in another world profile than it was trained in")
    p.add_argument("--world", action="append", metavar="FIELD=VALUE", default=[],
                   help="set one field of the world profile (repeatable), e.g. --world evader_law=baseline "
                        "(fields: dualcl/env/profiles.py WorldConfig)")


#: the world a built-in policy plays in when --profile is not given: the authors' code's
DEFAULT_PROFILE = "release"


def resolve_profile(args) -> str:
    """Set ``args.profile`` when it is None: the world profile the command's trained policies
    (``--policy``, ``--methods``) were trained in, DEFAULT_PROFILE when none is trained; refuse
    trained policies of different worlds without --profile. Says once (stdout) which world plays
    and why."""
    from dualcl.policies.registry import trained_profile
    if args.profile is not None:
        why = "--profile"
    else:
        specs = [getattr(args, "policy", None)] + list(getattr(args, "methods", None) or [])
        found = {s: trained_profile(s) for s in specs if s}
        found = {s: p for s, p in found.items() if p}
        profiles = sorted(set(found.values()))
        if len(profiles) > 1:
            raise ValueError("the trained policies come from different world profiles ("
                             + ", ".join(f"{s}: {p}" for s, p in found.items())
                             + "); pick one with --profile (and --allow-profile-mismatch for the others)")
        if profiles:
            args.profile = profiles[0]
            names = ", ".join(found)
            why = f"the world {names} {'was' if len(found) == 1 else 'were'} trained in"
        else:
            args.profile = DEFAULT_PROFILE
            why = "the default for built-in policies; --profile paper plays the printed equations"
    if not getattr(args, "_profile_said", False):
        print(f"world profile: {args.profile} ({why})")
        args._profile_said = True
    return args.profile


def world_config(args):
    """WorldConfig of --profile (resolve_profile: by default the trained policy's own) and its --world
    FIELD=VALUE overrides (YAML values, checked)."""
    import dataclasses

    import yaml

    from dualcl.env.profiles import WorldConfig
    resolve_profile(args)
    names = {f.name for f in dataclasses.fields(WorldConfig)} - {"profile"}
    over = {}
    for item in getattr(args, "world", None) or []:
        key, sep, value = item.partition("=")
        if not sep or key not in names:
            raise ValueError(f"--world {item!r}: expected FIELD=VALUE with FIELD one of {', '.join(sorted(names))}")
        over[key] = yaml.safe_load(value)
    return WorldConfig(args.profile, **over)


def _weights_arg(p) -> None:
    p.add_argument("--weights", default="default",
                   help="heuristic weights file (default: the profile's tuned file, configs/heuristics.yaml "
                        "for release, configs/heuristics-paper.yaml for paper, when it exists; "
                        "'none' = the dataclass defaults)")


def _setup(args) -> tuple[torch.device, EnvConfig]:
    check_common(args)
    if args.threads:
        torch.set_num_threads(args.threads)
    return _device(args.device), EnvConfig(episode_length=args.steps, world=world_config(args))


def _weights_file(text: str):
    if text == "none":
        return None
    if text == "default":
        return "default"
    if not Path(text).exists():
        raise FileNotFoundError(f"--weights {text}: no such file")
    return text


def check_weights_apply(weights: str, specs, flag: str = "--policy") -> None:
    """Refuse --weights other than the default when no policy of ``specs`` is a heuristic (angelani,
    janosov, apf): only those read a weights file, so it would be ignored."""
    from dualcl.policies.heuristics import HEURISTIC_CLASSES
    if weights == "default" or any(str(s) in HEURISTIC_CLASSES for s in specs):
        return
    names = ", ".join(str(s) for s in specs)
    raise ValueError(f"--weights {weights}: applies to the heuristics ({', '.join(HEURISTIC_CLASSES)}) only; "
                     f"{flag} {names} {'is not one' if len(specs) == 1 else 'holds none'}, so it would be ignored")


def _parse_params(items) -> dict:
    out = {}
    for item in items or []:
        if "=" not in item:
            raise ValueError(f"--param {item!r}: expected NAME=VALUE")
        key, value = item.split("=", 1)
        try:
            out[key.strip()] = float(value)
        except ValueError:
            raise ValueError(f"--param {item!r}: {value!r} is not a number") from None
    return out


def _parse_grid(items) -> dict | None:
    if not items:
        return None
    grid = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"--grid {item!r}: expected NAME=V1,V2,...")
        key, values = item.split("=", 1)
        try:
            grid[key.strip()] = [float(v) for v in values.split(",") if v.strip()]
        except ValueError:
            raise ValueError(f"--grid {item!r}: values must be numbers") from None
    return grid


def _write_json(data: dict, path: str | Path) -> Path:
    """Atomically: a temporary file in the same folder, then os.replace (removed on failure)."""
    from dualcl.eval.experiments import atomic_write_text
    return atomic_write_text(path, json.dumps(data, indent=2, allow_nan=False, default=str))


def _fmt_minutes(s: float) -> str:
    return f"{s:.0f} s ({s / 60:.1f} min)"


# ---------------------------------------------------------------------- eval
def cmd_eval(args) -> int:
    from dualcl.env.scenarios import SCENARIO_NAMES
    from dualcl.eval.experiments import evaluate_spec

    device, config = _setup(args)
    check_task_values(args.catch_radius, args.evader_speed)
    check_weights_apply(args.weights, [args.policy])
    if args.all_scenarios and args.scenario:
        raise ValueError("give either --scenario or --all-scenarios, not both")
    scenarios = list(SCENARIO_NAMES) if args.all_scenarios else (args.scenario or [])
    scenarios = ["training" if s in TRAINING_ALIASES else s for s in scenarios]
    if not scenarios:
        raise ValueError("give --scenario NAME|FILE (one or more) or --all-scenarios; valid names: "
                         f"{', '.join(SCENARIO_NAMES)}, training")
    from dualcl.env.scenarios import check_plausible
    from dualcl.eval.experiments import make_sampler
    played = {}  # scenario -> (d_c, v_e) it actually plays (a scenario file's values win)
    for s in scenarios:  # fail on a bad name or an implausible speed before any episode is played
        sampler = make_sampler(s, args.catch_radius, args.evader_speed, device, config)
        check_plausible(args.catch_radius, args.evader_speed, sampler, dt=config.dt)
        played[s] = (float(sampler.catch_radius), float(sampler.evader_speed))
    if args.json:
        check_out_file(args.json, "--json")
    finished: dict = {}

    def keep(partial: dict) -> None:  # after each scenario: the record so far, on disk when --json is given
        finished.update(partial)
        if args.json:
            _write_json({**partial, "complete": False,
                         "missing": [s for s in scenarios if s not in partial["results"]]}, args.json)
    try:
        with signals_raise() as stop:
            record = evaluate_spec(args.policy, scenarios, args.catch_radius, args.evader_speed, args.episodes,
                                   args.seeds, device, config, _weights_file(args.weights),
                                   _parse_params(args.param), progress=not args.no_progress,
                                   allow_profile_mismatch=args.allow_profile_mismatch,
                                   deterministic=args.deterministic, on_scenario=keep,
                                   compile_env=args.compile)
    except Interrupted:
        import sys
        done = list(finished.get("results", {}))
        missing = [s for s in scenarios if s not in done]
        if done:
            _print_results(finished["results"], config.world)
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
    _print_results(record["results"], config.world)
    print(f"total {record['wall_s']:.1f} s on {record['device']} ({record['device_name']})")
    if args.json:
        print(f"wrote {_write_json(record, args.json)}")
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


def _print_results(results: dict, world=None) -> None:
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


# ---------------------------------------------------------------------- tune
def cmd_tune(args) -> int:
    from dualcl.eval.experiments import tune, tuning_markdown, write_tuned_weights

    from dualcl.policies.heuristics import default_weights_file
    device, config = _setup(args)
    if args.out is None:  # the very file `dualcl eval` reads by default (absolute, whatever the cwd)
        args.out = str(Path(default_weights_file(config.world.profile)).resolve())
    if args.record is None:  # the repository's runs/results, whatever the cwd (as --out): the weights file
        from dualcl.eval.experiments import REPO_ROOT  # records it repository-relative
        args.record = str(REPO_ROOT / DEFAULT_RESULTS)
    from dualcl.eval.experiments import DEFAULT_GRIDS, HEURISTIC_CLASSES
    grid = _parse_grid(args.grid)
    valid = HEURISTIC_CLASSES[args.policy].weight_names()
    for k, vals in (grid or DEFAULT_GRIDS[args.policy]).items():
        if k not in valid:
            raise ValueError(f"--grid {k}: {args.policy} has no weight {k!r}; its weights: {', '.join(valid)}")
        if not vals:
            raise ValueError(f"--grid {k}: no values")
    check_out_file(args.out, "--out")
    check_out_dir(args.record, "--record")
    from dualcl.env.scenarios import check_plausible
    from dualcl.eval.experiments import TARGET_CATCH_RADIUS, TARGET_EVADER_SPEED, TRAINING, make_sampler
    check_plausible(TARGET_CATCH_RADIUS, TARGET_EVADER_SPEED,
                    make_sampler(TRAINING, TARGET_CATCH_RADIUS, TARGET_EVADER_SPEED, device, config))
    result = tune(args.policy, grid, args.episodes, args.seeds, device, config,
                  progress=not args.no_progress, compile_env=args.compile)
    from dualcl.eval.experiments import _display_path
    command = _command("tune", args, f"--policy {args.policy}", *(f"--grid {g}" for g in (args.grid or [])),
                       f"--out {_display_path(args.out)}", f"--record {_display_path(args.record)}")
    result["command"] = command
    record_dir = Path(args.record)
    json_path = _write_json(result, record_dir / f"tuning-{args.policy}.json")
    best = result["best"]
    md = [f"# Tuning `{args.policy}` ({config.world.profile} world profile)", "",
          f"Grid search on the training distribution (0-3 obstacles, grid spawns), d_c = "
          f"{result['catch_radius']}, v_e = {result['evader_speed']}, {len(result['seeds'])} seed(s) "
          f"{result['seeds']} x {result['episodes']} episodes per point; every point plays the same "
          f"tasks. Objective: {result['objective']}. Weights not in the grid keep the dataclass "
          "defaults (below).", "",
          f"Command: `{command}`", "",
          f"Wall-clock: {_fmt_minutes(result['wall_s'])} on {MACHINE_NOTE} ({result['device_name']}, "
          f"torch {result['torch']}, {result['torch_threads']} threads), commit "
          f"{(result['git_commit'] or '?')[:10]}{' + local changes' if result['git_dirty'] else ''}.", "",
          "Grid: " + ", ".join(f"`{k}` in {v}" for k, v in result["grid"].items()), "",
          "Best: " + ", ".join(f"`{k}` = {v:g}" for k, v in best["params"].items())
          + f" -> capture rate {best['capture_rate']:.3f}, capture timestep {best['capture_timestep']:.1f}", "",
          "Defaults: " + ", ".join(f"`{k}` = {v}" for k, v in result["defaults"].items()), "",
          tuning_markdown(result)]
    md_path = record_dir / f"tuning-{args.policy}.md"
    from dualcl.eval.experiments import atomic_write_text
    atomic_write_text(md_path, "\n".join(md))
    out = write_tuned_weights(result, args.out, record=json_path)
    from dualcl.eval.experiments import record_reference
    if record_reference(json_path, out) is None:
        import sys
        print(f"note: the record {json_path} lies outside the repository and {out.parent}, so {out.name} does "
              "not name it (it never holds this machine's absolute paths)", file=sys.stderr)
    print(f"best {args.policy}: " + ", ".join(f"{k}={v:g}" for k, v in best["params"].items())
          + f" (capture rate {best['capture_rate']:.3f}, timestep {best['capture_timestep']:.1f}); "
          f"{len(result['points'])} points in {result['wall_s']:.0f} s")
    print(f"wrote {_display_path(out)} (read by `dualcl eval` by default)" if out.resolve() == Path(
        default_weights_file(config.world.profile)).resolve() else f"wrote {out}", end="")
    print(f", {json_path}, {md_path}")
    return 0


# ---------------------------------------------------------------------- experiment
def _command(sub: str, args, *parts) -> str:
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


def _check_experiment(args, device, config, weights) -> None:
    """Everything `dualcl experiment` is given, before the first episode."""
    from dualcl.eval.experiments import TABLE_SCENARIOS, load_policy_spec, make_sampler
    if args.catch_radius is not None or args.evader_speed is not None:
        raise ValueError("--catch-radius / --evader-speed apply to `experiment robustness` only")
    if args.what == "obstacles":
        if args.values or args.scenarios:
            raise ValueError("--values / --scenarios do not apply to `experiment obstacles` (it plays the "
                             "training distribution's layouts with 0, 1, 2 and 3 obstacles)")
    elif args.what == "table":
        if args.values:
            raise ValueError("--values applies to `experiment sweep-radius` / `sweep-speed` only")
        from dualcl.env.scenarios import check_plausible
        for s in args.scenarios or TABLE_SCENARIOS:
            check_plausible(None, None, make_sampler(s, device=device, config=config))
    else:
        if args.scenarios:
            raise ValueError("--scenarios applies to `experiment table` only")
        for v in args.values or []:
            if args.what == "sweep-radius":
                check_task_values(catch_radius=v, radius_flag="--values")
            else:
                check_task_values(evader_speed=v, speed_flag="--values")
                from dualcl.env.scenarios import check_plausible
                check_plausible(0.2, v, make_sampler("empty", 0.2, v, device=device, config=config),
                                flag="--values")
    for m in args.methods:
        try:
            load_policy_spec(m, device, weights, None, config, args.allow_profile_mismatch)
        except FileNotFoundError as e:
            raise ValueError(f"--methods {m}: {e}") from None
        except ValueError as e:
            raise ValueError(f"--methods {m}: {e}") from None
    check_out_dir(args.out, "--out")


def cmd_experiment(args) -> int:
    if args.what == "robustness":  # one policy against one sim-to-real perturbation at a time
        if args.fresh:
            raise ValueError("--fresh applies to table, obstacles and the sweeps (their cells are kept); "
                             "`experiment robustness` plays every cell each time")
        from dualcl.eval.robustness import cmd_robustness
        return cmd_robustness(args)
    from dualcl.eval.experiments import run_sweep, run_table, sweep_markdown, table_markdown
    from dualcl.eval.plots import plot_sweep

    device, config = _setup(args)
    weights = _weights_file(args.weights)
    if getattr(args, "runs_from", None):  # a `dualcl sweep` folder: its trained runs become rows too
        from dualcl.train.sweep import run_folders
        runs, missing = run_folders(args.runs_from)
        if missing:
            import sys
            print(f"note: --runs-from {args.runs_from}: no checkpoint yet in {', '.join(missing)}", file=sys.stderr)
        if not runs:
            raise ValueError(f"--runs-from {args.runs_from}: no run of the sweep has a checkpoint yet")
        args.methods = [m for m in args.methods if m not in runs] + runs
    check_weights_apply(args.weights, args.methods, "--methods")
    _check_experiment(args, device, config, weights)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    name = args.what
    from dualcl.eval.cells import CellStore  # finished cells on disk at once; a rerun plays only the rest
    from dualcl.eval.evaluate import run_metadata
    cells = CellStore(out / f"{name}.cells.json", fresh=args.fresh, machine=run_metadata(device)["device_name"])
    parts = [name, "--methods " + " ".join(args.methods)]
    if args.what == "obstacles":  # Fig. 5: capture rate by obstacle count at the target, learning curves
        from dualcl.eval.experiments import OBSTACLE_SCENARIOS, obstacles_markdown
        from dualcl.eval.plots import plot_learning_curves, plot_obstacles
        if args.out != DEFAULT_RESULTS:
            parts.append(f"--out {args.out}")
        command = _command("experiment", args, *parts)
        result = run_table(args.methods, OBSTACLE_SCENARIOS, args.episodes, args.seeds, device, config, weights,
                           progress=not args.no_progress, allow_profile_mismatch=args.allow_profile_mismatch,
                           compile_env=args.compile, cells=cells)
        from dualcl.eval.experiments import PAPER_FIG5
        result["experiment"], result["paper"] = "obstacles", {m: list(v) for m, v in PAPER_FIG5.items()}
        png = plot_obstacles(result, out / f"{name}.png")
        body = obstacles_markdown(result) + f"\n![{name}]({png.name})\n"
        from dualcl.policies.registry import shipped_path  # names (dualcl, mappo-target, ...) -> their folders
        folders = {Path(m).name: shipped_path(m) for m in args.methods if Path(shipped_path(m)).is_dir()}
        curves = plot_learning_curves(folders,
                                      out / f"{name}-curves.png")
        if curves is not None:
            body += (f"\nLearning curves (capture rate at each run's target task, its periodic "
                     f"evaluations, RUN/eval.csv):\n\n![curves]({curves.name})\n")
        title = "Fig. 5: capture rate by obstacle count, training distribution, d_c = 0.12, v_e = 2.4"
    elif args.what == "table":
        if args.scenarios:
            parts.append("--scenarios " + " ".join(args.scenarios))
        if args.out != DEFAULT_RESULTS:
            parts.append(f"--out {args.out}")
        command = _command("experiment", args, *parts)
        from dualcl.eval.experiments import TABLE_SCENARIOS
        result = run_table(args.methods, args.scenarios or TABLE_SCENARIOS, args.episodes, args.seeds, device,
                           config, weights, progress=not args.no_progress,
                           allow_profile_mismatch=args.allow_profile_mismatch, compile_env=args.compile,
                           cells=cells)
        body = table_markdown(result)
        trained = any(r.get("kind") == "checkpoint" for r in result["policies"].values())
        title = f"Table I{'' if trained else ' (heuristic rows)'}: d_c = 0.12, v_e = 2.4"
        png = None
    else:
        kind = "radius" if args.what == "sweep-radius" else "speed"
        if args.values:
            parts.append("--values " + " ".join(f"{v:g}" for v in args.values))
        if args.out != DEFAULT_RESULTS:
            parts.append(f"--out {args.out}")
        command = _command("experiment", args, *parts)
        result = run_sweep(kind, args.methods, args.values, args.episodes, args.seeds, "empty", device, config,
                           weights, progress=not args.no_progress,
                           allow_profile_mismatch=args.allow_profile_mismatch, compile_env=args.compile,
                           cells=cells)
        png = plot_sweep(result, out / f"{name}.png")
        body = sweep_markdown(result) + f"\n![{name}]({png.name})\n"
        fixed = ", ".join(f"{k} = {v:g}" for k, v in result["fixed"].items())
        title = f"Fig. 4 sweep in Empty: {'catch radius' if kind == 'radius' else 'evader speed'} ({fixed})"
    result["command"] = command
    result["cells"] = {"file": cells.path.name, "reused": sorted(cells.reused.values()),
                       "reused_wall_s": cells.reused_wall_s(), "reused_played_on": cells.reused_machines()}
    json_path = _write_json(result, out / f"{name}.json")
    from dualcl.policies.heuristics import default_weights_file
    weights_note = (f"tuned weights of configs/{default_weights_file(config.world.profile).name}"
                    if weights == "default" else
                    "dataclass default weights" if weights is None else f"weights of {weights}")
    md = [f"# {title}", "", f"World profile: **{config.world.describe()}** (dualcl/env/profiles.py).", "",
          f"Command: `{command}`", "",
          f"Wall-clock: {_fmt_minutes(result['wall_s'])} on {MACHINE_NOTE} ({result['device_name']}, "
          f"torch {result['torch']}, {result['torch_threads']} threads); "
          f"{len(args.seeds)} seeds x {args.episodes} episodes x {args.steps} steps per cell, "
          f"mean (std) over seeds; {weights_note}; commit {(result['git_commit'] or '?')[:10]}"
          f"{' + local changes' if result['git_dirty'] else ''}; {time.strftime('%Y-%m-%d')}.", "",
          *([f"{len(cells.reused)} cells were played by an earlier run and reused from "
             f"[{cells.path.name}]({cells.path.name}) (same policy file, task, seeds, world and episode code; "
             f"dualcl/eval/cells.py), {_fmt_minutes(cells.reused_wall_s())} of play then on "
             f"{', '.join(cells.reused_machines())}, not in the wall-clock above.", ""] if cells.reused else []),
          body, f"Data: [{json_path.name}]({json_path.name})", ""]
    md_path = out / f"{name}.md"
    from dualcl.eval.experiments import atomic_write_text
    atomic_write_text(md_path, "\n".join(md))
    print(body)
    print(f"{name}: {_fmt_minutes(result['wall_s'])}; wrote {md_path}, {json_path}" + (f", {png}" if png else ""))
    return 0


# ---------------------------------------------------------------------- registration
def register(sub) -> None:
    from dualcl.eval.experiments import DEFAULT_GRIDS, HEURISTIC_METHODS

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
    _common(e)
    _weights_arg(e)
    e.add_argument("--param", action="append", metavar="NAME=VALUE",
                   help="override one weight of a built-in policy (repeatable), e.g. --param c_inter=0.3")
    e.add_argument("--deterministic", action="store_true",
                   help="trained policies: play the mean action instead of sampling (the default, as trained)")
    e.add_argument("--json", help="write the full record (results, parameters, version, commit, device, time) here")
    e.set_defaults(fn=cmd_eval)

    t = sub.add_parser("tune", help="grid-search a heuristic's weights on the training distribution",
                       description="Grid-search on the training distribution at d_c = 0.12, v_e = 2.4; the best "
                                   "weights go to --out (read by `dualcl eval` by default), the grid and every "
                                   "score to --record. Default grids: " + "; ".join(
                                       f"{n}: " + ", ".join(f"{k}={v}" for k, v in g.items())
                                       for n, g in DEFAULT_GRIDS.items()))
    t.add_argument("--policy", required=True, choices=list(HEURISTIC_METHODS))
    t.add_argument("--grid", action="append", metavar="NAME=V1,V2,...", help="replace the default grid (repeatable)")
    t.add_argument("--out", help="weights file to update (default: the profile's, configs/heuristics.yaml "
                                 "for release, configs/heuristics-paper.yaml for paper)")
    t.add_argument("--record", help=f"folder for tuning-<policy>.json/.md (default: the repository's "
                   f"{DEFAULT_RESULTS}, whatever the current folder; the weights file names the record by its "
                   "path relative to the repository, or to the weights file's folder, else not at all)")
    _common(t, episodes=500, seeds=(100,))
    t.set_defaults(fn=cmd_tune)

    x = sub.add_parser("experiment", help="Table I rows, a Fig. 4 sweep, Fig. 5 by obstacle count, robustness; "
                                          "results, plots and the command "
                                          "go to --out")
    x.add_argument("what", choices=["table", "sweep-radius", "sweep-speed", "robustness", "obstacles"])
    x.add_argument("--methods", nargs="+", default=list(HEURISTIC_METHODS),
                   help="policy specs, one row / line each (default: %(default)s)")
    x.add_argument("--scenarios", nargs="+", help="table only: scenarios (default: the six test scenarios)")
    x.add_argument("--runs-from", metavar="SWEEP_DIR", help="add the trained runs of a `dualcl sweep` folder "
                   "(those with a checkpoint, from its sweep.json) to --methods")
    x.add_argument("--values", type=float, nargs="+", help="sweeps only: the swept values (default: the paper's points, "
                                                           "d_c 0.5 0.4 0.3 0.2 0.12 at v_e 2.4; v_e 1.2 1.6 2.0 2.4 at d_c 0.2)")
    x.add_argument("--catch-radius", type=float, help="robustness only: d_c [m] (default: the first method's "
                                                      "training task; --scenarios NAME likewise)")
    x.add_argument("--evader-speed", type=float, help="robustness only: v_e [m/s] (default: likewise)")
    x.add_argument("--out", default=DEFAULT_RESULTS, help="output folder (default %(default)s)")
    x.add_argument("--fresh", action="store_true", help="play every cell again, ignoring OUT/<what>.cells.json "
                   "(by default a cell finished earlier with the same policy file, task, seeds, world and "
                   "episode code is reused, so an interrupted experiment goes on where it stopped)")
    _common(x)
    _weights_arg(x)
    x.set_defaults(fn=cmd_experiment)

