"""The command line's argument checks and shared options: every value a subcommand is given is
checked here before any work starts (one line naming the option; `dualcl` exits 2)."""
from __future__ import annotations

import math
from pathlib import Path

import torch

from dualcl.env.pursuit import EnvConfig
from dualcl.env.scenarios import TRAINING, TRAINING_ALIASES
from dualcl.machine import pick_device

SEED_MAX = 2 ** 63 - 1

#: An output folder with less free space than this is refused before the work starts (results are
#: JSON, PNG, GIF: well under this for a table; a long GIF can exceed it, and then the write fails
#: with one line and the previous files are kept, see dualcl.files.atomic_write_text / render_episode).
MIN_FREE_BYTES = 1 << 20

#: the world a built-in policy plays in when --profile is not given: the authors' code's
DEFAULT_PROFILE = "release"


def scenario_name(text: str) -> str:
    """The name a record keeps for a scenario argument: any alias of the training distribution
    (dualcl.env.scenarios.TRAINING_ALIASES, the ones sampler_for reads) as its one name, anything
    else (a test scenario, a file, ``training:K``) as given; sampler_for refuses an unknown one."""
    return TRAINING if text in TRAINING_ALIASES else text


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
    check_writable_dir(p.parent, flag, path)


def check_out_dir(path, flag: str) -> None:
    """Refuse an output folder that exists as a file or cannot be created / written."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValueError(f"{flag} {path}: is an existing file, expected a folder")
    check_writable_dir(p, flag, path)


def check_writable_dir(folder: Path, flag: str, path) -> None:
    """Refuse ``folder`` (named ``flag path``) when it cannot be created or written, or has less
    than MIN_FREE_BYTES free; the folders this check creates are removed again."""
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
    """The options of common_args, checked before any work."""
    check_min("--episodes", args.episodes)
    check_min("--steps", args.steps)
    check_min("--threads", args.threads)
    check_seeds(args.seeds)
    pick_device(args.device)


def common_args(p, episodes: int = 1000, seeds=(0, 1, 2)) -> None:
    """The options of every evaluating subcommand: episodes, seeds, steps, device, threads, the world."""
    p.add_argument("--episodes", type=int, default=episodes, help=f"episodes per seed, all in parallel (default {episodes})")
    p.add_argument("--seeds", type=int, nargs="+", default=list(seeds), help="seeds (default %(default)s)")
    p.add_argument("--steps", type=int, default=800, help="episode length T (default 800)")
    p.add_argument("--device", default="cpu", help="cpu, cuda or auto")
    p.add_argument("--threads", type=int, help="torch CPU threads (default: torch's choice)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--compile", action="store_true",
                   help="torch.compile the env step (the step training runs): a compile once per process, then "
                        "the env's part of each step several times faster at 1000 envs; pays on long evaluations "
                        "(Table I, sweeps). Same statistics, not the same episodes: float rounding differs and the "
                        "chase amplifies it (figures: docs/commands.md, --compile)")
    profile_args(p)


def profile_args(p) -> None:
    """--profile, --allow-profile-mismatch and --world FIELD=VALUE (read by world_config)."""
    from dualcl.env.profiles import PROFILE_NAMES
    p.add_argument("--profile", default=None, choices=PROFILE_NAMES,
                   help="world profile: release (the authors' code) or paper (the printed equations); default: "
                        "the one the trained policy was trained in, release for built-in policies")
    p.add_argument("--allow-profile-mismatch", action="store_true",
                   help="play a trained policy in another world profile than it was trained in")
    p.add_argument("--world", action="append", metavar="FIELD=VALUE", default=[],
                   help="set one field of the world profile (repeatable), e.g. --world evader_law=baseline "
                        "(fields: dualcl/env/profiles.py WorldConfig)")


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
    args._game_fields = trained_game_fields(args)
    if not getattr(args, "_profile_said", False):
        print(profile_line(args.profile, why, args._game_fields))
        args._profile_said = True
    return args.profile


def profile_line(profile: str, why: str, game_fields: dict) -> str:
    """The line a command says once about the world it plays (eval, tune, experiment, fly): the
    profile, why that one, and the game fields it plays as the policy was trained."""
    return f"world profile: {profile} ({why})" + "".join(f", {k} {v} (as trained)" for k, v in game_fields.items())


def trained_game_fields(args) -> dict:
    """The game fields (dualcl.env.profiles.GAME_FIELDS) the command's trained policies were trained
    with away from their profile's value: they play with them unless --world sets the field; trained
    policies that disagree on one are refused without that --world."""
    from dualcl.policies.registry import trained_game_fields as of_spec
    specs = [getattr(args, "policy", None)] + list(getattr(args, "methods", None) or [])
    given = {item.partition("=")[0] for item in getattr(args, "world", None) or []}
    fields: dict = {}
    for spec in filter(None, specs):
        for key, value in of_spec(spec).items():
            if key in given:
                continue
            if fields.setdefault(key, value) != value:
                raise ValueError(f"the trained policies were trained with different world.{key} "
                                 f"({fields[key]!r} and {value!r}); pick one with --world {key}=VALUE")
    return fields


def world_config(args):
    """WorldConfig of --profile (resolve_profile: by default the trained policy's own) and its --world
    FIELD=VALUE overrides (YAML values, checked)."""
    import dataclasses

    import yaml

    from dualcl.env.profiles import WorldConfig
    resolve_profile(args)
    names = {f.name for f in dataclasses.fields(WorldConfig)} - {"profile"}
    over = dict(getattr(args, "_game_fields", {}))  # as the policy was trained; --world below wins
    for item in getattr(args, "world", None) or []:
        key, sep, value = item.partition("=")
        if not sep or key not in names:
            raise ValueError(f"--world {item!r}: expected FIELD=VALUE with FIELD one of {', '.join(sorted(names))}")
        over[key] = yaml.safe_load(value)
    return WorldConfig(args.profile, **over)


def setup(args) -> tuple[torch.device, EnvConfig]:
    """The device and EnvConfig of common_args' options, checked; sets the torch threads."""
    check_common(args)
    if args.threads:
        torch.set_num_threads(args.threads)
    return pick_device(args.device), EnvConfig(episode_length=args.steps, world=world_config(args))


def weights_arg(p) -> None:
    p.add_argument("--weights", default="default",
                   help="heuristic weights file (default: the profile's tuned file, "
                        "dualcl/policies/data/heuristics.yaml for release, heuristics-paper.yaml there for paper, "
                        "when it exists; "
                        "'none' = the dataclass defaults)")


def weights_file(text: str):
    """--weights: None for 'none', 'default', else an existing file's path."""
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


def parse_params(items) -> dict:
    """--param NAME=VALUE (repeatable) -> {name: float}."""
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


def parse_grid(items) -> dict | None:
    """--grid NAME=V1,V2,... (repeatable) -> {name: [floats]}; None when none is given."""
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


def check_video(video: str) -> None:
    """--video mp4 needs ffmpeg: refused before the episode is played when there is none."""
    if video == "mp4":
        from dualcl.eval import render as render_mod
        try:
            render_mod.find_ffmpeg()
        except RuntimeError as e:
            raise ValueError(f"--video mp4: {e}") from None


def policy_label(spec: str) -> str:
    """A file-name-safe label: the name of a run folder, the stem of a checkpoint, or the built-in name."""
    p = Path(spec)
    return p.name if p.is_dir() else p.stem
