"""``python -m lt_sac.train``: train, evaluate and checkpoint a run (or a vmapped sweep of runs).

With no options it trains scenario (a) with the ``prioritised`` preset (README, "Presets"). Every run of
a sweep (``--seeds`` times every combination of ``--sweep`` values) is one element of a vmapped
axis, sharded over all JAX devices, compiled once. The run folder holds ``config.json``,
``metrics.jsonl`` (a line per chunk, each metric a list over runs), ``checkpoint.npz`` (the whole
training carry, so ``--resume`` continues bit for bit), ``summary.json`` (a final deterministic
evaluation), ``episodes.mcap`` (a few recorded evaluation episodes, Foxglove-ready) and
``metrics.mcap``. Bad input exits with status 2 and a message before anything compiles; a non-finite
loss stops the run with status 3, keeping the last good checkpoint.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path
from typing import Any, Optional, Sequence

import jax

import envs
from lt_sac.checkpoint import read_meta
from lt_sac.cli_options import UsageError, option_pairs
from lt_sac.config import ALGOS, PRESETS, SWEEPABLE, TrainConfig, make_config
from lt_sac.fusion import TRANSFER_ALGOS, observation_mismatch, observation_options
from lt_sac.runfolder import CHECKPOINT, CONFIG, read_config, with_source
from lt_sac.sweep import CACHE_ENV, enable_cache, sweep_runs
from lt_sac.training_loop import train_run

CLI_DEFAULTS = {"quick_compile": ("init",)}
"""[M] Fields the CLI sets where ``make_config`` keeps its own default (``--set`` overrides them):
init compiled at XLA's optimisation level 0, so a cold start reaches its first chunk sooner (it
runs once; README, "Presets")."""
DISTRIBUTED_ENV = {"coordinator": "JAX_COORDINATOR_ADDRESS", "num_processes": "JAX_NUM_PROCESSES",
                   "process_id": "JAX_PROCESS_ID"}
"""Environment variables read when the matching flag is absent (jax itself reads only the first)."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m lt_sac.train", description=__doc__.split("\n")[0])
    p.add_argument("--scenario", help="a-f, random, or several joined by ',' (default a)")
    p.add_argument("--algo", choices=ALGOS, help="algorithm (default sac)")
    p.add_argument("--preset", default="prioritised", choices=sorted(PRESETS),
                   help="default prioritised (README, Presets)")
    p.add_argument("--pretrained", metavar="RUN_DIR", help="source run of a transfer algorithm")
    p.add_argument("--num-envs", type=int, help="envs stepped together")
    p.add_argument("--steps", type=int, help="total env steps over all envs")
    p.add_argument("--episodes", type=int, help="stop after this many training episodes")
    p.add_argument("--seeds", type=int, help="independent runs vmapped in one compile")
    p.add_argument("--seed", type=int, help="first seed")
    p.add_argument("--sweep", action="append", default=[], metavar="FIELD=V1,V2",
                   help=f"vmap over values of a numeric field ({', '.join(SWEEPABLE)})")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="override any TrainConfig field (JSON values)")
    p.add_argument("--env", action="append", default=[], metavar="OPTION=VALUE",
                   help="env option (envs.EnvConfig field, JSON values)")
    p.add_argument("--out", help="run folder (default runs/<scenario>-<algo>-<time>)")
    p.add_argument("--resume", metavar="RUN_DIR", help="continue the run in RUN_DIR")
    p.add_argument("--cache-dir", help=f"JAX compilation cache (default ${CACHE_ENV} or "
                                       "~/.cache/lt_sac/jax)")
    p.add_argument("--no-cache", action="store_true", help="disable the compilation cache")
    p.add_argument("--distributed", action="store_true",
                   help="join a multi-process JAX cluster first (jax.distributed.initialize): with "
                        "--coordinator/--num-processes/--process-id (or their JAX_* variables), "
                        "else jax's own cluster detection (Slurm, Open MPI)")
    p.add_argument("--coordinator", metavar="HOST:PORT",
                   help=f"address of process 0 (default ${DISTRIBUTED_ENV['coordinator']})")
    p.add_argument("--num-processes", type=int, metavar="N",
                   help=f"processes in the cluster (default ${DISTRIBUTED_ENV['num_processes']})")
    p.add_argument("--process-id", type=int, metavar="I",
                   help=f"this process, 0..N-1 (default ${DISTRIBUTED_ENV['process_id']})")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def config_from_args(args: argparse.Namespace) -> tuple[TrainConfig, dict[str, list[float]]]:
    """The run's config and sweep from parsed arguments; raises UsageError / ValueError."""
    overrides = {**CLI_DEFAULTS, **option_pairs(args.set, "--set")}
    flags = {"scenario": args.scenario, "algo": args.algo, "num_envs": args.num_envs,
             "total_steps": args.steps, "episodes": args.episodes, "seeds": args.seeds,
             "seed": args.seed, "pretrained": args.pretrained}
    overrides.update({k: v for k, v in flags.items() if v is not None})
    if "hidden" in overrides:
        hidden = overrides["hidden"]
        overrides["hidden"] = tuple(hidden) if isinstance(hidden, tuple) else (hidden,)
    env = option_pairs(args.env, "--env")
    overrides["env"] = tuple(sorted(env.items()))
    config = with_source(make_config(args.preset, **overrides))
    sweep = {}
    for item in args.sweep:
        name, _, values = item.partition("=")
        if name not in SWEEPABLE:
            raise UsageError(f"--sweep field {name!r} cannot be swept; allowed: {', '.join(SWEEPABLE)}")
        try:
            sweep[name] = [float(v) for v in values.split(",")]
        except ValueError:
            raise UsageError(f"--sweep {item!r}: values must be numbers separated by ','") from None
        for v in sweep[name]:
            dataclasses.replace(config, **{name: v})  # validates each value
    validate_env(config)
    runs = len(sweep_runs(config, sweep))
    if config.cpu_devices is not None and runs % config.cpu_devices:
        raise UsageError(f"cpu_devices = {config.cpu_devices} must divide the sweep's {runs} "
                         "run(s) (seeds x swept values), so that every device holds as many")
    return config, sweep


def validate_env(config: TrainConfig) -> None:
    """Raise UsageError / ValueError when the config's env options are unknown or invalid, or its
    pretrained run does not fit the algorithm."""
    fields = {f.name for f in dataclasses.fields(envs.EnvConfig)} - {"scenario"}
    options = config.env_options()
    unknown = sorted(set(options) - fields)
    if unknown:
        raise UsageError(f"unknown env option(s) {unknown}; allowed: {sorted(fields)}")
    envs.EnvConfig(scenario=config.scenario, **options)
    if config.algo in TRANSFER_ALGOS:
        source = observation_options(read_config(config.pretrained).config.env_options())
        diff = observation_mismatch(source, options, config.algo)
        if diff:
            raise UsageError(f"--pretrained {config.pretrained} does not fit --algo {config.algo}: "
                             f"observation options differ (pretrained, target): {diff}")


def distributed_options(args: argparse.Namespace) -> dict[str, Any]:
    """Keyword arguments of ``jax.distributed.initialize`` from the flags (or their environment
    variables): all three, or none (jax then detects the cluster); UsageError otherwise."""
    given = {}
    for name, variable in DISTRIBUTED_ENV.items():
        value = getattr(args, name)
        if value is None and os.environ.get(variable):
            value = os.environ[variable]
        if value is not None:
            given[name] = value
    if not given:
        return {}
    missing = [f"--{n.replace('_', '-')}" for n in DISTRIBUTED_ENV if n not in given]
    if missing:
        raise UsageError(f"--distributed with {', '.join(f'--{n}'.replace('_', '-') for n in given)} "
                         f"needs {', '.join(missing)} too (or their variables "
                         f"{', '.join(DISTRIBUTED_ENV.values())}); give all three or none")
    try:
        n, i = int(given["num_processes"]), int(given["process_id"])
    except ValueError:
        raise UsageError(f"--num-processes {given['num_processes']!r} and --process-id "
                         f"{given['process_id']!r} must be integers") from None
    if n < 1 or not 0 <= i < n:
        raise UsageError(f"--num-processes {n} must be >= 1 and --process-id {i} in [0, {n - 1}]")
    if ":" not in str(given["coordinator"]):
        raise UsageError(f"--coordinator {given['coordinator']!r} must look like HOST:PORT")
    return {"coordinator_address": str(given["coordinator"]), "num_processes": n, "process_id": i}


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        cluster = distributed_options(args) if args.distributed else None
        if not args.distributed and any(getattr(args, n) is not None for n in DISTRIBUTED_ENV):
            raise UsageError("--coordinator, --num-processes and --process-id need --distributed")
        if args.resume:
            run_dir = Path(args.resume)
            if not (run_dir / CONFIG).is_file():
                raise UsageError(f"--resume {run_dir}: no {CONFIG} there; not a run folder")
            if not (run_dir / CHECKPOINT).is_file():
                raise UsageError(f"--resume {run_dir}: no {CHECKPOINT} there; nothing to resume")
            read_meta(run_dir / CHECKPOINT)
            saved = read_config(run_dir)
            config, sweep = saved.config, saved.sweep
            validate_env(config)
        else:
            config, sweep = config_from_args(args)
            stamp = time.strftime("%Y%m%d-%H%M%S")
            run_dir = Path(args.out or f"runs/{config.scenario.replace(',', '+')}-{config.algo}-{stamp}")
            if (run_dir / CHECKPOINT).exists():
                raise UsageError(f"--out {run_dir} already holds a run; use --resume {run_dir}")
    except (UsageError, ValueError, TypeError) as e:
        parser.error(str(e))
    if cluster is not None:
        jax.distributed.initialize(**cluster)
    if not args.no_cache:
        enable_cache(args.cache_dir)
    summary = train_run(config, sweep, run_dir, resume=bool(args.resume),
                        progress=not args.quiet).summary
    if summary["status"] != "finished":
        print(f"lt_sac.train: {summary['message']}", file=sys.stderr)
        return 3
    if jax.process_index() == 0:
        ok = summary.get("eval_success", [])
        print(f"run folder: {run_dir}\neval success per run ({config.eval_trials} trials): "
              f"{', '.join(f'{x:.2f}' for x in ok)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
