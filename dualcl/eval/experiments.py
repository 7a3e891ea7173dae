"""Experiments of the paper's Sec. V for any policy spec: Table I, the Fig. 4 sweeps, and the
grid search that tunes a heuristic's weights.

A *policy spec* is what ``dualcl eval --policy`` takes: a built-in name (``angelani``, ``janosov``,
``apf``, ``chase``, ...), a shipped trained policy's name (``dualcl``) or a trained run folder / checkpoint. Every function here returns plain
dicts (JSON-ready: the results, every parameter, and :func:`run_metadata`); the markdown writers
turn them into the files under ``docs/results/``.
"""
from __future__ import annotations

import itertools
import math
import time
from dataclasses import asdict
from pathlib import Path

import torch
import yaml

from dualcl.env.pursuit import OBS_DIM, OBS_LAYOUT, EnvConfig
from dualcl.env.scenarios import SCENARIO_NAMES, TrainingTaskSampler, get_scenario
from dualcl.eval.evaluate import evaluate, run_metadata
from dualcl.env.profiles import check_profile_match, profile_of_meta
from dualcl.policies.heuristics import (DEFAULT_WEIGHTS_FILE, HEURISTIC_CLASSES, HeuristicPolicy,
                                        default_weights_file, make_heuristic, read_weights_file)
from dualcl.policies.registry import BUILTIN_POLICIES, SHIPPED_POLICIES, resolve_policy, shipped_path
from dualcl.sim.geometry import NUM_DRONES

TRAINING = "training"  # the scenario name of the training distribution (0-3 obstacles, grid spawns)
TARGET_CATCH_RADIUS, TARGET_EVADER_SPEED = 0.12, 2.4
TABLE_SCENARIOS = SCENARIO_NAMES  # Empty + the five obstacle scenarios of Table I
HEURISTIC_METHODS = ("angelani", "janosov", "apf")
#: Fig. 4 (a, b): the paper's points (its plotting script), d_c at v_e = 2.4.
RADIUS_SWEEP = (0.5, 0.4, 0.3, 0.2, 0.12)
#: Fig. 4 (c, d): the paper's points, v_e at d_c = 0.2.
SPEED_SWEEP = (1.2, 1.6, 2.0, 2.4)
SWEEP_FIXED = {"radius": ("evader_speed", 2.4), "speed": ("catch_radius", 0.2)}

#: The paper's Table I (d_c = 0.12, v_e = 2.4, 3 seeds x 1000 episodes): scenario -> method ->
#: ((capture rate mean, std), (capture timestep mean, std)). Empty is not in Table I; the paper's
#: text says every baseline fails there at these settings (its Fig. 4 is not in the text we have).
PAPER_TABLE_I = {
    "1-central-tower": {"angelani": ((0.043, 0.019), (774.3, 6.6)), "janosov": ((0.013, 0.005), (790.0, 2.8)),
                        "apf": ((0.013, 0.005), (790.0, 2.8)), "dacoop": ((0.063, 0.005), (760.7, 3.1)),
                        "mappo+intrinsic": ((0.703, 0.082), (561.5, 32.37)), "dualcl": ((0.934, 0.019), (407.0, 15.3))},
    "2-curve-search": {"angelani": ((0.370, 0.045), (672.7, 24.2)), "janosov": ((0.393, 0.034), (650.3, 20.1)),
                       "apf": ((0.393, 0.034), (650.3, 20.1)), "dacoop": ((0.513, 0.043), (552.3, 18.6)),
                       "mappo+intrinsic": ((0.167, 0.030), (744.7, 7.0)), "dualcl": ((0.935, 0.007), (398.1, 8.9))},
    "3-central-tower": {"angelani": ((0.533, 0.037), (571.7, 17.8)), "janosov": ((0.559, 0.025), (559.3, 14.8)),
                        "apf": ((0.460, 0.041), (583.7, 8.6)), "dacoop": ((0.631, 0.009), (525.3, 7.7)),
                        "mappo+intrinsic": ((0.725, 0.029), (513.6, 15.87)), "dualcl": ((0.961, 0.024), (362.0, 41.40))},
    "4-curve-search": {"angelani": ((0.507, 0.054), (610.7, 21.9)), "janosov": ((0.767, 0.041), (442.3, 17.3)),
                       "apf": ((0.560, 0.043), (554.7, 24.5)), "dacoop": ((0.782, 0.034), (414.7, 16.5)),
                       "mappo+intrinsic": ((0.563, 0.036), (598.4, 9.67)), "dualcl": ((0.931, 0.015), (383.5, 9.7))},
    "5-central-tower": {"angelani": ((0.437, 0.063), (632.0, 32.8)), "janosov": ((0.723, 0.026), (499.3, 13.1)),
                        "apf": ((0.773, 0.024), (512.0, 9.9)), "dacoop": ((0.843, 0.024), (492.7, 6.9)),
                        "mappo+intrinsic": ((0.519, 0.128), (617.1, 69.15)), "dualcl": ((0.886, 0.030), (476.7, 26.1))},
}

#: The paper's Fig. 4 at d_c = 0.12, v_e = 2.4 in Empty (the release's plotting script; means only, its
#: only points of the learned lines in our copy): method -> (capture rate, capture timestep).
PAPER_FIG4_TARGET = {"dualcl": (0.988, 353.0), "mappo+intrinsic": (0.924, 439.0)}

#: Default grids of ``dualcl tune``: weight -> candidate values (the full product is searched).
DEFAULT_GRIDS: dict[str, dict[str, list[float]]] = {
    "janosov": {"c_inter": [0.25, 0.5, 0.75, 1.0], "r_inter": [0.3, 0.4, 0.6, 0.8],
                "obstacle_weight": [0.5, 1.0, 2.0]},
    "angelani": {"r_f": [0.2, 0.4, 0.6], "sigma": [0.1, 0.5], "repulsion_weight": [0.25, 0.5, 1.0],
                 "obstacle_weight": [0.5, 1.0, 2.0]},
    "apf": {"lam": [0.05, 0.1, 0.2, 0.3, 0.4, 0.5], "mu": [0.5, 1.0, 2.0, 4.0]},
}

# ---------------------------------------------------------------------- specs -> objects
def make_sampler(name: str, catch_radius: float = TARGET_CATCH_RADIUS, evader_speed: float = TARGET_EVADER_SPEED,
                 device: torch.device | str = "cpu", config: EnvConfig | None = None):
    """A sampler for a named test scenario, ``training`` (the training distribution, weighted as
    the world profile of ``config`` says) or a YAML file."""
    text = str(name)
    if text == "train" or text.startswith("train:"):  # the alias `dualcl train --task` takes (TRAINING_ALIASES)
        text = TRAINING + text[len("train"):]
    if text == TRAINING or text.startswith(TRAINING + ":"):
        count = None
        if text != TRAINING:  # training:K, the training distribution's layouts with K obstacles only
            k = text.split(":", 1)[1]
            if k not in ("0", "1", "2", "3"):
                raise ValueError(f"scenario {text!r}: {TRAINING}:K takes K = 0, 1, 2 or 3 obstacles")
            count = int(k)
        weighting = (config or EnvConfig()).world.layout_weighting
        return TrainingTaskSampler(catch_radius, evader_speed, device=device, layout_weighting=weighting,
                                   obstacle_count=count)
    if not text.lower().endswith((".yaml", ".yml")) and text not in SCENARIO_NAMES:
        raise ValueError(f"unknown scenario {text!r}; valid names: {', '.join(SCENARIO_NAMES)}, "
                         f"{TRAINING} (the training distribution; {TRAINING}:K its layouts with K obstacles), "
                         "or a path to a .yaml/.yml scenario file")
    return get_scenario(text, catch_radius=catch_radius, evader_speed=evader_speed, device=device)


def check_observation_layout(policy, spec: str, device: torch.device | str = "cpu") -> None:
    """Refuse a trained policy that was built for another observation layout.

    Uses the policy's ``obs_dim`` / ``obs_layout`` when it declares them, then feeds it one
    observation of this environment's shape and checks the action shape.
    """
    dim = getattr(policy, "obs_dim", None)
    if dim is not None and int(dim) != OBS_DIM:
        raise ValueError(f"policy {spec!r} expects observations of size {dim}, this environment's "
                         f"observation layout has {OBS_DIM} (see dualcl.env.pursuit.OBS_LAYOUT)")
    layout = getattr(policy, "obs_layout", None)
    if layout is not None:
        theirs = {k: (v.start, v.stop) if isinstance(v, slice) else tuple(v) for k, v in dict(layout).items()}
        ours = {k: (v.start, v.stop) for k, v in OBS_LAYOUT.items()}
        if theirs != ours:
            diff = sorted(set(theirs.items()) ^ set(ours.items()))
            raise ValueError(f"policy {spec!r} was trained on another observation layout; entries that "
                             f"differ from this environment's OBS_LAYOUT: {diff}")
    obs = torch.zeros(1, NUM_DRONES, OBS_DIM, device=device)
    try:
        with torch.no_grad():
            action = policy(obs)
    except RuntimeError as e:
        raise ValueError(f"policy {spec!r} does not accept this environment's observations "
                         f"[num_envs, {NUM_DRONES}, {OBS_DIM}]: {e}") from None
    if not isinstance(action, torch.Tensor) or tuple(action.shape) != (1, NUM_DRONES, 4):
        shape = tuple(action.shape) if isinstance(action, torch.Tensor) else type(action).__name__
        raise ValueError(f"policy {spec!r} returns actions {shape} for observations [1, {NUM_DRONES}, "
                         f"{OBS_DIM}], expected [1, {NUM_DRONES}, 4] (CTBR)")


def load_policy_spec(spec: str, device: torch.device | str = "cpu", weights_file="default",
                     params: dict | None = None, config: EnvConfig | None = None,
                     allow_profile_mismatch: bool = False, deterministic: bool = False):
    """(policy, description) for a policy spec played in the world of ``config``; ``weights_file``
    and ``params`` apply to heuristics (``params`` also to other built-ins as constructor
    arguments). A trained policy from another world profile is refused unless
    ``allow_profile_mismatch``; it plays its sampled actions, or the mean with ``deterministic``."""
    params = dict(params or {})
    world = (config or EnvConfig()).world
    spec, mean_suffix = split_mean_suffix(spec)
    deterministic = deterministic or mean_suffix
    if mean_suffix and (spec in HEURISTIC_CLASSES or spec in BUILTIN_POLICIES):
        raise ValueError(f"policy {spec + MEAN_SUFFIX!r}: {MEAN_SUFFIX} (play the mean action) applies to trained "
                         f"policies (a run folder or checkpoint), not to the built-in {spec!r}")
    if spec in HEURISTIC_CLASSES:
        policy = make_heuristic(spec, weights_file=weights_file, world=world, **params)
        if weights_file == "default":
            default = default_weights_file(world.profile)
            weights_file = default if default.exists() else None
        return policy, {"spec": spec, "kind": "heuristic", "class": type(policy).__name__,
                        "weights": _jsonable(policy.weights()),
                        "weights_file": None if weights_file is None else _display_path(weights_file),
                        "overrides": _jsonable(params)}
    if spec in BUILTIN_POLICIES:
        try:
            policy = resolve_policy(spec, device=device, **params)
        except TypeError as e:
            raise ValueError(f"policy {spec!r} does not take these parameters {params}: {e}") from None
        return policy, {"spec": spec, "kind": "builtin", "class": type(policy).__name__,
                        "params": _jsonable(params)}
    if params:
        raise ValueError(f"--param applies to built-in policies only, not to {spec!r}")
    if spec.endswith(".onnx"):  # an export (dualcl export): onnxruntime plays its graph
        return _onnx_policy(spec, world, allow_profile_mismatch, deterministic)
    if spec in SHIPPED_POLICIES:  # package data (dualcl.policies.packaged); the name labels its rows
        from dualcl.policies.packaged import shipped_dir
        path = str(shipped_dir(spec))
        policy = resolve_policy(spec, device=device, deterministic=deterministic)
    else:
        path = shipped_path(spec)  # a kept baseline's name labels its rows; its folder is loaded
        try:
            policy = _dacoop_policy(path, device, world, deterministic)  # None: not a DACOOP run
            if policy is None:
                policy = resolve_policy(path, device=device, deterministic=deterministic)
        except ImportError as e:
            raise ValueError(f"cannot load the trained policy {spec!r}: the checkpoint loader "
                             f"(dualcl.train.checkpoint) is not available: {e}") from None
    check_observation_layout(policy, spec, device)
    trained_in = profile_of_meta(getattr(policy, "meta", None) or {})
    check_profile_match(trained_in, world.profile, f"policy {spec!r}", allow_profile_mismatch)
    info = {"spec": spec + (MEAN_SUFFIX if deterministic else ""), "kind": "checkpoint",
            "class": type(policy).__name__, "path": _display_path(path), "trained_in_profile": trained_in,
            "method": method_of_meta(getattr(policy, "meta", None) or {}),
            "actions": "mean" if deterministic else "sampled", **checkpoint_age(getattr(policy, "meta", None) or {})}
    if hasattr(policy, "dacoop"):  # DACOOP: the grid index is sampled, or the most probable one
        info.update(actions="most probable index" if deterministic else "sampled index",
                    dacoop_grid={"mu": list(policy.dacoop.mu), "lam": list(policy.dacoop.lam)},
                    apf_weights=_jsonable(policy.apf.weights()))
    return policy, info


def _onnx_policy(spec: str, world, allow_profile_mismatch: bool, deterministic: bool):
    """(OnnxPolicy, description) of an exported policy.onnx, refused in another world profile than
    its metadata names unless ``allow_profile_mismatch``."""
    if not Path(spec).is_file():
        raise FileNotFoundError(f"policy {spec!r}: no such file")
    try:
        from dualcl.deploy.export import OnnxPolicy, layout_sha256
        policy = OnnxPolicy(spec, deterministic=deterministic)
    except ImportError as e:
        raise ValueError(f"policy {spec!r}: playing an ONNX file needs onnxruntime (pip install 'dualcl[deploy]'): "
                         f"{e}") from None
    md = policy.meta
    if md["observation"]["sha256"] != layout_sha256():
        raise ValueError(f"policy {spec!r}: its observation layout is not this version's; re-export it")
    trained_in = md["world"]["profile"]
    check_profile_match(trained_in, world.profile, f"policy {spec!r}", allow_profile_mismatch)
    counters = (md.get("source") or {}).get("counters") or {}
    meta = {"config": md.get("config") or {"world": {"profile": trained_in}}, "counters": counters}
    return policy, {"spec": spec, "kind": "onnx", "class": "OnnxPolicy", "path": _display_path(spec),
                    "trained_in_profile": trained_in, "method": method_of_meta(meta),
                    "actions": "mean" if deterministic else "sampled", **checkpoint_age(meta)}


#: A trained policy's spec with this suffix plays its mean action (``runs/dualcl-s0:mean``), so one
#: table can hold a run's sampled and its mean-action rows.
MEAN_SUFFIX = ":mean"


def split_mean_suffix(spec: str) -> tuple[str, bool]:
    """(spec without MEAN_SUFFIX, whether it had it)."""
    if spec.endswith(MEAN_SUFFIX) and len(spec) > len(MEAN_SUFFIX):
        return spec[: -len(MEAN_SUFFIX)], True
    return spec, False


def checkpoint_age(meta: dict) -> dict:
    """How far the checkpoint's run had trained when it was saved (frames, updates, training
    wall-clock, save time), so a result can be dated by the checkpoint it played."""
    c = meta.get("counters") or {}
    out = {k: c[k] for k in ("frames", "updates") if k in c}
    if "wall_s" in c:
        out["train_wall_s"] = round(float(c["wall_s"]), 1)
    if meta.get("saved_at"):
        out["saved_at"] = meta["saved_at"]
    return out


def method_of_meta(meta: dict) -> str | None:
    """Which of the paper's learners a checkpoint is, from its training config (the key of
    PAPER_TABLE_I / PAPER_FIG5's rows): dacoop, mappo, mappo+intrinsic, mappo+external, dualcl."""
    cfg = meta.get("config") or {}
    if cfg.get("policy") == "dacoop":
        return "dacoop"
    kind = (cfg.get("curriculum") or {}).get("kind", "none")
    return {"none": "mappo", "intrinsic": "mappo+intrinsic", "external": "mappo+external",
            "dualcl": "dualcl"}.get(kind)


def _dacoop_policy(spec: str, device, world, deterministic: bool):
    """The DACOOPPolicy of a DACOOP run folder / checkpoint, None for anything else (a Gaussian
    run loads through the registry as before)."""
    path = Path(spec)
    if not path.exists():
        return None
    from dualcl.policies.dacoop import is_dacoop_meta, policy_from_checkpoint
    from dualcl.train.checkpoint import load_checkpoint
    tensors, meta = load_checkpoint(path, device)
    if not is_dacoop_meta(meta):
        return None
    return policy_from_checkpoint(tensors, meta, device, world, deterministic=deterministic)


REPO_ROOT = Path(__file__).resolve().parents[2]


def _display_path(path) -> str:
    """A path as records keep it: relative to the repository when it lies inside it (records are
    committed and must not hold this machine's absolute paths), else absolute."""
    p = Path(path).resolve()
    return str(p.relative_to(REPO_ROOT)) if p.is_relative_to(REPO_ROOT) else str(p)


def _jsonable(obj):
    """inf/nan -> strings, tuples -> lists (JSON has no infinity)."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return str(obj)
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    return obj


def env_config_dict(config: EnvConfig) -> dict:
    return _jsonable(asdict(config))


# ---------------------------------------------------------------------- evaluation of one spec
def evaluate_spec(spec: str, scenarios, catch_radius: float = TARGET_CATCH_RADIUS,
                  evader_speed: float = TARGET_EVADER_SPEED, episodes: int = 1000, seeds=(0, 1, 2),
                  device: torch.device | str = "cpu", config: EnvConfig | None = None,
                  weights_file="default", params: dict | None = None, progress: bool = True,
                  policy=None, policy_info: dict | None = None, allow_profile_mismatch: bool = False,
                  deterministic: bool = False, on_scenario=None, compile_env: bool = False,
                  cells=None) -> dict:
    """``dualcl eval``: one policy on one or more scenarios; the full JSON record. ``on_scenario``
    (optional) is called with the record so far after each finished scenario (the CLI writes it to
    disk there, so an interrupted evaluation keeps what it finished). ``cells`` (a
    dualcl.eval.cells.CellStore, optional): scenarios already played with the same key are taken from
    it, and each newly finished one is written to it."""
    config = config or EnvConfig()
    start = time.perf_counter()
    if policy is None:
        policy, policy_info = load_policy_spec(spec, device, weights_file, params, config, allow_profile_mismatch,
                                               deterministic)
    results = {}

    def record() -> dict:
        return {"policy": policy_info, "scenarios": [str(s) for s in scenarios],
                "params": {"catch_radius": catch_radius, "evader_speed": evader_speed, "episodes": episodes,
                           "seeds": list(seeds), "episode_length": config.episode_length,
                           "profile": config.world.profile, "env_config": env_config_dict(config),
                           "compile_env": compile_env},
                "results": results, "wall_s": time.perf_counter() - start, **run_metadata(device)}
    for name in scenarios:
        sampler = make_sampler(name, catch_radius, evader_speed, device, config)
        key = r = None
        if cells is not None:
            key = _cell_key(policy_info, name, sampler, episodes, seeds, config, compile_env, device)
            r = cells.get(key, f"{spec} / {name}")
        if r is None:
            t0 = time.perf_counter()
            r = evaluate(policy, sampler, episodes, tuple(seeds), device, config, progress,
                         label=f"{spec} / {name}", compile_env=compile_env)
            r["wall_s"] = time.perf_counter() - t0
            # what was played: a scenario file's catch_radius / evader_speed win over the arguments
            r["catch_radius"], r["evader_speed"] = float(sampler.catch_radius), float(sampler.evader_speed)
            if cells is not None:
                cells.put(key, f"{spec} / {name}", r)
        results[str(name)] = r
        if on_scenario is not None:
            on_scenario(record())
    return record()


def _cell_key(policy_info: dict, scenario, sampler, episodes, seeds, config: EnvConfig, compile_env: bool,
              device) -> str:
    """The CellStore key of one policy on one scenario / sweep point (a scenario file by its content)."""
    from dualcl.eval.cells import cell_key, file_sha256
    task = {"scenario": str(scenario), "catch_radius": float(sampler.catch_radius),
            "evader_speed": float(sampler.evader_speed)}
    if str(scenario).endswith((".yaml", ".yml")) and Path(scenario).is_file():
        task["scenario_sha256"] = file_sha256(scenario)
    return cell_key(policy_info, task, episodes, seeds, env_config_dict(config), compile_env, device)


# ---------------------------------------------------------------------- Fig. 5: by obstacle count
OBSTACLE_SCENARIOS = tuple(f"{TRAINING}:{k}" for k in range(4))
#: The paper's Fig. 5 (capture rate at d_c = 0.12, v_e = 2.4 on the training distribution, 0-3 obstacles).
PAPER_FIG5 = {"MAPPO": (0.003, 0.004, 0.006, 0.008), "MAPPO+External": (0.001, 0.003, 0.003, 0.005),
              "MAPPO+Intrinsic": (0.937, 0.843, 0.719, 0.649), "DualCL": (0.989, 0.976, 0.962, 0.965)}


def obstacles_markdown(result: dict) -> str:
    """Rows: obstacle count; columns: each method's capture rate (ours), then the paper's four learners."""
    methods = result["methods"]
    head = "| obstacles | " + " | ".join(f"{m} (ours)" for m in methods) + " | " + \
        " | ".join(f"{k} (paper)" for k in PAPER_FIG5) + " |"
    lines = [head, "|" + " --- |" * (1 + len(methods) + len(PAPER_FIG5))]
    rows = []
    for k, s in enumerate(result["scenarios"]):
        ours = [result["results"][m][s]["capture_rate"]["text"] for m in methods]
        paper = [f"{v[k]:.3f}" for v in PAPER_FIG5.values()]
        lines.append(f"| {k} | " + " | ".join(ours) + " | " + " | ".join(paper) + " |")
        for m in methods:  # the paper's Fig. 5 gives means only: its spread counts as 0
            key = FIG5_KEY.get(_method_of(result, m))
            if key is not None:
                cell = result["results"][m][s]["capture_rate"]
                rows.append((f"{k} obstacles", m, "capture rate", cell["mean"], cell["std"], PAPER_FIG5[key][k], 0.0))
    return "\n".join(lines) + "\n" + differences_markdown(rows)


#: method_of_meta's names -> PAPER_FIG5's keys.
FIG5_KEY = {"mappo": "MAPPO", "mappo+external": "MAPPO+External", "mappo+intrinsic": "MAPPO+Intrinsic",
            "dualcl": "DualCL"}


def _method_of(result: dict, m: str) -> str:
    """The paper's method a result column plays: a trained run's from its checkpoint, a heuristic's its name."""
    return (result.get("policies", {}).get(m) or {}).get("method") or m


def differences_markdown(rows) -> str:
    """The cells where ours and the paper's differ by more than the seeds' spread, as a list to write a
    sentence about. rows: (where, method, metric, ours mean, ours std, paper mean, paper std). The spread
    is std(ours) + std(paper) over seeds: two means inside it are not told apart by the seeds."""
    far = [r for r in rows if abs(r[3] - r[5]) > r[4] + r[6]]
    if not rows:
        return ""
    if not far:
        return "\nNo cell differs from the paper by more than the seeds' spread (std ours + std paper).\n"
    out = [f"\nDifferences from the paper larger than the seeds' spread (|ours - paper| > std ours + std paper), "
           f"{len(far)} of {len(rows)} cells:\n"]
    for where, m, metric, om, os_, pm, ps in far:
        fmt = "{:.3f}" if "rate" in metric else "{:.1f}"
        out.append(f"- {where}, {m}, {metric}: ours {fmt.format(om)} against {fmt.format(pm)} "
                   f"({'+' if om > pm else '-'}{fmt.format(abs(om - pm))}; spread {fmt.format(os_ + ps)})")
    return "\n".join(out) + "\n"


# ---------------------------------------------------------------------- Table I
def run_table(methods=HEURISTIC_METHODS, scenarios=TABLE_SCENARIOS, episodes: int = 1000, seeds=(0, 1, 2),
              device: torch.device | str = "cpu", config: EnvConfig | None = None, weights_file="default",
              progress: bool = True, allow_profile_mismatch: bool = False, compile_env: bool = False,
              cells=None) -> dict:
    """Every method on every scenario at d_c = 0.12, v_e = 2.4 (``cells``: see evaluate_spec)."""
    start = time.perf_counter()
    runs = {m: evaluate_spec(m, scenarios, TARGET_CATCH_RADIUS, TARGET_EVADER_SPEED, episodes, seeds, device,
                             config, weights_file, None, progress,
                             allow_profile_mismatch=allow_profile_mismatch, compile_env=compile_env, cells=cells)
            for m in methods}
    return {"experiment": "table", "methods": list(methods), "scenarios": list(scenarios),
            "params": next(iter(runs.values()))["params"],
            "policies": {m: r["policy"] for m, r in runs.items()},
            "results": {m: {s: r["results"][s]["summary"] for s in scenarios} for m, r in runs.items()},
            "per_seed": {m: {s: r["results"][s]["per_seed"] for s in scenarios} for m, r in runs.items()},
            "wall_s_per_method": {m: r["wall_s"] for m, r in runs.items()},
            "paper": {s: {m: {"capture_rate": v[0], "capture_timestep": v[1]} for m, v in d.items()}
                      for s, d in PAPER_TABLE_I.items()},
            "wall_s": time.perf_counter() - start, **run_metadata(device)}


def _paper_entry(scenario: str, method: str):
    """((rate mean, std), (timestep mean, std)) of the paper for one Table I cell, None where it has none;
    Empty (not in Table I) from Fig. 4's target point, means only (std 0)."""
    entry = PAPER_TABLE_I.get(scenario, {}).get(method)
    if entry is None and scenario == "empty" and method in PAPER_FIG4_TARGET:
        rate, timestep = PAPER_FIG4_TARGET[method]
        entry = ((rate, 0.0), (timestep, 0.0))
    return entry


def _paper_text(scenario: str, method: str, metric: str) -> str:
    entry = _paper_entry(scenario, method)
    if entry is None:
        return "—"
    if scenario not in PAPER_TABLE_I:  # Fig. 4's mean, no spread given
        return f"{entry[0][0]:.3f} (Fig. 4)" if metric == "capture_rate" else f"{entry[1][0]:.1f} (Fig. 4)"
    (m, s) = entry[0] if metric == "capture_rate" else entry[1]
    return f"{m:.3f} ({s:.3f})" if metric == "capture_rate" else f"{m:.1f} ({s:.1f})"


def table_markdown(result: dict) -> str:
    methods, scenarios = result["methods"], result["scenarios"]
    head = "| scenario | metric | " + " | ".join(f"{m} (ours) | {m} (paper)" for m in methods) + " |"
    lines = [head, "|" + " --- |" * (2 + 2 * len(methods))]
    rows = []
    for s in scenarios:
        for metric, label in (("capture_rate", "capture rate ↑"), ("capture_timestep", "capture timestep ↓"),
                              ("collision_rate", "collision rate")):
            cells = []
            for m in methods:
                ours = result["results"][m][s][metric]["text"]
                # a trained run's paper row is its method (its checkpoint's config); a heuristic's its name
                method = _method_of(result, m)
                paper = _paper_text(s, method, metric) if metric != "collision_rate" else "—"
                cells += [ours, paper]
                entry = _paper_entry(s, method)
                if entry is not None and metric != "collision_rate" and "mean" in result["results"][m][s][metric]:
                    (pm, ps) = entry[0] if metric == "capture_rate" else entry[1]
                    cell = result["results"][m][s][metric]
                    rows.append((s, m, metric.replace("_", " "), cell["mean"], cell["std"], pm, ps))
            lines.append(f"| {s} | {label} | " + " | ".join(cells) + " |")
    lines.append("\nCollision rate: share of episodes with any drone-obstacle contact (at any step, captured or "
                 "not); the paper prints none.")
    return "\n".join(lines) + "\n" + differences_markdown(rows)


# ---------------------------------------------------------------------- Fig. 4 sweeps
def run_sweep(kind: str, methods=HEURISTIC_METHODS, values=None, episodes: int = 1000, seeds=(0, 1, 2),
              scenario: str = "empty", device: torch.device | str = "cpu", config: EnvConfig | None = None,
              weights_file="default", progress: bool = True, allow_profile_mismatch: bool = False,
              compile_env: bool = False, cells=None) -> dict:
    """Capture rate and timestep against d_c (kind "radius", v_e = 2.4) or v_e (kind "speed",
    d_c = 0.2), one line per method (``cells``: see evaluate_spec)."""
    if kind not in SWEEP_FIXED:
        raise ValueError(f"unknown sweep {kind!r}; valid: {', '.join(SWEEP_FIXED)}")
    values = list(values or (RADIUS_SWEEP if kind == "radius" else SPEED_SWEEP))
    for v in values:  # before any episode
        if not math.isfinite(v) or (v <= 0 if kind == "radius" else v < 0):
            raise ValueError(f"--values {v:g}: " + ("d_c must be a finite number > 0" if kind == "radius"
                                                    else "v_e must be a finite number >= 0"))
    fixed_name, fixed_value = SWEEP_FIXED[kind]
    start = time.perf_counter()
    config = config or EnvConfig()
    out, policies = {}, {}
    for m in methods:
        policy, policies[m] = load_policy_spec(m, device, weights_file, None, config, allow_profile_mismatch)
        points = []
        for v in values:
            d_c, v_e = (v, fixed_value) if kind == "radius" else (fixed_value, v)
            sampler = make_sampler(scenario, d_c, v_e, device, config)
            label, key, point = f"{m} d_c={d_c:.3g} v_e={v_e:.3g}", None, None
            if cells is not None:
                key = _cell_key(policies[m], scenario, sampler, episodes, seeds, config, compile_env, device)
                point = cells.get(key, label)
            if point is None:
                t0 = time.perf_counter()
                r = evaluate(policy, sampler, episodes, tuple(seeds), device, config, progress,
                             label=label, compile_env=compile_env)
                point = {"value": v, "catch_radius": d_c, "evader_speed": v_e, "summary": r["summary"],
                         "per_seed": r["per_seed"], "wall_s": time.perf_counter() - t0}
                if cells is not None:
                    cells.put(key, label, point)
            points.append(point)
        out[m] = points
    return {"experiment": f"sweep-{kind}", "kind": kind, "scenario": scenario, "methods": list(methods),
            "values": values, "fixed": {fixed_name: fixed_value}, "policies": policies,
            "params": {"episodes": episodes, "seeds": list(seeds), "episode_length": config.episode_length,
                       "profile": config.world.profile, "env_config": env_config_dict(config),
                       "compile_env": compile_env},
            "results": out, "paper": {"fig4_target_point": {m: {"capture_rate": v[0], "capture_timestep": v[1]}
                                                          for m, v in PAPER_FIG4_TARGET.items()}},
            "wall_s": time.perf_counter() - start, **run_metadata(device)}


def sweep_markdown(result: dict) -> str:
    sym = "d_c [m]" if result["kind"] == "radius" else "v_e [m/s]"
    methods = result["methods"]
    lines = []
    for metric, label in (("capture_rate", "capture rate"), ("capture_timestep", "capture timestep")):
        lines += [f"**{label}** (mean (std) over seeds)", "",
                  f"| {sym} | " + " | ".join(methods) + " |", "|" + " --- |" * (1 + len(methods))]
        for k, v in enumerate(result["values"]):
            lines.append(f"| {v:g} | " + " | ".join(result["results"][m][k]["summary"][metric]["text"]
                                                   for m in methods) + " |")
        lines.append("")
    return "\n".join(lines) + _sweep_paper_markdown(result)


def _sweep_paper_markdown(result: dict) -> str:
    """Ours beside the paper's Fig. 4 where its data has the point (d_c 0.12, v_e 2.4, Empty), with the
    differences list; empty where the sweep has no such point or no method with a paper value."""
    rows, lines = [], []
    for m in result["methods"]:
        paper = PAPER_FIG4_TARGET.get(_method_of(result, m))
        for k, point in enumerate(result["results"][m]):
            if paper is None or result.get("scenario", "empty") != "empty" or \
                    abs(point["catch_radius"] - TARGET_CATCH_RADIUS) > 1e-9 or \
                    abs(point["evader_speed"] - TARGET_EVADER_SPEED) > 1e-9:
                continue
            rate, step = point["summary"]["capture_rate"], point["summary"]["capture_timestep"]
            lines.append(f"| {m} | {rate['text']} | {paper[0]:.3f} | {step['text']} | {paper[1]:.1f} |")
            rows += [("d_c 0.12, v_e 2.4", m, "capture rate", rate["mean"], rate["std"], paper[0], 0.0),
                     ("d_c 0.12, v_e 2.4", m, "capture timestep", step["mean"], step["std"], paper[1], 0.0)]
    if not lines:
        return ""
    head = ["", "**Beside the paper** (Fig. 4's data at d_c 0.12, v_e 2.4, the only point of its learned lines "
            "in the release's plotting script; means only; the heuristics fail there, the paper's text says)", "",
            "| method | capture rate (ours) | (paper) | capture timestep (ours) | (paper) |",
            "| --- | --- | --- | --- | --- |"]
    return "\n".join(head + lines) + "\n" + differences_markdown(rows)


# ---------------------------------------------------------------------- tuning
def grid_points(grid: dict[str, list[float]]) -> list[dict[str, float]]:
    keys = list(grid)
    return [dict(zip(keys, combo)) for combo in itertools.product(*(grid[k] for k in keys))]


def tune(name: str, grid: dict[str, list[float]] | None = None, episodes: int = 500, seeds=(100,),
         device: torch.device | str = "cpu", config: EnvConfig | None = None, progress: bool = True,
         catch_radius: float = TARGET_CATCH_RADIUS, evader_speed: float = TARGET_EVADER_SPEED,
         compile_env: bool = False) -> dict:
    """Grid-search a heuristic's weights on the training distribution.

    Every grid point starts from the dataclass defaults (not from a tuned file), so a search is
    reproducible; all points play the same tasks (same seeds: common random numbers). The best
    point has the highest mean capture rate, ties broken by the lower capture timestep.
    """
    if name not in HEURISTIC_CLASSES:
        raise ValueError(f"unknown heuristic {name!r}; tunable: {', '.join(HEURISTIC_CLASSES)}")
    grid = {k: [float(v) for v in vals] for k, vals in (grid or DEFAULT_GRIDS[name]).items()}
    valid = HEURISTIC_CLASSES[name].weight_names()
    for k, vals in grid.items():
        if k not in valid:
            raise ValueError(f"{name} has no weight {k!r}; its weights: {', '.join(valid)}")
        if not vals:
            raise ValueError(f"grid for {k!r} is empty")
    config = config or EnvConfig()
    sampler = make_sampler(TRAINING, catch_radius, evader_speed, device, config)
    start = time.perf_counter()
    points = []
    combos = grid_points(grid)
    for k, combo in enumerate(combos):
        policy: HeuristicPolicy = make_heuristic(name, weights_file=None, world=config.world, **combo)
        t0 = time.perf_counter()
        r = evaluate(policy, sampler, episodes, tuple(seeds), device, config, progress,
                     label=f"tune {name} {k + 1}/{len(combos)}", compile_env=compile_env)
        s = r["summary"]
        points.append({"params": combo, "capture_rate": s["capture_rate"]["mean"],
                       "capture_timestep": s["capture_timestep"]["mean"],
                       "collision_rate": s["collision_rate"]["mean"], "summary": s,
                       "wall_s": time.perf_counter() - t0})
    ranked = sorted(range(len(points)), key=lambda i: (-points[i]["capture_rate"], points[i]["capture_timestep"]))
    for rank, i in enumerate(ranked):
        points[i]["rank"] = rank + 1
    best = points[ranked[0]]
    best_weights = make_heuristic(name, weights_file=None, **best["params"]).weights()
    return {"experiment": "tune", "policy": name, "sampler": TRAINING, "catch_radius": catch_radius,
            "evader_speed": evader_speed, "episodes": episodes, "seeds": list(seeds),
            "objective": "max capture rate, then min capture timestep",
            "defaults": _jsonable(HEURISTIC_CLASSES[name]().weights()), "grid": grid,
            "points": _jsonable(points), "best": _jsonable(best), "best_weights": _jsonable(best_weights),
            "params": {"episode_length": config.episode_length, "profile": config.world.profile,
                       "env_config": env_config_dict(config)},
            "wall_s": time.perf_counter() - start, **run_metadata(device)}


def tuning_markdown(result: dict) -> str:
    keys = list(result["grid"])
    lines = [f"| rank | " + " | ".join(keys) + " | capture rate | capture timestep | collision rate |",
             "|" + " --- |" * (4 + len(keys))]
    for p in sorted(result["points"], key=lambda p: p["rank"]):
        lines.append(f"| {p['rank']} | " + " | ".join(f"{p['params'][k]:g}" for k in keys)
                     + f" | {p['capture_rate']:.3f} | {p['capture_timestep']:.1f} | {p['collision_rate']:.3f} |")
    return "\n".join(lines) + "\n"


def record_reference(record, weights_path) -> str | None:
    """How a weights file names its tuning record: relative to the repository when the record lies in
    it, else relative to the weights file's folder when it lies there (a weights file of one's own with
    its record beside it), else None. Never this machine's absolute path: configs/heuristics*.yaml are
    committed (a relative ``record`` string is taken as already relative and kept)."""
    if record is None:
        return None
    if not Path(record).is_absolute() and not Path(record).exists():
        return str(record)
    p = Path(record).resolve()
    if p.is_relative_to(REPO_ROOT):
        return str(p.relative_to(REPO_ROOT))
    folder = Path(weights_path).resolve().parent
    return str(p.relative_to(folder)) if p.is_relative_to(folder) else None


def write_tuned_weights(result: dict, path: str | Path = DEFAULT_WEIGHTS_FILE, record: str | None = None) -> Path:
    """Put the best weights of a tuning run into the weights file, keeping the other heuristics;
    ``record`` (the tuning JSON) is named as record_reference gives it."""
    path = Path(path)
    record = record_reference(record, path)
    data = {}
    if path.exists():
        read_weights_file(path)  # validate before rewriting
        data = yaml.safe_load(path.read_text()) or {}
    weights = {k: (math.inf if v == "inf" else v) for k, v in result["best_weights"].items()}
    data[result["policy"]] = {
        "weights": weights,
        "tuning": {"sampler": result["sampler"], "catch_radius": result["catch_radius"],
                   "evader_speed": result["evader_speed"], "episodes": result["episodes"],
                   "seeds": result["seeds"], "objective": result["objective"],
                   "grid": result["grid"], "capture_rate": round(result["best"]["capture_rate"], 4),
                   "capture_timestep": round(result["best"]["capture_timestep"], 2),
                   "profile": result["params"].get("profile"),
                   "git_commit": result.get("git_commit"), "record": record},
    }
    header = ("# Heuristic weights tuned by `dualcl tune` (grid search on the training distribution,\n"
              "# d_c = 0.12, v_e = 2.4) in the world profile named under each `tuning`. `dualcl eval`\n"
              "# and the experiments use configs/heuristics.yaml for the release profile and\n"
              "# configs/heuristics-paper.yaml for the paper profile by default;\n"
              "# --weights none gives the dataclass defaults of dualcl/policies/heuristics.py.\n"
              "# Each `record` is relative to the repository (or to this file's folder).\n")
    return atomic_write_text(path, header + yaml.safe_dump(data, sort_keys=False, default_flow_style=None))


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically: a temporary file in the same folder, then os.replace;
    the temporary file is removed when anything fails."""
    import os
    import tempfile
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, path.stat().st_mode & 0o7777 if path.exists() else 0o666 & ~umask)  # mkstemp gives 0600
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return path
