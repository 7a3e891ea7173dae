"""Simulator speed benchmark; same as `dualcl bench sim ...` (see dualcl/bench/sim.py).

    python benchmarks/bench_sim.py --envs 256 1024 4096 --compile --json bench.json
"""
import sys

from dualcl.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "sim", *sys.argv[1:]]))
