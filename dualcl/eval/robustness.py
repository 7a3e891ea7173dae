"""``dualcl experiment robustness``: a policy's capture rate against one sim-to-real perturbation
at a time (dualcl/env/profiles.py: the body's mass, the rotors' thrust coefficient and time
constant, action latency, pose noise, the control period).

Every row plays the same tasks (same seeds, same sampler) in the world of the command line
(``--profile``, ``--world``) with one perturbation on top; the 50 Hz row keeps the episode's
duration in seconds (T x dt fixed: 800 x 0.016 s = 640 x 0.02 s = 12.8 s), and capture times are
given in seconds so that rows at different dt compare.
"""
from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import torch

from dualcl.env.pursuit import EnvConfig
from dualcl.eval.evaluate import evaluate, run_metadata
from dualcl.eval.experiments import (_display_path, _jsonable, env_config_dict, load_policy_spec,
                                     make_sampler, TRAINING)

#: (label, WorldConfig fields set on top of the command line's world), one perturbation per row.
PERTURBATIONS: list[tuple[str, dict]] = [
    ("nominal", {}),
    ("mass -20 %", {"mass_scale": 0.8}), ("mass -10 %", {"mass_scale": 0.9}),
    ("mass +10 %", {"mass_scale": 1.1}), ("mass +20 %", {"mass_scale": 1.2}),
    ("thrust coefficient -10 %", {"thrust_scale": 0.9}), ("thrust coefficient +10 %", {"thrust_scale": 1.1}),
    ("rotor time constant x0.5", {"rotor_tau_scale": 0.5}), ("rotor time constant x2", {"rotor_tau_scale": 2.0}),
    ("action latency 1 step", {"action_latency": 1}), ("action latency 2 steps", {"action_latency": 2}),
    ("action latency 3 steps", {"action_latency": 3}),
    ("pose noise 1 cm", {"pos_noise": 0.01}), ("pose noise 2 cm", {"pos_noise": 0.02}),
    ("pose noise 5 cm", {"pos_noise": 0.05}),
    ("50 Hz control (dt 0.02 s)", {"dt": 0.02}),
]


def perturbed_config(config: EnvConfig, overrides: dict) -> EnvConfig:
    """``config`` with the world fields ``overrides`` set; a new dt keeps the episode's duration
    in seconds (T rounded to whole steps)."""
    world = dataclasses.replace(config.world, **overrides)
    steps = max(1, round(config.episode_length * config.dt / world.dt))
    return dataclasses.replace(config, world=world, dt=world.dt, episode_length=steps)


def training_task(policy) -> tuple[str, float, float] | None:
    """(scenario, d_c, v_e) a trained policy was trained on (its checkpoint's config), or None."""
    task = ((getattr(policy, "meta", None) or {}).get("config") or {}).get("task")
    if not task:
        return None
    scenario = task.get("scenario", "train")
    return (TRAINING if scenario in ("train", "training") else scenario, float(task["catch_radius"]),
            float(task["evader_speed"]))


def run_robustness(methods, scenario: str | None = None, catch_radius: float | None = None,
                   evader_speed: float | None = None, episodes: int = 200, seeds=(0, 1, 2),
                   device: torch.device | str = "cpu", config: EnvConfig | None = None,
                   perturbations=None, progress: bool = True, allow_profile_mismatch: bool = False) -> dict:
    """Every method against every perturbation; the task defaults to the first method's
    training task (scenario, d_c, v_e from its checkpoint)."""
    config = config or EnvConfig()
    perturbations = PERTURBATIONS if perturbations is None else perturbations
    start = time.perf_counter()
    policies = {m: load_policy_spec(m, device, "default", None, config, allow_profile_mismatch) for m in methods}
    trained = training_task(policies[methods[0]][0])
    if None in (scenario, catch_radius, evader_speed):
        if trained is None:
            raise ValueError(f"{methods[0]!r} records no training task: give --scenarios NAME, "
                             "--catch-radius and --evader-speed")
        scenario = trained[0] if scenario is None else scenario
        catch_radius = trained[1] if catch_radius is None else catch_radius
        evader_speed = trained[2] if evader_speed is None else evader_speed
    sampler = make_sampler(scenario, catch_radius, evader_speed, device, config)
    from dualcl.env.scenarios import check_plausible
    for _, overrides in perturbations:  # before the first episode, at each perturbation's dt
        check_plausible(catch_radius, evader_speed, sampler, dt=perturbed_config(config, overrides).dt)
    rows = []
    for label, overrides in perturbations:
        cfg = perturbed_config(config, overrides)
        row = {"label": label, "world": _jsonable(overrides), "dt": cfg.dt, "episode_length": cfg.episode_length,
               "env_config": env_config_dict(cfg), "results": {}}
        for m, (policy, _) in policies.items():
            t0 = time.perf_counter()
            r = evaluate(policy, sampler, episodes, tuple(seeds), device, cfg, progress, label=f"{label} / {m}")
            times = [s["capture_timestep"] * cfg.dt for s in r["per_seed"]]
            mean = sum(times) / len(times)
            std = (sum((t - mean) ** 2 for t in times) / len(times)) ** 0.5
            r["capture_time_s"] = {"mean": mean, "std": std, "text": f"{mean:.2f} ({std:.2f})"}
            r["wall_s"] = time.perf_counter() - t0
            row["results"][m] = r
        rows.append(row)
    return {"experiment": "robustness", "methods": list(methods),
            "policies": {m: info for m, (_, info) in policies.items()},
            "task": {"scenario": str(scenario), "catch_radius": float(sampler.catch_radius),
                     "evader_speed": float(sampler.evader_speed), "trained_on": trained},
            "params": {"episodes": episodes, "seeds": list(seeds), "episode_length": config.episode_length,
                       "dt": config.dt, "duration_s": config.episode_length * config.dt,
                       "profile": config.world.profile, "env_config": env_config_dict(config)},
            "rows": rows, "wall_s": time.perf_counter() - start, **run_metadata(device)}


def robustness_markdown(result: dict) -> str:
    """The table: one row per perturbation, capture rate (its change from nominal) and capture
    time per method."""
    methods = result["methods"]
    head = "| perturbation | world fields | " + " | ".join(
        f"capture rate ↑ ({_short(m)}) | Δ vs nominal | capture time [s] ↓ | collision rate" for m in methods) + " |"
    lines = [head, "|" + " --- |" * (2 + 4 * len(methods))]
    nominal = {m: result["rows"][0]["results"][m]["summary"]["capture_rate"]["mean"] for m in methods}
    for row in result["rows"]:
        fields = ", ".join(f"`{k}={v}`" for k, v in row["world"].items()) or "—"
        if "dt" in row["world"]:
            fields += f", T = {row['episode_length']}"
        cells = []
        for m in methods:
            r = row["results"][m]
            cr = r["summary"]["capture_rate"]
            delta = "—" if row is result["rows"][0] else f"{cr['mean'] - nominal[m]:+.3f}"
            cells += [cr["text"], delta, r["capture_time_s"]["text"], r["summary"]["collision_rate"]["text"]]
        lines.append(f"| {row['label']} | {fields} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _short(spec: str) -> str:
    return Path(spec).name or spec


def cmd_robustness(args) -> int:
    """`dualcl experiment robustness --methods RUN [...]` (registered in dualcl.eval.commands)."""
    from dualcl.eval.commands import (DEFAULT_RESULTS, _command, _fmt_minutes, _setup, _write_json,
                                      check_out_dir, check_task_values)
    from dualcl.eval.experiments import atomic_write_text

    device, config = _setup(args)
    if args.values:
        raise ValueError("--values applies to `experiment sweep-radius` / `sweep-speed` only")
    if getattr(args, "weights", "default") != "default":
        raise ValueError(f"--weights {args.weights}: does not apply to `experiment robustness` (a heuristic there "
                         "plays the profile's tuned weights file, the default)")
    if args.scenarios and len(args.scenarios) != 1:
        raise ValueError(f"--scenarios: robustness plays one scenario, got {len(args.scenarios)}")
    check_task_values(args.catch_radius, args.evader_speed)
    check_out_dir(args.out, "--out")
    if getattr(args, "compile", False):
        raise ValueError("--compile: not for robustness (every perturbation changes the world the step is "
                         "compiled for, so each would compile anew); run it without --compile")
    scenario = args.scenarios[0] if args.scenarios else None
    result = run_robustness(args.methods, scenario, args.catch_radius, args.evader_speed, args.episodes,
                            args.seeds, device, config, progress=not args.no_progress,
                            allow_profile_mismatch=args.allow_profile_mismatch)
    parts = ["robustness", "--methods " + " ".join(args.methods)]
    if scenario:
        parts.append(f"--scenarios {scenario}")
    if args.catch_radius is not None:
        parts.append(f"--catch-radius {args.catch_radius:g}")
    if args.evader_speed is not None:
        parts.append(f"--evader-speed {args.evader_speed:g}")
    if args.out != DEFAULT_RESULTS:
        parts.append(f"--out {args.out}")
    command = _command("experiment", args, *parts)
    result["command"] = command
    out = Path(args.out)
    json_path = _write_json(result, out / "robustness.json")
    task, p = result["task"], result["params"]
    policies = "; ".join(f"`{_display_path(m) if Path(m).exists() else m}` ({i['kind']}, actions "
                         f"{i.get('actions', 'as built')})" for m, i in result["policies"].items())
    md = ["# Sim-to-real robustness: capture rate against one perturbation at a time", "",
          f"Policies: {policies}. Task: scenario `{task['scenario']}`, d_c = {task['catch_radius']:g} m, "
          f"v_e = {task['evader_speed']:g} m/s"
          + (" (the policy's training task)" if task["trained_on"] and tuple(task["trained_on"]) ==
             (task["scenario"], task["catch_radius"], task["evader_speed"]) else "")
          + f"; world profile **{config.world.describe()}** with each row's fields on top "
          "(dualcl/env/profiles.py).", "",
          f"Command: `{command}`", "",
          f"{len(p['seeds'])} seeds x {p['episodes']} episodes per cell, mean (std) over seeds; episodes of "
          f"{p['duration_s']:g} s ({p['episode_length']} steps of {p['dt']:g} s; the 50 Hz row keeps the "
          "duration: T x dt fixed). Capture time: first capture in seconds, the full episode for a "
          "failed one. Body perturbations are fixed values here (lo = hi: every drone gets the same "
          "scale); latency k: the action acts k steps later, the first k steps hold the hover command; "
          "pose noise: Gaussian, fresh every step, on the observed positions (not the velocities).", "",
          f"Wall-clock: {_fmt_minutes(result['wall_s'])} under load (a training run shares the cores) on "
          f"{result['device_name']} ({result['cpu_count']} CPUs, torch {result['torch']}, "
          f"{result['torch_threads']} threads), commit {(result['git_commit'] or '?')[:10]}"
          f"{' + local changes' if result['git_dirty'] else ''}; {time.strftime('%Y-%m-%d')}.", "",
          robustness_markdown(result), f"Data: [{json_path.name}]({json_path.name})", ""]
    md_path = out / "robustness.md"
    atomic_write_text(md_path, "\n".join(md))
    print(robustness_markdown(result))
    print(f"robustness: {_fmt_minutes(result['wall_s'])}; wrote {md_path}, {json_path}")
    return 0
