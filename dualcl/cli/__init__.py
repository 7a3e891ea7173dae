"""`dualcl`: one command with a subcommand per job. Run `dualcl SUBCOMMAND --help`."""
from __future__ import annotations

import argparse
import importlib
import sys

from dualcl.env.scenarios import TRAINING_ALIASES

#: (module, function) registering each group of subcommands with ``function(subparsers)``, in the
#: order `dualcl --help` lists them. Every subcommand's parser and ``cmd_*`` live in dualcl.cli.
SUBCOMMANDS: list[tuple[str, str]] = [
    ("dualcl.cli.eval", "register"),  # eval
    ("dualcl.cli.experiment", "register"),  # tune, experiment
    ("dualcl.cli.train", "register_train"),  # train
    ("dualcl.cli.deploy", "register"),  # export, fly
    ("dualcl.cli.play", "register_replay"),  # replay
    ("dualcl.cli.play", "register_behaviour"),  # behaviour
    ("dualcl.cli.train", "register_sweep"),  # sweep
    ("dualcl.cli.train", "register_keep"),  # keep
    ("dualcl.cli.train", "register_distill"),  # distill
    ("dualcl.cli.play", "register_render"),  # render
    ("dualcl.cli.bench", "register"),  # bench
]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="dualcl", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    for module, function in SUBCOMMANDS:
        getattr(importlib.import_module(module), function)(sub)
    train = sub.choices.get("train")
    for action in (train._actions if train is not None else []):
        if "--task" in action.option_strings:  # one name for the training distribution everywhere
            action.help = ("'train' or its alias 'training' (as in `dualcl eval --scenario`: the training "
                           "distribution), or a test scenario name / YAML file")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "train" and getattr(args, "task", None) in TRAINING_ALIASES:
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

