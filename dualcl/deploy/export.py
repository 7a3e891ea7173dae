"""Export a trained actor for deployment: ONNX graph, actor-only safetensors, metadata.

``export_run(RUN, OUT)`` writes into the folder OUT:

  policy.onnx         one self-contained ONNX file (weights inline, no external data file), opset
                      17 (the first with LayerNormalization), exported with PyTorch's classic
                      TorchScript-based exporter (``torch.onnx.export(..., dynamo=False)``; needs no
                      onnxscript). Input ``obs`` [batch, 70] float32 -> output ``action_mean``
                      [batch, 4] float32: the actor's observation normaliser (when the run has one),
                      its MLP and the thrust bias, i.e. ``Actor.mean``. The batch is any number of
                      drones (the env's [E, N, 70] observations reshaped to [E * N, 70]).
  actor.safetensors   the actor's tensors only (MLP weights, log_std, action_bias, the observation
                      normaliser's mean / var / count in float64): ``Actor.state_dict()``.
  policy.json         the metadata below; the same JSON is in the ONNX file's metadata_props
                      (key ``dualcl.policy``; a few fields also as flat keys). ``onnx.sha256``
                      is the digest of policy.onnx as ``weights.sha256`` is actor.safetensors':
                      the SHA-256 of the model serialized without its metadata_props (a file
                      cannot hold its own digest; :func:`graph_sha256`), and the metadata_props
                      must equal policy.json, so together they cover every byte. ``dualcl fly``
                      checks both before take-off (:func:`check_onnx_export`).

Metadata: the observation layout (``OBS_LAYOUT`` slices) and its SHA-256 (:func:`layout_sha256`),
dt, the world profile the run was trained in, the action mapping (rates a * pi rad/s, thrust
(a + 1) / 2 * max total thrust; clipped to [-1, 1] first or not, as the run's world does), the
noise convention (Gaussian, std = exp(log_std), state-independent: the graph returns the mean, a
sampled policy adds ``std * N(0, 1)`` outside it, see :class:`OnnxPolicy`), the source run
(folder, checkpoint SHA-256) and its counters.
"""
from __future__ import annotations

import hashlib
import json
import math
import statistics
import time
import warnings
from pathlib import Path

import torch
from torch import nn

from dualcl.files import display_path
from dualcl.policies.onnx import (INPUT_NAME, META_KEY, META_NAME, ONNX_NAME, OUTPUT_NAME,  # noqa: F401
                                  WEIGHTS_NAME, OnnxPolicy, layout_dict, layout_sha256, read_onnx_metadata)

FORMAT = "dualcl-exported-actor"
VERSION = 1
OPSET = 17


class MeanGraph(nn.Module):
    """``Actor.mean`` as a float32 graph: the normaliser's float64 statistics are cast the way
    ``RunningMeanStd.normalize`` casts them for a float32 input (sqrt in float64, then float32)."""

    def __init__(self, actor):
        super().__init__()
        self.net = actor.net
        self.register_buffer("action_bias", actor.action_bias.detach().float().clone())
        norm = actor.obs_norm
        self.has_norm = norm is not None
        if norm is not None:
            self.clip = float(norm.clip)
            self.register_buffer("obs_mean", norm.mean.detach().to(torch.float32).clone())
            self.register_buffer("obs_std", (norm.var.detach() + norm.eps).sqrt().to(torch.float32).clone())

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        if self.has_norm:
            obs = ((obs - self.obs_mean) / self.obs_std).clamp(-self.clip, self.clip)
        return self.net(obs) + self.action_bias


def _load_run(run):
    """(TrainedPolicy, meta, checkpoint sha256) of a run folder; ValueError naming a missing one."""
    from dualcl.policies.checkpoint import load_policy, read_verified
    from dualcl.policies.registry import SHIPPED_POLICIES, shipped_path
    if run in SHIPPED_POLICIES and not Path(run).exists():  # the package data of a shipped name
        from dualcl.policies.packaged import load_shipped_policy, shipped_dir
        try:
            policy = load_shipped_policy(run, "cpu", deterministic=True)
        except FileNotFoundError as e:
            raise ValueError(str(e)) from None
        return policy, policy.meta, policy.meta["checkpoint_sha256"], shipped_dir(run)
    try:
        p = Path(shipped_path(run))  # a kept baseline's name: its run folder
    except FileNotFoundError as e:
        raise ValueError(str(e)) from None
    if not p.exists():
        raise ValueError(f"run folder {run} does not exist (a policy is a shipped name: "
                         f"{', '.join(SHIPPED_POLICIES)}, a kept baseline's name, or a run folder / checkpoint)")
    try:
        data, file = read_verified(p)
        policy = load_policy(p, "cpu", deterministic=True)
    except FileNotFoundError as e:
        raise ValueError(str(e)) from None
    if hasattr(policy, "dacoop"):
        raise ValueError(f"run {run} is a DACOOP run: its policy is the APF with weights picked by a categorical "
                         "actor, which export does not write (it exports the CTBR actor of MAPPO / DualCL runs)")
    return policy, policy.meta, hashlib.sha256(data).hexdigest(), file


def _world(meta: dict):
    from dualcl.config import from_dict
    from dualcl.env.profiles import WorldConfig
    world = (meta.get("config") or {}).get("world")
    return from_dict(WorldConfig, world or {"profile": "paper"}, "world.")


def build_metadata(actor, meta: dict, run_dir, checkpoint_sha256: str) -> dict:
    from dualcl.env.profiles import PROFILES, profile_of_meta
    from dualcl.sim.crazyflie import CrazyflieParams
    from dualcl.policies.networks import NetworkConfig
    from dualcl.sim.dynamics import DT

    profile = profile_of_meta(meta)
    world = _world(meta)
    clip = bool(world.resolved().clip_actions)
    params = CrazyflieParams()
    ppo = NetworkConfig.from_ppo(meta["config"]["ppo"])
    cfg = meta["config"]
    log_std = actor.log_std.detach().float()
    layout = layout_dict()
    return {
        "format": FORMAT, "version": VERSION,
        "onnx": {"file": ONNX_NAME, "opset": OPSET, "input": INPUT_NAME, "output": OUTPUT_NAME,
                 "input_shape": ["batch", layout["obs_dim"]], "output_shape": ["batch", 4], "dtype": "float32",
                 "exporter": "torch.onnx.export(dynamo=False) (TorchScript-based)",
                 "torch": torch.__version__},
        "weights": {"file": WEIGHTS_NAME, "keys": sorted(actor.state_dict())},
        "network": {"model": ppo.model, **({"hidden": list(ppo.actor_hidden), "layernorm": bool(ppo.layernorm),
                                            "activation": "elu"} if ppo.model == "mlp" else
                                           {"hidden": [], "layernorm": True, "activation": "gelu",
                                            "encoder": "EntityAttentionEncoder (dualcl.policies.networks)"}),
                    "obs_norm": actor.obs_norm is not None,
                    "obs_norm_clip": None if actor.obs_norm is None else float(actor.obs_norm.clip),
                    "obs_norm_eps": None if actor.obs_norm is None else float(actor.obs_norm.eps)},
        "observation": {**layout, "sha256": layout_sha256(layout),
                        "per": "drone: one row per drone; the env's [E, N, 70] reshaped to [E * N, 70]"},
        "dt": float((cfg.get("world") or {}).get("dt") or DT),  # world.dt (runs before it: the 16 ms default)
        "episode_length": cfg.get("episode_length"),
        "world": {"profile": profile, "overrides": world.overrides(), "description": world.describe()},
        "action": {
            "dim": 4, "order": ["roll_rate", "pitch_rate", "yaw_rate", "thrust"],
            "clip": clip,
            "clip_note": ("all four clipped to [-1, 1] before the mapping" if clip else
                          "not clipped: rates scale on past +-1, thrust floored at 0 N only"),
            "rates": {"scale_rad_s": params.max_body_rate, "formula": "a[0:3] * pi rad/s (body frame)"},
            "thrust": {"max_total_n": params.max_total_thrust, "max_rotor_n": params.max_rotor_thrust,
                       "formula": "(a[3] + 1) / 2 * 4 * max_rotor_n N (collective)"},
            "profile_default_clip": PROFILES[profile]["clip_actions"],
        },
        "noise": {"distribution": "gaussian", "state_independent": True,
                  "log_std": log_std.tolist(), "std": log_std.exp().tolist(),
                  "graph_returns": "mean",
                  "sampling": "action = mean + exp(log_std) * N(0, 1), drawn outside the graph "
                              "(dualcl TrainedPolicy: torch.randn(mean.shape, generator) on the mean's device)"},
        "source": {"run": display_path(run_dir), "checkpoint_sha256": checkpoint_sha256,
                   "counters": meta.get("counters"), "task": cfg.get("task"), "seed": cfg.get("seed")},
    }


def _onnx_bytes(graph: nn.Module, obs_dim: int) -> bytes:
    import io
    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the legacy exporter's deprecation notices
        torch.onnx.export(graph, (torch.zeros(2, obs_dim),), buf, dynamo=False, opset_version=OPSET,
                          input_names=[INPUT_NAME], output_names=[OUTPUT_NAME],
                          dynamic_axes={INPUT_NAME: {0: "batch"}, OUTPUT_NAME: {0: "batch"}},
                          do_constant_folding=True, export_params=True)
    return buf.getvalue()


def actor_files(actor, meta: dict, run, sha: str) -> tuple[dict, bytes]:
    """(policy.json's metadata, actor.safetensors' bytes) of a loaded actor: the metadata of
    :func:`build_metadata` plus the run's whole training config (``config``: world, ppo, task,
    curriculum; what a loader needs to rebuild the policy and say what it is), its save time, and
    the SHA-256 of the safetensors bytes (``weights.sha256``) that a loader checks."""
    from safetensors.torch import save
    md = build_metadata(actor, meta, run, sha)
    tensors = {k: v.detach().contiguous().clone() for k, v in actor.state_dict().items()}
    data = save(tensors, metadata={"format": FORMAT, "layout_sha256": md["observation"]["sha256"],
                                   "source_checkpoint_sha256": sha})
    md["weights"]["sha256"] = hashlib.sha256(data).hexdigest()
    md["config"], md["saved_at"] = meta.get("config"), meta.get("saved_at")
    return md, data


def export_actor(run, out, force: bool = False, source: str | None = None) -> dict:
    """Write actor.safetensors and policy.json (no ONNX; needs only safetensors) of run folder
    ``run`` into ``out``: what a shipped policy keeps as package data
    (dualcl.policies.packaged). ``source``: the run's name recorded in policy.json in place of its
    display path (dualcl.files.display_path: repository-relative inside the checkout, else absolute;
    a package must not carry the path of the machine that built it)."""
    from dualcl.files import atomic_write_bytes

    policy, meta, sha, _ = _load_run(run)
    out = Path(out)
    existing = [n for n in (WEIGHTS_NAME, META_NAME) if (out / n).exists()]
    if existing and not force:
        raise ValueError(f"--out {out}: already holds {', '.join(existing)}; pick another folder or pass --force")
    md, data = actor_files(policy.actor.eval(), meta, run, sha)
    if source is not None:
        md["source"]["run"] = source
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out / WEIGHTS_NAME, data)
    atomic_write_bytes(out / META_NAME, (json.dumps(md, indent=2) + "\n").encode())
    return md


def export_run(run, out, force: bool = False) -> dict:
    """Write policy.onnx, actor.safetensors and policy.json of run folder ``run`` into folder
    ``out``; returns the metadata. ValueError for a missing run or export files already in ``out``
    (unless ``force``); `dualcl export` refuses an --out that cannot be written first."""
    import onnx
    import onnxruntime as ort

    from dualcl.files import atomic_write_bytes

    policy, meta, sha, _ = _load_run(run)
    out = Path(out)
    existing = [n for n in (ONNX_NAME, WEIGHTS_NAME, META_NAME) if (out / n).exists()]
    if existing and not force:
        raise ValueError(f"--out {out}: already holds {', '.join(existing)}; pick another folder or pass --force")
    actor = policy.actor.eval()
    md, weights = actor_files(actor, meta, run, sha)
    graph = MeanGraph(actor).eval()
    obs_dim = md["observation"]["obs_dim"]

    model = onnx.load_from_string(_onnx_bytes(graph, obs_dim))
    model.producer_name, model.doc_string = "dualcl", "dualcl actor: obs [batch, 70] -> action mean [batch, 4]"
    # the digest of everything but the metadata (which then carries it; see graph_sha256)
    md["onnx"]["sha256"], md["onnx"]["sha256_of"] = graph_sha256(model), GRAPH_DIGEST_OF
    md_text = json.dumps(md, sort_keys=False)
    props = {META_KEY: md_text, "dualcl.layout_sha256": md["observation"]["sha256"],
             "dualcl.profile": md["world"]["profile"], "dualcl.dt": repr(md["dt"]),
             "dualcl.clip_actions": str(md["action"]["clip"]).lower(),
             "dualcl.log_std": json.dumps(md["noise"]["log_std"])}
    onnx.helper.set_model_props(model, props)
    onnx.checker.check_model(model)
    for t in model.graph.initializer:
        if t.data_location == onnx.TensorProto.EXTERNAL:
            raise RuntimeError(f"ONNX initializer {t.name} was stored as external data")
    data = model.SerializeToString()

    # self-check before anything is written: onnxruntime vs PyTorch on random observations
    x = torch.randn(256, obs_dim, generator=torch.Generator().manual_seed(0)) * 3
    sess = ort.InferenceSession(data, providers=["CPUExecutionProvider"])
    with torch.no_grad():
        ref = actor.mean(x).float().numpy()
    diff = float(abs(sess.run([OUTPUT_NAME], {INPUT_NAME: x.numpy()})[0] - ref).max())
    if not diff < 1e-4:
        raise RuntimeError(f"exported graph differs from the PyTorch actor by {diff:.3g} (max abs)")

    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out / ONNX_NAME, data)
    atomic_write_bytes(out / WEIGHTS_NAME, weights)
    atomic_write_bytes(out / META_NAME, (json.dumps(md, indent=2) + "\n").encode())
    return {**md, "export_check_max_abs_diff": diff}


#: what policy.json's ``onnx.sha256`` is the SHA-256 of
GRAPH_DIGEST_OF = ("the ONNX model serialized without its metadata_props (graph, weights, opsets, producer); "
                   "the metadata_props must equal policy.json")


def graph_sha256(model) -> str:
    """SHA-256 of an ONNX ``ModelProto`` serialized without its ``metadata_props``. A file cannot
    hold its own digest, and the metadata (the same JSON as policy.json) carries this one; so the
    digest covers every other byte (graph, weights, opsets, producer) and the metadata is checked
    by equality with policy.json (:func:`check_onnx_export`): together every byte of the file."""
    import onnx
    bare = onnx.ModelProto()
    bare.CopyFrom(model)
    del bare.metadata_props[:]
    return hashlib.sha256(bare.SerializeToString()).hexdigest()


def check_onnx_export(onnx_path, deterministic: bool = True, seed: int = 0, flag: str = "--policy") -> "OnnxPolicy":
    """The :class:`OnnxPolicy` of an exported ``policy.onnx`` once it is known to be the file that
    was exported and to map [batch, 70] to [batch, 4]; ValueError, one line naming the file, for
    an empty file, a missing or digest-less policy.json beside it, a file that is no ONNX model, a
    :func:`graph_sha256` that differs from policy.json's ``onnx.sha256`` or embedded metadata that
    differs from policy.json (bytes changed after export), a file onnxruntime cannot load, or an
    input / output width other than the observation's / 4."""
    import onnx

    from dualcl.env.pursuit import OBS_DIM
    p = Path(onnx_path)
    head = f"{flag} {onnx_path}"
    try:
        data = p.read_bytes()
    except OSError as e:
        raise ValueError(f"{head}: cannot read it: {e.strerror or e}") from None
    if not data:
        raise ValueError(f"{head}: the file is empty (0 bytes): re-export it (dualcl export RUN --out DIR)")
    meta_file = p.parent / META_NAME
    try:
        md = json.loads(meta_file.read_text())
    except FileNotFoundError:
        raise ValueError(f"{head}: no {META_NAME} beside it, so its SHA-256 cannot be checked (dualcl export writes "
                         "both; keep them together)") from None
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"{head}: {meta_file} is not readable JSON ({e})") from None
    want = (md.get("onnx") or {}).get("sha256") if isinstance(md, dict) else None
    if not want:
        raise ValueError(f"{head}: {meta_file} records no onnx.sha256 (an export of an older version): re-export it")
    try:
        model = onnx.load_from_string(data)
    except Exception as e:  # noqa: BLE001 -- protobuf's DecodeError and the like, as one line
        first = (str(e).strip().splitlines() or [""])[0][:200]
        raise ValueError(f"{head}: not a loadable ONNX model ({type(e).__name__}: {first})") from None
    got = graph_sha256(model)
    if got != want:
        raise ValueError(f"{head}: SHA-256 {got[:16]}... is not the {want[:16]}... that {META_NAME} records "
                         f"({len(data)} bytes): the file changed after export (corrupt or replaced); re-export it")
    props = {p.key: p.value for p in model.metadata_props}
    try:
        inside = json.loads(props[META_KEY])
    except (KeyError, json.JSONDecodeError):
        inside = None
    if inside != md:
        raise ValueError(f"{head}: its embedded {META_KEY} metadata is not the {META_NAME} beside it (changed after "
                         "export, or files of two exports mixed); re-export it")
    try:
        pol = OnnxPolicy(p, deterministic=deterministic, seed=seed)
    except ImportError:
        raise
    except ValueError as e:  # no dualcl metadata
        raise ValueError(f"{head}: {e}") from None
    except Exception as e:  # noqa: BLE001 -- onnxruntime's and onnx's own errors, as one line
        first = (str(e).strip().splitlines() or [""])[0][:200]
        raise ValueError(f"{head}: not a loadable ONNX model ({type(e).__name__}: {first})") from None
    inputs, outputs = pol.session.get_inputs(), pol.session.get_outputs()
    names_in, names_out = [i.name for i in inputs], [o.name for o in outputs]
    if INPUT_NAME not in names_in or OUTPUT_NAME not in names_out:
        raise ValueError(f"{head}: inputs {names_in} / outputs {names_out}, expected {INPUT_NAME!r} / {OUTPUT_NAME!r}")
    shape_in = next(i.shape for i in inputs if i.name == INPUT_NAME)
    shape_out = next(o.shape for o in outputs if o.name == OUTPUT_NAME)
    if len(shape_in) != 2 or shape_in[-1] != OBS_DIM:
        raise ValueError(f"{head}: input {INPUT_NAME!r} has shape {shape_in}, expected [batch, {OBS_DIM}] (the "
                         "observation of this version)")
    if len(shape_out) != 2 or shape_out[-1] != 4:
        raise ValueError(f"{head}: output {OUTPUT_NAME!r} has shape {shape_out}, expected [batch, 4] (roll, pitch, "
                         "yaw rate, thrust)")
    try:
        probe = pol.mean(torch.zeros(1, 4, OBS_DIM))
    except Exception as e:  # noqa: BLE001
        first = (str(e).strip().splitlines() or [""])[0][:200]
        raise ValueError(f"{head}: the graph fails on a zero observation ({type(e).__name__}: {first})") from None
    if tuple(probe.shape) != (1, 4, 4) or not bool(torch.isfinite(probe).all()):
        raise ValueError(f"{head}: on a zero observation of 4 drones it returns shape {tuple(probe.shape)}"
                         f"{'' if bool(torch.isfinite(probe).all()) else ', not finite'}; expected (1, 4, 4), finite")
    pol.sha256 = got
    return pol


# ---------------------------------------------------------------------- reading an export back

def load_exported_actor(folder):
    """The PyTorch ``Actor`` rebuilt from an export folder's actor.safetensors + policy.json."""
    from safetensors.torch import load_file

    from dualcl.policies.networks import NetworkConfig, load_actor
    folder = Path(folder)
    md = json.loads((folder / META_NAME).read_text())
    # "model": "mlp" (Actor; exports from before the key) or "release" (ReleaseActor)
    actor = load_actor(NetworkConfig.from_export(md["network"]), load_file(str(folder / WEIGHTS_NAME)),
                       md["observation"]["obs_dim"])
    return actor.eval()


def latency(onnx_path, runs: int = 1000, drones: int = 4, threads: int = 1) -> dict:
    """Median and p99 single-step latency (ms) of the mean for ``drones`` observations: onnxruntime
    (CPU, ``threads`` intra-op threads) vs the PyTorch actor rebuilt from the export folder."""
    onnx_path = Path(onnx_path)
    pol = OnnxPolicy(onnx_path, deterministic=True, threads=threads)
    actor = load_exported_actor(onnx_path.parent)
    obs_dim = pol.meta["observation"]["obs_dim"]
    x = torch.randn(drones, obs_dim, generator=torch.Generator().manual_seed(0))
    xn = x.numpy()
    old = torch.get_num_threads()
    torch.set_num_threads(threads)

    def timed(fn) -> dict:
        for _ in range(min(50, runs)):
            fn()
        ts = []
        for _ in range(runs):
            t0 = time.perf_counter()
            fn()
            ts.append((time.perf_counter() - t0) * 1e3)
        ts.sort()
        return {"median_ms": statistics.median(ts), "p99_ms": ts[min(len(ts) - 1, math.ceil(0.99 * len(ts)) - 1)]}

    try:
        with torch.inference_mode():
            res_torch = timed(lambda: actor.mean(x))
        res_ort = timed(lambda: pol.session.run([OUTPUT_NAME], {INPUT_NAME: xn}))
    finally:
        torch.set_num_threads(old)
    return {"drones": drones, "runs": runs, "threads": threads, "onnxruntime": res_ort, "pytorch": res_torch}
