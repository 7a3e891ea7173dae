"""Compiled env step of the paper world, the release world, and the release world without downwash /
drone contact / both, stepped in turn in one process (chunks of 20 steps, 10 rounds), median step
time and the speed ratio to the paper world. Usage: python benchmarks/bench_world_variants.py 4096
(issue #8's speed goal: the release world within 10 % of the paper world)."""
import statistics, sys, time, torch
from dualcl.bench.sim import warm_up
from dualcl.env.pursuit import EnvConfig, PursuitEvasionEnv
from dualcl.env.profiles import WorldConfig
from dualcl.env.scenarios import TrainingTaskSampler
n = int(sys.argv[1]); g = torch.Generator().manual_seed(0); s = TrainingTaskSampler()
variants = {"paper": WorldConfig("paper"), "release": WorldConfig("release"),
            "rel-no-downwash": WorldConfig("release", downwash=0.0),
            "rel-no-contact": WorldConfig("release", drone_contact=False),
            "rel-neither": WorldConfig("release", downwash=0.0, drone_contact=False)}
envs = {}
for k, w in variants.items():
    e = PursuitEvasionEnv(n, EnvConfig(world=w)).compile(); warm_up([e], s, g); envs[k] = [e, 0]
times = {k: [] for k in envs}
for rep in range(10):
    for k, v in envs.items():
        e = v[0]
        for _ in range(20):
            if v[1] >= 700:
                e.reset(s.sample(n, g)); v[1] = 0
            a = torch.rand(n, 4, 4, generator=g) * 2 - 1
            t0 = time.perf_counter(); e.step(a); times[k].append(time.perf_counter() - t0); v[1] += 1
med = {k: statistics.median(v) for k, v in times.items()}
for k, v in med.items():
    print(f"{k:16s} {1e3*v:.3f} ms  x paper speed {med['paper']/v:.3f}")
