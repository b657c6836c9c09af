"""``python -m lt_sac.export RUN_DIR [--run I] --out policy.npz``: a trained policy as a file that
the NumPy-only ``lt_sac.controller`` (and the ROS node ``lt_sac.ros.controller``) runs without JAX.

The file (format and fields: ``lt_sac.controller``) holds the deterministic policy of run ``I`` of
the sweep in ``RUN_DIR`` (the actor, or with ``policy_average`` its running average, as the run's
evaluation acts: ``lt_sac.trainer.policy_params``), whatever its algorithm: plain SAC / L-SAC /
FT-SAC / F-SAC (one actor), T-SAC / LT-SAC (FPTM: the frozen source actor of the
``--pretrained`` run, the new actor and the fusion network w(s) with the run's clamp ``[w_min,
w_max]``), zero-shot (the source with w = 1), residual (source + residual actor); with
everything needed to rebuild the observation from a raw scan: observation mode, the policy's
beam angles, BIOM regions, scan history (the target's and what the source sees of it), the
memories and openings, normalisation statistics when the policy has them, range limits, velocity
scales, goal radius, control period, and the format version. ``--onnx FILE.onnx``
(the ``export`` extra) writes the same network as ONNX, checked with onnxruntime against JAX
(exit 3, nothing written, when they differ by more than 1e-5). Bad input exits with status 2
and a message.
"""
from __future__ import annotations

import argparse
import importlib.util
import io
import json
import sys
import zipfile
from pathlib import Path
from typing import Any, Callable, NamedTuple, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from envs.observation import DYNAMIC_REGIONS, STATIC_REGIONS
from envs.robot import HALF_TRACK
from lt_sac.checkpoint import META as META_KEY, write_atomic
from lt_sac.controller import FORMAT, META, VERSION, parse_policy
from lt_sac.fusion import FUSION_ALGOS
from lt_sac.nn import LN_EPS
from lt_sac.normalize import CLIP, VAR_EPS
from lt_sac.runfolder import CHECKPOINT, load_pretrained, read_config
from lt_sac.trainer import make_trainer, policy_params

RESIDUAL = "residual"
ONNX_TOLERANCE = 1e-5
"""The largest difference allowed between onnxruntime's actions and JAX's."""


def network_arrays(name: str, layers: Sequence[dict]) -> tuple[dict[str, np.ndarray], dict]:
    """The arrays and the ``networks`` entry of the MLP ``layers`` (``lt_sac.nn`` parameters:
    ``w``, ``b``, and the optional ``norm`` marker and first-layer ``input_norm`` statistics)."""
    arrays = {}
    for i, layer in enumerate(layers):
        arrays[f"{name}/{i}/w"] = np.asarray(layer["w"], np.float32)
        arrays[f"{name}/{i}/b"] = np.asarray(layer["b"], np.float32)
    stats = layers[0].get("input_norm")
    if stats is not None:
        arrays[f"{name}/input_mean"] = np.asarray(stats.mean, np.float32)
        arrays[f"{name}/input_var"] = np.asarray(stats.var, np.float32)
    spec = {"layers": len(layers), "layer_norm": ["norm" in layer for layer in layers],
            "input_norm": stats is not None}
    return arrays, spec


def region_edges(env: Any) -> list:
    """The BIOM region edges (degrees) of ``env``'s observation, for the file's readers."""
    cfg = env.config
    if cfg.region_edges is not None:
        return [list(r) for r in cfg.region_edges]
    layout = cfg.regions if cfg.regions != "auto" else ("dynamic" if env.has_movers else "static")
    return [list(r) for r in (STATIC_REGIONS if layout == "static" else DYNAMIC_REGIONS)]


def policy_arrays(env: Any, actor: Sequence[dict], combine: str = "plain",
                  source: Optional[Sequence[dict]] = None, fusion: Optional[Sequence[dict]] = None,
                  fixed_weight: Optional[float] = None, w_min: float = 0.0, w_max: float = 1.0,
                  source_options: Optional[dict] = None,
                  provenance: Optional[dict] = None) -> dict[str, np.ndarray]:
    """The contents of a policy file for networks acting in the ``NavEnv`` ``env``.

    ``actor``, ``source``, ``fusion``: ``lt_sac.nn`` parameters of the policy's own actor, the
    frozen source actor and the fusion network (input statistics and layer normalisation are
    read from them); ``combine`` ``plain``, ``fusion`` or ``residual`` (``lt_sac.controller``);
    ``source_options``: the source run's env options, from which the file records what of the
    observation the source sees (its scans, memories and openings; ``envs.observation``); None:
    every scan and no memory or openings. Raises ValueError (the controller's
    ``PolicyFileError``) when the parts do not form a policy."""
    cfg, observer = env.config, env.observer
    src = source_options or {}
    if cfg.oracle_inputs:
        raise ValueError(f"the policy observes oracle_inputs = {list(cfg.oracle_inputs)}, "
                         f"features of the simulator that no robot's sensors give: a diagnostic "
                         f"run, not exported")
    arrays = {"observation/beam_angles": np.asarray(env.angles[env.sparse], np.float64)}
    networks = {}
    for name, layers in (("actor", actor), ("source", source), ("fusion", fusion)):
        if layers is not None:
            net_arrays, networks[name] = network_arrays(name, layers)
            arrays.update(net_arrays)
    meta = {
        "format": FORMAT, "version": VERSION,
        "policy": {"combine": combine, "fixed_weight": fixed_weight, "w_min": float(w_min),
                   "w_max": float(w_max)},
        "networks": networks,
        "constants": {"ln_eps": LN_EPS, "var_eps": VAR_EPS, "norm_clip": CLIP},
        "observation": {
            "mode": observer.mode, "history": observer.history, "actions": observer.actions,
            "progress": observer.progress, "trail": observer.trail, "openings": observer.openings,
            "source_history": observer.history if source_options is None
            else int(src.get("history") or 1),
            "source_progress": bool(src.get("progress_memory")),
            "source_trail": bool(src.get("trail_memory")),
            "source_openings": bool(src.get("openings")),
            "regions": [np.asarray(r).tolist() for r in observer.regions],
            "region_edges": region_edges(env) if observer.mode == "biom" else None,
            "range_min": cfg.range_min, "range_max": cfg.range_max, "diagonal": env.diagonal,
            "v_max": cfg.v_max, "w_max": cfg.w_max},
        "action": {"v_max": cfg.v_max, "w_max": cfg.w_max,
                   "half_track": HALF_TRACK if cfg.wheel_limited_actions else None},
        "goal_radius": cfg.goal_radius, "dt": cfg.dt,
        "provenance": provenance or {},
    }
    arrays[META] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    parse_policy(arrays, "the exported policy")  # the controller must accept what is written
    return arrays


def _read_checkpoint(path: Path) -> dict[str, np.ndarray]:
    if not path.is_file():
        raise ValueError(f"{path} does not exist: the run has no checkpoint yet")
    try:
        with np.load(path, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        raise ValueError(f"checkpoint {path} is corrupt or unreadable: {e}") from None


def _from_checkpoint(arrays: dict, prefix: str, template: Any, run: int, path: Path) -> Any:
    """The subtree ``prefix`` (e.g. ``.params.actor``) of run ``run``, in ``template``'s
    structure (which carries the networks' markers: ``lt_sac.nn``)."""
    flat, treedef = jax.tree_util.tree_flatten_with_path(template)
    leaves = []
    for p, x in flat:
        name = prefix + jax.tree_util.keystr(p)
        if name not in arrays or arrays[name].shape[1:] != tuple(x.shape):
            raise ValueError(f"checkpoint {path} has no {name} of shape {tuple(x.shape)} per run: "
                             f"it was not written by this run's config")
        leaves.append(arrays[name][run])
    return jax.tree_util.tree_unflatten(treedef, leaves)


def _saved_policy(arrays: dict, template: Any, run: int, path: Path) -> Any:
    """``policy_params`` of run ``run``'s saved state, reading only the leaves it acts with: the
    actor, and with ``policy_average`` its average and the observation statistics (``template``:
    the state's shapes)."""
    read = lambda name, like: _from_checkpoint(arrays, name, like, run, path)
    state = template._replace(params=template.params._replace(
        actor=read(".params.actor", template.params.actor)))
    if state.actor_average is not None:
        state = state._replace(actor_average=read(".actor_average", state.actor_average))
        if state.obs_stats is not None:
            state = state._replace(obs_stats=read(".obs_stats", state.obs_stats))
    return policy_params(state)


class RunPolicy(NamedTuple):
    """A run's exported policy: the policy file's contents, and the same policy in JAX."""

    arrays: dict  # the policy file (lt_sac.controller)
    act: Callable[[jax.Array], jax.Array]  # observations (B, obs_size) -> actions (B, 2)
    obs_size: int


def run_policy(run_dir: str | Path, run_index: int = 0) -> RunPolicy:
    """The policy of run ``run_index`` of the run folder ``run_dir`` (written by ``python -m
    lt_sac.train``): its file contents and its deterministic action in JAX (``Agent.act``, as
    evaluation runs it). Raises ValueError naming the file or value that is wrong."""
    run_dir = Path(run_dir)
    saved = read_config(run_dir)
    config, runs = saved.config, saved.runs
    if not 0 <= run_index < len(runs):
        raise ValueError(f"--run {run_index} is out of range: {run_dir} holds {len(runs)} run(s) "
                         f"(0..{len(runs) - 1})")
    path = run_dir / CHECKPOINT
    arrays = _read_checkpoint(path)
    checkpoint_meta = json.loads(arrays.pop(META_KEY).tobytes().decode()) if META_KEY in arrays else {}
    trainer = make_trainer(config)
    template = jax.eval_shape(trainer.init, jax.random.PRNGKey(0), config.hyper())
    actor = _saved_policy(arrays, template, run_index, path)
    clamp = {k: runs[run_index].get(k, getattr(config, k)) for k in ("w_min", "w_max")}
    hyper = config.hyper()._replace(**{k: jnp.float32(v) for k, v in clamp.items()})
    provenance = {"run_dir": str(run_dir.resolve()), "run": run_index, **runs[run_index],
                  "algo": config.algo, "scenario": config.scenario,
                  "env_options": trainer.config.env_options(), "checkpoint": checkpoint_meta}
    if config.algo not in FUSION_ALGOS + (RESIDUAL,):
        contents = policy_arrays(trainer.env, actor, provenance=provenance)
    else:
        pre = load_pretrained(config.pretrained, config.pretrained_run)
        common = dict(source=pre.actor, source_options=pre.env_options,
                      provenance={**provenance, "pretrained": config.pretrained,
                                  "pretrained_run": config.pretrained_run})
        if config.algo == RESIDUAL:
            contents = policy_arrays(trainer.env, actor, combine="residual", **common)
        elif config.algo == "zero-shot":  # w = 1: the source alone acts (the new actor weighs 0)
            contents = policy_arrays(trainer.env, actor["new"], combine="fusion",
                                     fixed_weight=1.0, **clamp, **common)
        else:
            contents = policy_arrays(trainer.env, actor["new"], combine="fusion",
                                     fusion=actor["fusion"], **clamp, **common)
    return RunPolicy(contents, lambda obs: trainer.agent.act(actor, obs, hyper),
                     int(trainer.env.observation_size))


def onnx_model(policy: RunPolicy, check_batch: int = 1000, seed: int = 0) -> tuple[bytes, float]:
    """The JAX policy as a serialised ONNX model (input ``observation`` (B, obs_size) float32,
    output ``action`` (B, 2); the policy file's metadata, with the beam angles, as the model's
    ``lt_sac_policy`` metadata entry, for C++ and embedded users who rebuild the observation),
    and the largest difference between onnxruntime's actions and JAX's on ``check_batch``
    random observations in [-1.5, 1.5]. Needs the ``export`` extra (jax2onnx, onnxruntime)."""
    # Lazy: the optional export extra, imported only when an ONNX model is asked for.
    import jax2onnx
    import onnxruntime

    model = jax2onnx.to_onnx(policy.act, [("B", policy.obs_size)], model_name="lt_sac_policy",
                             input_names=["observation"], output_names=["action"])
    meta = json.loads(policy.arrays[META].tobytes().decode())
    meta["observation"]["beam_angles"] = policy.arrays["observation/beam_angles"].tolist()
    entry = model.metadata_props.add()
    entry.key, entry.value = "lt_sac_policy", json.dumps(meta)
    data = model.SerializeToString()
    session = onnxruntime.InferenceSession(data, providers=["CPUExecutionProvider"])
    obs = np.random.default_rng(seed).uniform(-1.5, 1.5, (check_batch, policy.obs_size))
    obs = obs.astype(np.float32)
    got = session.run(["action"], {"observation": obs})[0]
    return data, float(np.abs(got - np.asarray(jax.jit(policy.act)(obs))).max())


def write_policy(path: str | Path, arrays: dict[str, np.ndarray]) -> Path:
    """Write a policy file atomically (a killed export leaves no half-written file)."""
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    write_atomic(path, buf.getvalue())
    return Path(path)


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m lt_sac.export", description=__doc__.split("\n")[0])
    p.add_argument("run_dir", metavar="RUN_DIR", help="a run folder of python -m lt_sac.train")
    p.add_argument("--run", type=int, default=0, metavar="I", help="run of the sweep (default 0)")
    p.add_argument("--out", required=True, metavar="FILE.npz", help="the policy file to write")
    p.add_argument("--onnx", metavar="FILE.onnx", help="also the network as ONNX, checked with "
                                                       "onnxruntime (the export extra)")
    args = p.parse_args(argv)
    if not Path(args.run_dir).is_dir():
        p.error(f"run folder {args.run_dir} does not exist")
    for name in ("out", "onnx"):
        path = getattr(args, name)
        if path is not None and not Path(path).parent.is_dir():
            p.error(f"--{name} {path}: folder {Path(path).parent} does not exist")
    if args.onnx and not all(importlib.util.find_spec(m) for m in ("jax2onnx", "onnxruntime")):
        p.error("--onnx needs jax2onnx and onnxruntime: pip install 'lt-sac[export]'")
    try:
        policy = run_policy(args.run_dir, args.run)
    except ValueError as e:
        p.error(str(e))
    if args.onnx:
        model, error = onnx_model(policy)
        if not error <= ONNX_TOLERANCE:
            print(f"lt_sac.export: the ONNX model's actions differ from the policy's by {error:.2e} "
                  f"(> {ONNX_TOLERANCE}); nothing written", file=sys.stderr)
            return 3
        write_atomic(args.onnx, model)
        print(f"onnx: {args.onnx} (onnxruntime agrees with JAX to {error:.1e})")
    arrays = policy.arrays
    write_policy(args.out, arrays)
    meta = json.loads(arrays[META].tobytes().decode())
    obs = meta["observation"]
    print(f"policy: {args.out} ({meta['provenance']['algo']}, {meta['policy']['combine']}, "
          f"{obs['mode']} over {len(arrays['observation/beam_angles'])} beams, history "
          f"{obs['history']}, format version {VERSION})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
