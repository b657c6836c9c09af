"""``python -m lt_sac.train``: train, evaluate and checkpoint a run (or a vmapped sweep of runs).

With no options it trains scenario (a) with the ``fast`` preset. Every run of a sweep (``--seeds``
times every combination of ``--sweep`` values) is one element of a vmapped axis, sharded over all
JAX devices, compiled once. The run folder holds ``config.json``, ``metrics.jsonl`` (a line per
chunk, each metric a list over runs), ``checkpoint.npz`` (the whole training carry, so
``--resume`` continues bit for bit), ``summary.json`` (a final deterministic evaluation),
``episodes.mcap`` (a few recorded evaluation episodes, Foxglove-ready) and ``metrics.mcap``. Bad input exits with status 2 and a
message before anything compiles; a non-finite loss stops the run with status 3, keeping the last
good checkpoint.
"""
from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import math
import os
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

import numpy as np

from lt_sac.config import ALGOS, PRESETS, SWEEPABLE, TrainConfig, make_config
from lt_sac.fusion import TRANSFER_ALGOS, observation_mismatch, pretrained_observation

CACHE_ENV = "LT_SAC_CACHE_DIR"
CHECKPOINT, CONFIG, METRICS, SUMMARY = "checkpoint.npz", "config.json", "metrics.jsonl", "summary.json"
EPISODES, TRAINING_MCAP = "episodes.mcap", "metrics.mcap"


class UsageError(ValueError):
    """Bad input from the command line."""


def _parse_value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _pairs(items: Sequence[str], flag: str) -> dict[str, Any]:
    out = {}
    for item in items:
        if "=" not in item:
            raise UsageError(f"{flag} {item!r} must look like NAME=VALUE")
        name, value = item.split("=", 1)
        out[name.strip()] = _parse_value(value)
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m lt_sac.train", description=__doc__.split("\n")[0])
    p.add_argument("--scenario", help="a-f, random, or several joined by ',' (default a)")
    p.add_argument("--algo", choices=ALGOS, help="algorithm (default sac)")
    p.add_argument("--preset", default="fast", choices=sorted(PRESETS), help="default fast")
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
                   help="call jax.distributed.initialize() first (multi-host sweeps)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def config_from_args(args: argparse.Namespace) -> tuple[TrainConfig, dict[str, list[float]]]:
    """The run's config and sweep from parsed arguments; raises UsageError / ValueError."""
    overrides = _pairs(args.set, "--set")
    flags = {"scenario": args.scenario, "algo": args.algo, "num_envs": args.num_envs,
             "total_steps": args.steps, "episodes": args.episodes, "seeds": args.seeds,
             "seed": args.seed, "pretrained": args.pretrained}
    overrides.update({k: v for k, v in flags.items() if v is not None})
    if "hidden" in overrides:
        overrides["hidden"] = tuple(overrides["hidden"]) if isinstance(overrides["hidden"], list) \
            else (overrides["hidden"],)
    env = _pairs(args.env, "--env")
    env = {k: tuple(v) if isinstance(v, list) else v for k, v in env.items()}
    overrides["env"] = tuple(sorted(env.items()))
    config = make_config(args.preset, **overrides)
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
    return config, sweep


def validate_env(config: TrainConfig) -> None:
    import envs

    fields = {f.name for f in dataclasses.fields(envs.EnvConfig)} - {"scenario"}
    options = config.env_options()
    unknown = sorted(set(options) - fields)
    if unknown:
        raise UsageError(f"unknown env option(s) {unknown}; allowed: {sorted(fields)}")
    envs.EnvConfig(scenario=config.scenario, **options)
    if config.algo in TRANSFER_ALGOS:
        diff = observation_mismatch(pretrained_observation(config.pretrained), options, config.algo)
        if diff:
            raise UsageError(f"--pretrained {config.pretrained} does not fit --algo {config.algo}: "
                             f"observation options differ (pretrained, target): {diff}")


def sweep_runs(config: TrainConfig, sweep: dict[str, list[float]]) -> list[dict[str, Any]]:
    """One dict per run: its seed and its swept values."""
    names = sorted(sweep)
    runs = []
    for combo in itertools.product(*(sweep[n] for n in names)):
        for i in range(config.seeds):
            runs.append({"seed": config.seed + i, **dict(zip(names, combo))})
    return runs


def enable_cache(args: argparse.Namespace) -> None:
    import jax

    if args.no_cache:
        return
    path = args.cache_dir or os.environ.get(CACHE_ENV) or str(Path.home() / ".cache" / "lt_sac" / "jax")
    Path(path).mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)


class Run:
    """The compiled, vmapped, sharded functions of one sweep and its host-side bookkeeping."""

    _last: dict = {}
    """The last run trained in this process, by (config, runs): see ``evaluator``."""

    def __init__(self, config: TrainConfig, runs: list[dict[str, Any]]):
        import jax
        import jax.numpy as jnp
        from jax.sharding import Mesh, NamedSharding, PartitionSpec

        from lt_sac.evaluate import run_trials
        from lt_sac.sac import Hyper
        from lt_sac.trainer import make_trainer

        self.config, self.runs = config, runs
        self.trainer = trainer = make_trainer(config)
        base = config.hyper()
        self.hyper = Hyper(*(jnp.array([r.get(f, float(getattr(base, f))) for r in runs], jnp.float32)
                             for f in SWEEPABLE))
        self.keys = jnp.stack([jax.random.PRNGKey(r["seed"]) for r in runs])
        devices = jax.devices()
        n_dev = math.gcd(len(runs), len(devices))
        sharding = NamedSharding(Mesh(np.array(devices[:n_dev]), ("sweep",)), PartitionSpec("sweep"))
        self.hyper, self.keys = jax.device_put((self.hyper, self.keys), sharding)
        self.sharding = sharding
        self.n_devices = n_dev
        jit = lambda f, **kw: jax.jit(f, in_shardings=sharding, out_shardings=sharding, **kw)
        self.init = jit(jax.vmap(trainer.init))
        self.chunk = jit(jax.vmap(trainer.chunk), donate_argnums=0)
        env_config = getattr(trainer.env, "config", None)
        max_steps = env_config.max_steps if env_config is not None else 1000
        self.dt = env_config.dt if env_config is not None else 1.0

        def evaluate(params, hyper, key):
            return run_trials(trainer.env, trainer.agent.act, params.actor, hyper, key,
                              config.eval_trials, max_steps)

        self._evaluate = jax.jit(jax.vmap(evaluate, in_axes=(0, 0, None)))
        self.template = jax.eval_shape(self.init, self.keys, self.hyper)

    def compile(self, training: bool = True, alongside: Optional[Callable[[], Any]] = None) -> Any:
        """Compile the evaluation (and the training chunk) ahead of time, so that chunk timings
        exclude compiles, from the state's shapes. The compiles run in threads, concurrently with
        each other and with ``alongside()`` (e.g. the init that fills the replay buffer), since XLA
        compiles release the GIL; returns what ``alongside`` returned."""
        import jax

        shaped = jax.tree_util.tree_map(
            lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=self.sharding), self.template)
        jobs = {"_evaluate": lambda: self._evaluate.lower(shaped.params, self.hyper,
                                                          jax.random.PRNGKey(0)).compile()}
        if training:
            jobs["chunk"] = lambda: self.chunk.lower(shaped, self.hyper).compile()
        with ThreadPoolExecutor(len(jobs)) as pool:
            futures = {name: pool.submit(job) for name, job in jobs.items()}
            result = alongside() if alongside is not None else None
            for name, future in futures.items():
                setattr(self, name, future.result())
        return result

    @staticmethod
    def _key(config: TrainConfig, runs: list[dict[str, Any]]) -> str:
        return json.dumps([config.to_dict(), runs], sort_keys=True, default=str)

    def keep(self) -> None:
        """Remember this (compiled) run as the last one trained in this process."""
        Run._last = {self._key(self.config, self.runs): self}

    @classmethod
    def evaluator(cls, config: TrainConfig, runs: list[dict[str, Any]]) -> "Run":
        """A ``Run`` of ``config`` with its evaluation compiled: the one just trained in this
        process when it has the same config and runs (so evaluating a run right after training it
        compiles nothing more), else a new one."""
        run = cls._last.get(cls._key(config, runs))
        if run is None:
            run = cls(config, runs)
            run.compile(training=False)
        return run

    def evaluate(self, state, key_int: int) -> dict[str, np.ndarray]:
        """Deterministic-policy trials (``config.eval_trials`` per run) with eval key ``key_int``."""
        import jax

        out = self._evaluate(state.params, self.hyper, jax.random.PRNGKey(key_int))
        return to_host(out)


def to_host(tree: Any) -> Any:
    """NumPy copies of a (possibly multi-host sharded) pytree, gathered on every process."""
    import jax

    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        return multihost_utils.process_allgather(tree)
    return jax.tree_util.tree_map(np.asarray, tree)


def eval_summary(result: dict[str, np.ndarray], dt: float) -> dict[str, list]:
    """Per-run success-test statistics, each a list over runs, keys prefixed ``eval_``."""
    from lt_sac.evaluate import summarize_trials

    per_run = [summarize_trials({k: v[i] for k, v in result.items()}, dt)
               for i in range(len(result["outcome"]))]
    out = {}
    for k in per_run[0]:
        if k.endswith("_ci95"):  # flat lists, one number per run, for metrics files and plots
            out[f"eval_{k}_low"] = [r[k][0] for r in per_run]
            out[f"eval_{k}_high"] = [r[k][1] for r in per_run]
        elif k != "trials":
            out[f"eval_{k}"] = [r[k] for r in per_run]
    return out


def _read_metrics(path: Path, before_chunk: int) -> list[dict]:
    if not path.is_file():
        return []
    lines = [json.loads(x) for x in path.read_text().splitlines() if x.strip()]
    return [x for x in lines if x["chunk"] < before_chunk]


def strict_json(obj: Any) -> Any:
    """``obj`` with NaN and infinities as None, so that files are strict JSON."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: strict_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict_json(v) for v in obj]
    return obj


def _write_metrics(path: Path, lines: list[dict]) -> None:
    from lt_sac.checkpoint import write_atomic

    write_atomic(path, "".join(json.dumps(strict_json(x)) + "\n" for x in lines).encode())


def _write_json(path: Path, obj: Any) -> None:
    from lt_sac.checkpoint import write_atomic

    write_atomic(path, (json.dumps(strict_json(obj), indent=2) + "\n").encode())


def train_run(config: TrainConfig, sweep: dict[str, list[float]], run_dir: Path,
              resume: bool = False, progress: bool = True, stop_after: Optional[int] = None) -> dict:
    """Train (or continue) the sweep in ``run_dir`` and return the summary (status 'finished',
    'nan', or 'stopped' when ``stop_after`` chunks ran in this call, as if the process was killed
    right after that checkpoint)."""
    import jax
    from tqdm import tqdm

    from lt_sac.checkpoint import load_checkpoint, save_checkpoint
    from lt_sac.trainer import LOSS_KEYS

    runs = sweep_runs(config, sweep)
    run_dir.mkdir(parents=True, exist_ok=True)
    if not resume:
        _write_json(run_dir / CONFIG, {"config": config.to_dict(), "sweep": sweep, "runs": runs})
    bar = tqdm(total=config.num_chunks * config.steps_per_chunk, unit="step", unit_scale=True,
               disable=not progress, desc="compiling", dynamic_ncols=True)
    run = Run(config, runs)
    training = config.algo != "zero-shot"  # zero-shot: nothing to train, no chunk to compile
    start_chunk, env_steps = 0, config.prefill_iterations * config.num_envs
    if resume:
        state, meta = load_checkpoint(run_dir / CHECKPOINT, run.template)
        # Place the loaded (host) state as the compiled chunk expects it (as run.init places a
        # fresh one and the chunk returns it).
        state = jax.device_put(state, run.sharding)
        start_chunk, env_steps = meta["chunk"], meta["env_steps"]
        run.compile(training)
    else:
        state = run.compile(training, alongside=lambda: jax.block_until_ready(run.init(run.keys,
                                                                                    run.hyper)))
    run.keep()
    lines = _read_metrics(run_dir / METRICS, start_chunk)
    episodes_done = np.sum([x["episodes"] for x in lines], axis=0) if lines else np.zeros(len(runs))
    bar.update(start_chunk * config.steps_per_chunk)
    t_start = time.time()
    status, message = "finished", ""
    first_chunk = start_chunk
    if not training:  # the checkpoint holds the transferred policy
        first_chunk = config.num_chunks
        save_checkpoint(run_dir / CHECKPOINT, to_host(state),
                        {"chunk": first_chunk, "env_steps": env_steps})
    for c in range(first_chunk, config.num_chunks):
        t0 = time.time()
        state, m = run.chunk(state, run.hyper)
        m = to_host(m)
        dt = time.time() - t0
        bad = [k for k in LOSS_KEYS if k in m and not np.isfinite(m[k]).all()]
        if bad:
            status = "nan"
            message = (f"non-finite {', '.join(bad)} in chunk {c} (env steps {env_steps}-"
                       f"{env_steps + config.steps_per_chunk}, runs "
                       f"{np.nonzero(~np.isfinite(m[bad[0]]))[0].tolist()}); stopped, the last good "
                       f"checkpoint is {run_dir / CHECKPOINT} (chunk {c})")
            break
        env_steps += config.steps_per_chunk
        episodes_done = episodes_done + m["episodes"]
        line = {"chunk": c, "env_steps": env_steps,
                "updates": (c + 1) * config.chunk_iterations * config.updates_per_iteration,
                "wall_time": round(time.time() - t_start, 3),
                "env_steps_per_s": round(config.steps_per_chunk * len(runs) / dt, 1),
                "updates_per_s": round(config.chunk_iterations * config.updates_per_iteration
                                       * len(runs) / dt, 1)}
        line.update({k: np.round(v, 6).tolist() for k, v in m.items()})
        eps = np.maximum(m["episodes"], 1)
        line["mean_return"] = (m["return_sum"] / eps).round(4).tolist()
        if config.eval_every and (c + 1) % config.eval_every == 0 and c + 1 < config.num_chunks:
            line.update(eval_summary(run.evaluate(state, 10_000 + c), run.dt))
        lines.append(line)
        _write_metrics(run_dir / METRICS, lines)
        finished = config.episodes is not None and episodes_done.min() >= config.episodes
        if (c + 1) % config.checkpoint_every == 0 or c + 1 == config.num_chunks or finished:
            save_checkpoint(run_dir / CHECKPOINT, to_host(state), {"chunk": c + 1, "env_steps": env_steps})
        recent = lines[-3:]
        succ = sum(np.sum(x.get("success", 0)) for x in recent) / max(
            sum(np.sum(x["episodes"]) for x in recent), 1)
        post = {"ep": int(episodes_done.sum()), "succ": f"{succ:.2f}",
                "ret": f"{float(np.mean(line['mean_return'])):.1f}",
                "sps": f"{line['env_steps_per_s']:.0f}", "ups": f"{line['updates_per_s']:.0f}"}
        if "eval_success" in line:
            post["eval"] = f"{np.mean(line['eval_success']):.2f}"
        bar.set_description("training")
        bar.set_postfix(post, refresh=False)
        bar.update(config.steps_per_chunk)
        if finished:
            break
        if stop_after is not None and c + 1 - start_chunk >= stop_after and c + 1 < config.num_chunks:
            status = "stopped"
            break
    bar.close()
    summary = {"status": status, "message": message, "runs": runs, "env_steps": env_steps,
               "episodes": episodes_done.tolist(), "wall_time": round(time.time() - t_start, 3)}
    if status == "stopped":
        return summary
    if status == "finished":
        summary.update(eval_summary(run.evaluate(state, 99_999), run.dt))
        summary["eval_trials"] = config.eval_trials
        if config.record_episodes:
            from lt_sac.evaluate import record_policy
            from lt_sac.recording import write_training

            record_policy(run.trainer, state.params, run.hyper, run_dir / EPISODES,
                          config.record_episodes)
            write_training(lines, run_dir / TRAINING_MCAP)
    _write_json(run_dir / SUMMARY, summary)
    return summary


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if args.resume:
            run_dir = Path(args.resume)
            if not (run_dir / CONFIG).is_file():
                raise UsageError(f"--resume {run_dir}: no {CONFIG} there; not a run folder")
            if not (run_dir / CHECKPOINT).is_file():
                raise UsageError(f"--resume {run_dir}: no {CHECKPOINT} there; nothing to resume")
            from lt_sac.checkpoint import read_meta

            read_meta(run_dir / CHECKPOINT)
            saved = json.loads((run_dir / CONFIG).read_text())
            config, sweep = TrainConfig.from_dict(saved["config"]), saved["sweep"]
            validate_env(config)
        else:
            config, sweep = config_from_args(args)
            stamp = time.strftime("%Y%m%d-%H%M%S")
            run_dir = Path(args.out or f"runs/{config.scenario.replace(',', '+')}-{config.algo}-{stamp}")
            if (run_dir / CHECKPOINT).exists():
                raise UsageError(f"--out {run_dir} already holds a run; use --resume {run_dir}")
    except (UsageError, ValueError, TypeError) as e:
        parser.error(str(e))
    if args.distributed:
        import jax

        jax.distributed.initialize()
    enable_cache(args)
    summary = train_run(config, sweep, run_dir, resume=bool(args.resume), progress=not args.quiet)
    if summary["status"] != "finished":
        print(f"lt_sac.train: {summary['message']}", file=sys.stderr)
        return 3
    ok = summary.get("eval_success", [])
    print(f"run folder: {run_dir}\neval success per run ({config.eval_trials} trials): "
          f"{', '.join(f'{x:.2f}' for x in ok)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
