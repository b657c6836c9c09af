"""A run folder: the one place that knows its file names and formats.

``python -m lt_sac.train`` writes, for a sweep of ``R`` runs (``--seeds`` x swept values):

- ``config.json``: ``{"config": TrainConfig.to_dict(), "sweep": {field: [values]}, "runs":
  [{"seed": s, field: value, ...}]}`` (one entry per run, in the order of the vmapped axis);
- ``metrics.jsonl``: one strict-JSON line per compiled chunk, each metric a list over runs;
- ``checkpoint.npz``: the whole training carry (``lt_sac.checkpoint``), with its meta
  ``{"chunk", "env_steps"}``;
- ``summary.json``: ``status`` ('finished', 'nan', 'stopped'), a final evaluation;
- ``episodes.mcap``, ``metrics.mcap``: recordings; ``evaluation.json``: ``lt_sac.evaluate``'s report.

Every file is written atomically (``checkpoint.write_atomic``) and as strict JSON (NaN and
infinities become ``null``), so a killed run leaves complete files only. Reading a file that is
missing or corrupt raises ValueError naming it.
"""
from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any, NamedTuple, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from lt_sac.checkpoint import write_atomic
from lt_sac.config import INHERIT_OBSERVATION, TrainConfig
from lt_sac.fusion import TRANSFER_ALGOS, Pretrained, observation_options
from lt_sac.nn import LayerNorm
from lt_sac.normalize import RunningStats

CONFIG, METRICS, CHECKPOINT, SUMMARY = "config.json", "metrics.jsonl", "checkpoint.npz", "summary.json"
EPISODES, TRAINING_MCAP, EVALUATION = "episodes.mcap", "metrics.mcap", "evaluation.json"


class SavedConfig(NamedTuple):
    """What ``config.json`` holds."""

    config: TrainConfig
    sweep: dict  # {field: [values]}
    runs: list  # [{"seed": int, field: value}], one per run of the vmapped axis


def strict_json(obj: Any) -> Any:
    """``obj`` with NaN and infinities as None (and tuples as lists), so that files are strict JSON."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: strict_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict_json(v) for v in obj]
    return obj


def write_json(path: str | Path, obj: Any) -> None:
    """``obj`` as indented strict JSON at ``path``, atomically."""
    write_atomic(path, (json.dumps(strict_json(obj), indent=2) + "\n").encode())


def read_json(path: str | Path) -> Any:
    """The JSON at ``path``; ValueError naming the file when it is missing or corrupt."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path} does not exist")
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{path} is corrupt: {e}") from None


def write_config(run_dir: Path, saved: SavedConfig) -> None:
    write_json(Path(run_dir) / CONFIG, {"config": saved.config.to_dict(), "sweep": saved.sweep,
                                        "runs": saved.runs})


def read_config(run_dir: str | Path) -> SavedConfig:
    """The config, sweep and runs of ``run_dir``; ValueError naming the file when it is not a run
    folder or its config is corrupt. A transfer config written before ``source_env`` existed gets
    it from its source folder."""
    path = Path(run_dir) / CONFIG
    if not path.is_file():
        raise ValueError(f"{path} does not exist: {run_dir} is not a run folder")
    saved = read_json(path)
    try:
        config = TrainConfig.from_dict(saved["config"])
        sweep, runs = saved["sweep"], saved["runs"]
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{path} is corrupt: {e}") from None
    if config.algo in INHERIT_OBSERVATION and not config.source_env:
        config = with_source(config)
    return SavedConfig(config, sweep, runs)


def with_source(config: TrainConfig) -> TrainConfig:
    """``config`` with ``source_env`` set to its pretrained run's observation options (transfer
    algorithms; other configs unchanged). ValueError when ``pretrained`` is not a finished run
    folder."""
    if config.algo not in TRANSFER_ALGOS:
        return config
    source = Path(config.pretrained)
    for name in (CONFIG, CHECKPOINT):
        if not (source / name).is_file():
            raise ValueError(f"pretrained = {config.pretrained!r} is not a finished run folder: it "
                             f"has no {name}")
    options = observation_options(read_config(source).config.env_options())
    return dataclasses.replace(config, source_env=tuple(sorted(options.items())))


def read_metrics(run_dir: str | Path, before_chunk: Optional[int] = None) -> list[dict]:
    """The lines of ``metrics.jsonl`` (none when the file does not exist: nothing trained), those of
    chunks before ``before_chunk`` when given."""
    path = Path(run_dir) / METRICS
    if not path.is_file():
        return []
    try:
        lines = [json.loads(x) for x in path.read_text().splitlines() if x.strip()]
    except json.JSONDecodeError as e:
        raise ValueError(f"{path} is corrupt: {e}") from None
    return [x for x in lines if before_chunk is None or x["chunk"] < before_chunk]


def write_metrics(run_dir: str | Path, lines: Sequence[dict]) -> None:
    write_atomic(Path(run_dir) / METRICS,
                 "".join(json.dumps(strict_json(x)) + "\n" for x in lines).encode())


def read_summary(run_dir: str | Path) -> Optional[dict]:
    """``summary.json`` of ``run_dir``, or None when the run has not ended."""
    path = Path(run_dir) / SUMMARY
    return read_json(path) if path.is_file() else None


def is_finished(run_dir: str | Path) -> bool:
    summary = read_summary(run_dir)
    return summary is not None and summary.get("status") == "finished"


def training_curve(lines: Sequence[dict], run: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per chunk, (episodes, successes, return sum) of run ``run`` from metrics lines."""
    def column(key):
        return np.array([np.atleast_1d(x.get(key, 0.0))[run] for x in lines], float)

    return column("episodes"), column("success"), column("return_sum")


def load_pretrained(run_dir: str | Path, run_index: int = 0) -> Pretrained:
    """The actor and critics of run ``run_index`` of the sweep saved in ``run_dir``; ValueError
    naming the file when the folder, its config or its checkpoint is missing or unusable.

    The networks come as the source trained them (``lt_sac.nn``): hidden layers marked
    ``LayerNorm`` where its ``layer_norm`` put it, and, when it ran with ``obs_norm``, its
    observation statistics (checkpoint ``.obs_stats.{mean,var,count}``, as saved) as the first
    layer's ``input_norm``, so the frozen source acts on raw observations with its own
    statistics, unchanged. The actor is the one the source's evaluation acted with: its running
    average when it trained with ``policy_average`` (``lt_sac.trainer.policy_params``)."""
    run_dir = Path(run_dir)
    saved = read_config(run_dir)
    if not 0 <= run_index < len(saved.runs):
        raise ValueError(f"pretrained run index {run_index} is out of range; {run_dir} holds "
                         f"{len(saved.runs)} run(s)")
    path = run_dir / CHECKPOINT
    if not path.is_file():
        raise ValueError(f"pretrained run {run_dir}: no {CHECKPOINT} there")
    try:
        with np.load(path) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError, EOFError) as e:
        raise ValueError(f"pretrained checkpoint {path} is corrupt or unreadable: {e}") from None
    config = saved.config

    def array(name: str):
        if name not in arrays:
            raise ValueError(f"pretrained checkpoint {path} has no {name}: not an lt-sac run of "
                             f"its config")
        return jnp.asarray(arrays[name][run_index])

    stats = RunningStats(*(array(f".obs_stats.{k}") for k in RunningStats._fields)) \
        if config.obs_norm else None

    def layers(prefix: str, layer_norm: bool, twins: bool):
        out, i = [], 0
        while f"{prefix}[{i}]['w']" in arrays:
            out.append({k: array(f"{prefix}[{i}]['{k}']") for k in ("w", "b")})
            i += 1
        if not out:
            raise ValueError(f"pretrained checkpoint {path} has no {prefix}: not an lt-sac run")
        for layer in out[:-1] if layer_norm else ():
            layer["norm"] = LayerNorm()
        if stats is not None:
            out[0]["input_norm"] = jax.tree_util.tree_map(
                lambda x: jnp.stack([x, x]), stats) if twins else stats
        return out

    return Pretrained(str(run_dir), config.env_options(), tuple(config.hidden),
                      layers(".actor_average" if config.policy_average else ".params.actor",
                             config.actor_layer_norm, False),
                      layers(".params.critic", config.critic_layer_norm, True))
