"""`dualcl export RUN --out DIR`: the trained actor as ONNX + safetensors + policy.json (see dualcl.deploy.export)."""
from __future__ import annotations

import json

EXAMPLES = """examples:
  dualcl export runs/empty-easy --out deploy/empty-easy
  dualcl export runs/empty-easy --out deploy/empty-easy --force --bench   # overwrite, print latency
"""


def cmd_export(args) -> int:
    from dualcl.deploy import export as ex
    if args.bench_runs < 1:
        raise ValueError(f"--bench-runs must be >= 1, got {args.bench_runs}")
    try:
        import onnx  # noqa: F401
        import onnxruntime  # noqa: F401
        import safetensors  # noqa: F401
    except ImportError as e:
        raise ValueError(f"dualcl export needs the deploy extra (pip install -e '.[deploy]'): {e}") from None
    md = ex.export_run(args.run, args.out, force=args.force)
    from pathlib import Path
    out = Path(args.out)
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
    e.add_argument("run", metavar="RUN", help="training run folder (holds checkpoint.pt)")
    e.add_argument("--out", required=True, metavar="DIR", help="output folder for policy.onnx, actor.safetensors, "
                                                               "policy.json")
    e.add_argument("--force", action="store_true", help="overwrite export files already in --out")
    e.add_argument("--bench", action="store_true", help="also print single-step latency for 4 drones "
                                                        "(onnxruntime vs PyTorch, CPU)")
    e.add_argument("--bench-runs", type=int, default=1000, help="timed steps for --bench")
    e.set_defaults(fn=cmd_export)
