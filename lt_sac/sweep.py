"""The compiled sweep: every run of a sweep (seeds x swept values) as one vmapped axis, sharded over
all JAX devices (of every process), its training chunk and its evaluation compiled once.

``Sweep(config, runs)`` builds the keys (``PRNGKey(seed)`` per run) and the traced hyperparameters
(``sac.Hyper``, one row per run), places them on a 1-D device mesh named ``sweep`` (the largest
number of devices that divides the runs; ``TrainConfig.cpu_devices`` splits a CPU into several),
and jits ``vmap(trainer.init)``, ``vmap(trainer.chunk)`` (donating the state) and the
deterministic evaluation ``vmap(run_trials)``.

What is compiled before the first env step: ``init`` (networks, envs, the prefill scan) and the
chunk, concurrently (XLA compiles release the GIL); the evaluation compiles in the background
while the first chunks train and is waited for at its first use (``evaluate``). Each is compiled
ahead of time with its ``compile_options``: XLA's backend optimisation level 0 for the programs
that ``TrainConfig.quick_compile`` names, else the process's defaults (``XLA_FLAGS``).
"""
from __future__ import annotations

import itertools
import math
import os
import time
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any, Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from lt_sac.config import SWEEPABLE, TrainConfig
from lt_sac.rollout import Policy, default_max_steps, run_trials
from lt_sac.sac import Hyper
from lt_sac.trainer import TrainState, make_trainer, policy_params

QUICK_OPTIONS = {"xla_backend_optimization_level": 0}
"""XLA compile options of a program named in ``TrainConfig.quick_compile``."""
CACHE_ENV = "LT_SAC_CACHE_DIR"
DEFAULT_CACHE = Path.home() / ".cache" / "lt_sac" / "jax"


def sweep_runs(config: TrainConfig, sweep: dict[str, list[float]]) -> list[dict[str, Any]]:
    """One dict per run: its seed and its swept values (every combination, ``config.seeds``
    seeds each)."""
    names = sorted(sweep)
    runs = []
    for combo in itertools.product(*(sweep[n] for n in names)):
        for i in range(config.seeds):
            runs.append({"seed": config.seed + i, **dict(zip(names, combo))})
    return runs


def enable_cache(path: Optional[str] = None) -> Path:
    """Turn on JAX's persistent compilation cache in ``path`` (default ``$LT_SAC_CACHE_DIR`` or
    ``~/.cache/lt_sac/jax``), caching every compile however quick; returns the folder."""
    folder = Path(path or os.environ.get(CACHE_ENV) or DEFAULT_CACHE)
    folder.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    return folder


def use_cpu_devices(count: Optional[int]) -> None:
    """Split the host CPU into ``count`` JAX devices (``jax_num_cpu_devices``; None: leave JAX's
    own count). Effective only before JAX's first operation; afterwards it checks that JAX
    started with ``count`` CPU devices and raises ValueError if not."""
    if count is None:
        return
    try:
        jax.config.update("jax_num_cpu_devices", count)
    except RuntimeError:  # the backends have started: the count is fixed for this process
        started = len(jax.devices("cpu"))
        if started != count:
            raise ValueError(f"cpu_devices = {count}, but JAX has started with {started} CPU "
                             "device(s): set it before JAX's first operation") from None


def to_host(tree: Any) -> Any:
    """NumPy copies of a (possibly multi-process sharded) pytree, gathered on every process."""
    if jax.process_count() > 1:
        return multihost_utils.process_allgather(tree, tiled=True)
    return jax.tree_util.tree_map(np.asarray, tree)


class Sweep:
    """The compiled, vmapped, sharded functions of one sweep."""

    def __init__(self, config: TrainConfig, runs: list[dict[str, Any]]):
        use_cpu_devices(config.cpu_devices)
        self.config, self.runs = config, runs
        self.trainer = trainer = make_trainer(config)
        base = config.hyper()
        hyper = Hyper(*(np.array([r.get(f, float(getattr(base, f))) for r in runs], np.float32)
                        for f in SWEEPABLE))
        keys = np.stack([np.asarray(jax.random.PRNGKey(r["seed"])) for r in runs])
        devices = jax.devices()
        n_dev = math.gcd(len(runs), len(devices))
        self.sharding = NamedSharding(Mesh(np.array(devices[:n_dev]), ("sweep",)),
                                      PartitionSpec("sweep"))
        self.n_devices = n_dev
        self.hyper, self.keys = (self.place(x) for x in (hyper, keys))
        jit = lambda f, **kw: jax.jit(f, in_shardings=self.sharding, out_shardings=self.sharding, **kw)
        self.max_steps = default_max_steps(trainer.env)
        env_config = getattr(trainer.env, "config", None)
        self.dt = env_config.dt if env_config is not None else 1.0

        def evaluate(policy, hyper, key):
            return run_trials(trainer.env, Policy(trainer.act, policy, hyper), key,
                              trials=config.eval_trials, max_steps=self.max_steps)

        self.jitted = {"init": jit(jax.vmap(trainer.init)),
                       "chunk": jit(jax.vmap(trainer.chunk), donate_argnums=0),
                       "evaluation": jax.jit(jax.vmap(evaluate, in_axes=(0, 0, None)))}
        """Each of ``config.PROGRAMS``, jitted (compiled by ``compile_program``)."""
        self.chunk: Any = self.jitted["chunk"]
        """The training chunk: jitted, and compiled ahead of time once ``compile`` has run."""
        self._evaluate_compiled: Optional[Future] = None
        self.seconds: dict[str, float] = {}
        """Wall-clock seconds of each ahead-of-time step: ``chunk`` and ``evaluation`` (compiles)
        and ``alongside`` (``compile``'s companion, e.g. init: its compile and the prefill)."""
        self.template = jax.eval_shape(self.jitted["init"], self.keys, self.hyper)

    def place(self, tree: Any) -> Any:
        """``tree`` (host arrays with a leading axis over runs, the same on every process) placed
        as the compiled functions expect it: split over the mesh."""
        def put(x):
            x = np.asarray(x)
            return jax.make_array_from_callback(x.shape, self.sharding, lambda index: x[index])

        return jax.tree_util.tree_map(put, tree)

    def compile_options(self, program: str) -> dict[str, Any]:
        """XLA compile options of ``program`` (one of ``config.PROGRAMS``)."""
        return dict(QUICK_OPTIONS) if program in self.config.quick_compile else {}

    def lower(self, program: str) -> jax.stages.Lowered:
        """``program`` (one of ``config.PROGRAMS``) lowered for this sweep's shapes."""
        if program == "init":
            return self.jitted[program].lower(self.keys, self.hyper)
        if program == "chunk":
            return self.jitted[program].lower(self.shaped(), self.hyper)
        return self.jitted[program].lower(policy_params(self.shaped()), self.hyper,
                                          jax.random.PRNGKey(0))

    def compile_program(self, program: str) -> jax.stages.Compiled:
        """``program`` compiled ahead of time with its ``compile_options``."""
        return self.lower(program).compile(self.compile_options(program))

    def shaped(self) -> Any:
        """The state's shapes and shardings, for ahead-of-time compiles."""
        return jax.tree_util.tree_map(
            lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=self.sharding), self.template)

    def compile(self, training: bool = True, alongside: Optional[Callable[[], Any]] = None) -> Any:
        """Compile the training chunk (when ``training``) ahead of time, concurrently with
        ``alongside()`` (e.g. the init that fills the replay buffer), and start compiling the
        evaluation in the background, to be waited for at its first use; returns what
        ``alongside`` returned."""
        def timed(name: str, job: Callable[[], Any]) -> Callable[[], Any]:
            def run():
                t0 = time.perf_counter()
                out = job()
                self.seconds[name] = round(time.perf_counter() - t0, 3)
                return out
            return run

        pool = ThreadPoolExecutor(2)
        self._evaluate_compiled = pool.submit(timed("evaluation",
                                                    lambda: self.compile_program("evaluation")))
        chunk = pool.submit(timed("chunk", lambda: self.compile_program("chunk"))) \
            if training else None
        result = timed("alongside", alongside)() if alongside is not None else None
        if chunk is not None:
            self.chunk = chunk.result()
        pool.shutdown(wait=False)
        return result

    def start(self) -> TrainState:
        """A fresh training state of every run (compiles init)."""
        return jax.block_until_ready(self.compile_program("init")(self.keys, self.hyper))

    def evaluate(self, state: TrainState, key_int: int) -> dict[str, np.ndarray]:
        """Deterministic-policy trials (``config.eval_trials`` per run, leading axis over runs) with
        evaluation key ``PRNGKey(key_int)``, on the host."""
        if self._evaluate_compiled is None:
            self.compile(training=False)
        evaluate = self._evaluate_compiled.result()
        return to_host(evaluate(policy_params(state), self.hyper, jax.random.PRNGKey(key_int)))

    def policy(self, state: TrainState, run_index: int = 0) -> Policy:
        """The deterministic policy of run ``run_index``, unbatched, on the host's default device."""
        pick = lambda tree: jax.tree_util.tree_map(lambda x: jnp.asarray(to_host(x)[run_index]), tree)
        return Policy(self.trainer.act, pick(policy_params(state)), pick(self.hyper))

    def matches(self, config: TrainConfig, runs: list[dict[str, Any]]) -> bool:
        """Whether this sweep was compiled for ``config`` and ``runs`` (so it can evaluate them)."""
        return self.config == config and self.runs == runs
