"""The host loop of a training run: compiled chunks, and between them only reporting, evaluation and
checkpoints into the run folder (``lt_sac.runfolder``).

``train_run(config, sweep, run_dir)`` writes ``config.json``, compiles (``lt_sac.sweep.Sweep``),
fills the replay buffers (``init``), then per chunk: runs it, stops on a non-finite loss
(status 'nan', keeping the last good checkpoint), appends a ``metrics.jsonl`` line, evaluates
every ``eval_every`` chunks, checkpoints every ``checkpoint_every`` chunks; at the end a final
evaluation (``summary.json``) and the recordings. Checkpoints are written on a worker thread
(``CheckpointWriter``) while the next chunks run; the summary is written only once the last is on
disk, and every return waits for it. ``resume=True`` continues from the checkpoint:
the state is the whole carry, so the result is bit for bit that of an uninterrupted run. In a
multi-process run every process runs the same loop on its shard of the sweep and only process 0
writes the run folder.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Any, NamedTuple, Optional

import jax
import numpy as np
from tqdm import tqdm

from lt_sac.checkpoint import CheckpointWriter, load_checkpoint
from lt_sac.config import TrainConfig
from lt_sac.evaluation import sweep_summary
from lt_sac.recording.writer import write_training
from lt_sac.rollout import record_rollout
from lt_sac.runfolder import (CHECKPOINT, EPISODES, SUMMARY, TRAINING_MCAP, SavedConfig,
                              read_metrics, write_config, write_json, write_metrics)
from lt_sac.sweep import Sweep, sweep_runs, to_host
from lt_sac.trainer import LOSS_KEYS, TrainState

RECORD_SEED = 777
"""Key of the recorded evaluation episodes (episodes.mcap)."""


class TrainedRun(NamedTuple):
    summary: dict  # what summary.json holds
    sweep: Sweep  # the compiled sweep, reusable for evaluating the same runs
    state: TrainState  # the final training state (sharded over the sweep axis)


def chunk_line(config: TrainConfig, chunk: int, env_steps: int, seconds: float, wall: float,
               metrics: dict[str, np.ndarray], n_runs: int) -> dict[str, Any]:
    """The ``metrics.jsonl`` line of chunk ``chunk`` (``metrics``: the chunk's, one value per run)."""
    line = {"chunk": chunk, "env_steps": env_steps,
            "updates": (chunk + 1) * config.chunk_iterations * config.updates_per_iteration,
            "wall_time": round(wall, 3),
            "env_steps_per_s": round(config.steps_per_chunk * n_runs / seconds, 1),
            "updates_per_s": round(config.chunk_iterations * config.updates_per_iteration
                                   * n_runs / seconds, 1)}
    line.update({k: np.round(v, 6).tolist() for k, v in metrics.items()})
    line["mean_return"] = (metrics["return_sum"] / np.maximum(metrics["episodes"], 1)).round(4).tolist()
    return line


def progress_fields(lines: list[dict], episodes_done: np.ndarray) -> dict[str, str]:
    """The progress bar's fields after the newest line: episodes, rolling success over the last 3
    chunks, mean return, env-steps/s, updates/s and the newest evaluation success."""
    recent, line = lines[-3:], lines[-1]
    succ = sum(np.sum(x.get("success", 0)) for x in recent) / max(
        sum(np.sum(x["episodes"]) for x in recent), 1)
    post = {"ep": int(episodes_done.sum()), "succ": f"{succ:.2f}",
            "ret": f"{float(np.mean(line['mean_return'])):.1f}",
            "sps": f"{line['env_steps_per_s']:.0f}", "ups": f"{line['updates_per_s']:.0f}"}
    if "eval_success" in line:
        post["eval"] = f"{np.mean(line['eval_success']):.2f}"
    return post


def non_finite_message(metrics: dict[str, np.ndarray], chunk: int, env_steps: int,
                       config: TrainConfig, run_dir: Path) -> str:
    """Why a chunk is refused (a non-finite loss), or '' when it is fine."""
    bad = [k for k in LOSS_KEYS if k in metrics and not np.isfinite(metrics[k]).all()]
    if not bad:
        return ""
    runs = np.nonzero(~np.isfinite(metrics[bad[0]]))[0].tolist()
    return (f"non-finite {', '.join(bad)} in chunk {chunk} (env steps {env_steps}-"
            f"{env_steps + config.steps_per_chunk}, runs {runs}); stopped, the last good "
            f"checkpoint is {run_dir / CHECKPOINT} (chunk {chunk})")


def train_run(config: TrainConfig, sweep: dict[str, list[float]], run_dir: Path,
              resume: bool = False, progress: bool = True,
              stop_after: Optional[int] = None) -> TrainedRun:
    """Train (or continue) the sweep in ``run_dir``; the summary's status is 'finished', 'nan', or
    'stopped' when ``stop_after`` chunks ran in this call (as if the process was killed right after
    that checkpoint)."""
    t_call = time.time()
    run_dir = Path(run_dir)
    runs = sweep_runs(config, sweep)
    compiled = Sweep(config, runs)  # first: it sets the CPU device count before JAX starts
    writer = jax.process_index() == 0
    if writer:
        run_dir.mkdir(parents=True, exist_ok=True)
        if not resume:
            write_config(run_dir, SavedConfig(config, sweep, runs))
    bar = tqdm(total=config.num_chunks * config.steps_per_chunk, unit="step", unit_scale=True,
               disable=not (progress and writer), desc="compiling", dynamic_ncols=True)
    training = config.algo != "zero-shot"  # zero-shot: nothing to train, no chunk to compile
    start_chunk, env_steps = 0, config.prefill_iterations * config.num_envs
    if resume:
        host_state, meta = load_checkpoint(run_dir / CHECKPOINT, compiled.template)
        state = compiled.place(host_state)
        start_chunk, env_steps = meta["chunk"], meta["env_steps"]
        compiled.compile(training)
    else:
        state = compiled.compile(training, alongside=compiled.start)

    checkpoints = CheckpointWriter()

    def checkpoint(chunk: int) -> None:
        host_state = to_host(state)  # every process takes part in the gather
        if writer:
            checkpoints.submit(run_dir / CHECKPOINT, host_state,
                               {"chunk": chunk, "env_steps": env_steps})

    startup = round(time.time() - t_call, 3)  # until the first chunk can run
    lines = read_metrics(run_dir, start_chunk)
    episodes_done = np.sum([x["episodes"] for x in lines], axis=0) if lines else np.zeros(len(runs))
    bar.update(start_chunk * config.steps_per_chunk)
    t_start = time.time()
    status, message = "finished", ""
    first_chunk = start_chunk
    if not training:  # the checkpoint holds the transferred policy
        first_chunk = config.num_chunks
        checkpoint(first_chunk)
    for c in range(first_chunk, config.num_chunks):
        t0 = time.time()
        state, m = compiled.chunk(state, compiled.hyper)
        m = to_host(m)
        message = non_finite_message(m, c, env_steps, config, run_dir)
        if message:
            status = "nan"
            break
        env_steps += config.steps_per_chunk
        episodes_done = episodes_done + m["episodes"]
        line = chunk_line(config, c, env_steps, time.time() - t0, time.time() - t_start, m, len(runs))
        if config.eval_every and (c + 1) % config.eval_every == 0 and c + 1 < config.num_chunks:
            line.update(sweep_summary(compiled.evaluate(state, 10_000 + c), compiled.dt))
        lines.append(line)
        if writer:
            write_metrics(run_dir, lines)
        finished = config.episodes is not None and episodes_done.min() >= config.episodes
        if (c + 1) % config.checkpoint_every == 0 or c + 1 == config.num_chunks or finished:
            checkpoint(c + 1)
        bar.set_description("training")
        bar.set_postfix(progress_fields(lines, episodes_done), refresh=False)
        bar.update(config.steps_per_chunk)
        if finished:
            break
        if stop_after is not None and c + 1 - start_chunk >= stop_after and c + 1 < config.num_chunks:
            status = "stopped"
            break
    bar.close()
    summary = {"status": status, "message": message, "runs": runs, "env_steps": env_steps,
               "episodes": episodes_done.tolist(), "wall_time": round(time.time() - t_start, 3),
               "startup_s": startup}
    if status == "stopped":
        checkpoints.wait()
        return TrainedRun(summary, compiled, state)
    if status == "finished":
        summary.update(sweep_summary(compiled.evaluate(state, 99_999), compiled.dt))
        summary["eval_trials"] = config.eval_trials
        summary["compile_s"] = dict(compiled.seconds)
        if config.record_episodes:
            policy = compiled.policy(state, 0)
            if writer:
                record_rollout(compiled.trainer.env, policy, jax.random.PRNGKey(RECORD_SEED),
                               config.record_episodes, run_dir / EPISODES)
                write_training(lines, run_dir / TRAINING_MCAP)
    checkpoints.wait()  # the final evaluation and the recordings ran beside the last write
    if writer:
        write_json(run_dir / SUMMARY, summary)
    return TrainedRun(summary, compiled, state)
