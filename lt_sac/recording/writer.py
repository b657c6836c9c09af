"""Writing MCAP recordings that open in Foxglove and read back with ``lt_sac.recording.read``.

Topics of a rollout recording (``McapRecorder``), one message each per recorded step:

- ``/tf`` ``foxglove.FrameTransform``: parent ``world`` -> child ``base_link``, the robot's pose.
- ``/scan`` ``foxglove.LaserScan``: the full-resolution scan (``env.telemetry(state)["ranges"]``)
  in ``base_link``, ``start_angle``/``end_angle`` the first and last beam angle of the env;
  ``intensities`` 1 for a return, 0 for a beam with no return (its range reads ``range_max``).
- ``/scene`` ``foxglove.SceneUpdate``: a ``deletions`` ALL at the step's time, then every entity
  (``messages.scene_update``). The whole scene is published every step so that seeking anywhere
  in Foxglove shows it.
- ``/trajectory`` ``foxglove.PosesInFrame``: the episode's path so far (in ``world``).
- ``/metrics`` ``lt_sac.StepMetrics``: flat numbers per step (``reward``, the env's metrics such as
  ``reward_<term>``, ``distance``; ``done``, ``outcome``, ``success``, ``episode_return``,
  ``episode_length``; ``step``, ``episode``, ``episode_step``).

What a step is: record ``k`` is the state the policy acted in at rollout step ``k`` (its
telemetry: pose, scan, movers, goal) together with the transition that action caused (reward,
reward terms, and on the episode's last transition ``done = 1`` with the outcome, return and
length). An episode of length ``L`` is thus ``L`` records, from its first state to the last state
before its end (the env auto-resets, so the terminal pose is never observable).

Time: sim time in nanoseconds, ``k * dt`` over the whole recording (``k`` counts steps over all its
episodes, so time is monotonic), used for log time, publish time and each message's
``timestamp``. Training metrics (``TrainingRecorder``, topic ``/training``) use env-step based
time by default (``env_steps * ns_per_step``), or the line's ``wall_time``.

Crash safety: ``flush()`` closes the chunk in progress and writes it out; the recorders flush
every ``flush_every`` steps, at every episode end and when ``chunk_bytes`` of messages are
pending, always between steps. A writer killed before ``finish()`` leaves a file (no summary)
that ``read`` reads up to its last flush; ``finish()`` (or leaving the ``with`` block) writes the
summary and index, making a regular indexed MCAP file.
"""
from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any, Mapping, Optional, Sequence, Union

import numpy as np
from mcap.writer import CompressionType, Writer

from lt_sac.recording.messages import (NO_RETURN_INTENSITY, NS, ROBOT_FRAME, SUCCESS_OUTCOME, TOPICS,
                                       WORLD_FRAME, dt_ns, dumps, frame_transform, json_number, laser_scan,
                                       pose, schema_text, scene_update, stamp)

PathLike = Union[str, "os.PathLike[str]"]


class _McapFile:
    """An MCAP file being written: lazily registered JSON channels, step-aligned chunks."""

    def __init__(self, path: PathLike, *, chunk_bytes: int = 1 << 20, fsync: bool = False,
                 metadata: Optional[Mapping[str, Any]] = None):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.chunk_bytes = int(chunk_bytes)
        self.fsync = fsync
        self._file = open(self.path, "wb")
        # Chunks are closed by flush() only (between steps), never mid-step by the writer.
        self._writer = Writer(self._file, chunk_size=1 << 62, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="lt_sac.recording")
        if metadata:
            self._writer.add_metadata("lt_sac", {str(k): str(v) for k, v in metadata.items()})
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence: dict[str, int] = {}
        self._pending = 0
        self.closed = False

    def _channel(self, topic: str, schema: str) -> int:
        if topic not in self._channels:
            if schema not in self._schemas:
                self._schemas[schema] = self._writer.register_schema(schema, "jsonschema",
                                                                     schema_text(schema))
            self._channels[topic] = self._writer.register_channel(topic, "json", self._schemas[schema])
            self._sequence[topic] = 0
        return self._channels[topic]

    def _write(self, topic: str, time_ns: int, msg: Union[dict, bytes], schema: Optional[str] = None):
        if self.closed:
            raise ValueError(f"{self.path}: recording already finished")
        data = msg if isinstance(msg, bytes) else dumps(msg)
        channel = self._channel(topic, schema or TOPICS[topic])
        self._writer.add_message(channel, log_time=int(time_ns), data=data,
                                 publish_time=int(time_ns), sequence=self._sequence[topic])
        self._sequence[topic] += 1
        self._pending += len(data)

    def flush(self) -> None:
        """Close the chunk in progress and write it out: a process killed after this leaves a file
        that ``read`` reads up to here."""
        if self.closed:
            return
        self._writer.flush()
        self._file.flush()
        if self.fsync:
            os.fsync(self._file.fileno())
        self._pending = 0

    def _maybe_flush(self, force: bool) -> None:
        if force or self._pending >= self.chunk_bytes:
            self.flush()

    def finish(self) -> None:
        """Write the last chunk, the summary and the index, and close the file (idempotent)."""
        if self.closed:
            return
        self._writer.finish()
        self._file.flush()
        if self.fsync:
            os.fsync(self._file.fileno())
        self._file.close()
        self.closed = True

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.finish()


class McapRecorder(_McapFile):
    """Writes a rollout step by step (topics ``/tf``, ``/scan``, ``/scene``, ``/trajectory``,
    ``/metrics``; see the module docstring). ``McapRecorder.for_env(env, path)`` takes ``dt``,
    beam angles, arena and radii from a ``NavEnv``.

    ``flush_every`` steps (and at every episode end when ``flush_on_done``, and when
    ``chunk_bytes`` of messages are pending) the chunk is closed and written out."""

    def __init__(self, path: PathLike, dt: float, *, angles: Optional[Sequence[float]] = None,
                 arena_half: float = 3.0, robot_radius: float = 0.105, goal_radius: float = 0.2,
                 range_max: float = 3.5, flush_every: int = 100, flush_on_done: bool = True, chunk_bytes: int = 1 << 20,
                 fsync: bool = False, metadata: Optional[Mapping[str, Any]] = None):
        if not dt > 0:
            raise ValueError(f"dt = {dt} must be > 0")
        if flush_every < 1:
            raise ValueError(f"flush_every = {flush_every} must be >= 1")
        meta = {"dt": dt, "world_frame": WORLD_FRAME, "robot_frame": ROBOT_FRAME,
                "range_max": range_max,
                "scan_intensities": f"1 = a return, {NO_RETURN_INTENSITY:g} = no return within "
                                    f"range_max (its range reads range_max)"}
        meta.update(metadata or {})
        super().__init__(path, chunk_bytes=chunk_bytes, fsync=fsync, metadata=meta)
        self.dt = float(dt)
        self.step_ns = dt_ns(dt)
        self.angles = None if angles is None else np.asarray(angles, np.float64)
        self.arena_half = float(arena_half)
        self.robot_radius = float(robot_radius)
        self.goal_radius = float(goal_radius)
        self.range_max = float(range_max)
        self.flush_every = int(flush_every)
        self.flush_on_done = flush_on_done
        self.steps = 0  # records written
        self.episode = 0  # index of the episode being recorded
        self._prev_done = False
        self._return = 0.0
        self._length = 0
        self._path: list[str] = []  # JSON of this episode's poses so far

    @classmethod
    def for_env(cls, env: Any, path: PathLike, **options: Any) -> "McapRecorder":
        """A recorder for ``env`` (a ``NavEnv``); ``options`` override the keyword arguments."""
        cfg = env.config
        defaults = dict(angles=np.asarray(env.angles),
                        arena_half=float(np.asarray(env.scenes.half).ravel()[0]),
                        robot_radius=cfg.robot_radius, goal_radius=cfg.goal_radius,
                        range_max=cfg.range_max,
                        metadata={"scenario": cfg.scenario, "n_beams": cfg.n_beams})
        defaults.update(options)
        return cls(path, cfg.dt, **defaults)

    def add_step(self, telemetry: Mapping[str, Any], metrics: Optional[Mapping[str, Any]] = None,
                 info: Optional[Mapping[str, Any]] = None, reward: Optional[float] = None,
                 done: Optional[bool] = None, *, time_ns: Optional[int] = None) -> int:
        """Record one step: ``telemetry`` of the state acted in (``NavEnv.telemetry``, unbatched;
        needs ``pose``, optional ``ranges``, ``angles``, ``goal``, ``circles``/``boxes``/``movers``
        with their ``*_active`` masks, ``step``), and the transition's ``metrics``
        (``state.metrics`` of the next state), ``info`` (its ``outcome``, ``episode_return``,
        ``episode_length``), ``reward`` and ``done``. ``done`` defaults to ``info["outcome"] != 0``;
        ``time_ns`` to ``steps * dt``. Returns the step's time (ns)."""
        tel = {k: np.asarray(v) for k, v in telemetry.items()}
        metrics = {k: np.asarray(v) for k, v in (metrics or {}).items()}
        info = {k: np.asarray(v) for k, v in (info or {}).items()}
        t = self.steps * self.step_ns if time_ns is None else int(time_ns)
        if t < 0:
            raise ValueError(f"time_ns = {t} must be >= 0")
        episode_step = int(tel["step"]) if "step" in tel else self._length
        if self.steps > 0 and (self._prev_done or ("step" in tel and episode_step == 0)):
            self.episode += 1
            self._path, self._return, self._length = [], 0.0, 0
        x, y, yaw = (float(v) for v in np.asarray(tel["pose"], np.float64)[:3])

        self._write("/tf", t, frame_transform(t, x, y, yaw))
        if "ranges" in tel:
            ranges = np.asarray(tel["ranges"], np.float64).ravel()
            self._write("/scan", t, laser_scan(t, ranges, self._angles(tel, len(ranges)),
                                               self.range_max))
        self._write("/scene", t, scene_update(t, tel, self.arena_half, self.robot_radius,
                                              self.goal_radius))
        self._path.append(json.dumps(pose(x, y, 0.0, yaw), separators=(",", ":")))
        head = json.dumps({"timestamp": stamp(t), "frame_id": WORLD_FRAME}, separators=(",", ":"))
        self._write("/trajectory", t, (head[:-1] + ',"poses":[' + ",".join(self._path) + "]}").encode())

        if reward is None:
            terms = [v for k, v in metrics.items() if k.startswith("reward_")]
            reward = float(sum(terms)) if terms else float("nan")
        outcome = int(info["outcome"]) if "outcome" in info else 0
        done = bool(done) if done is not None else outcome != 0
        self._return += float(reward) if math.isfinite(float(reward)) else 0.0
        self._length += 1
        ep_return = float(info["episode_return"]) if "episode_return" in info else self._return
        ep_length = int(info["episode_length"]) if "episode_length" in info else self._length
        msg = {"timestamp": stamp(t)}
        msg.update({k: json_number(v) for k, v in sorted(metrics.items()) if np.ndim(v) == 0})
        msg.update({"step": self.steps, "episode": self.episode, "episode_step": episode_step,
                    "reward": json_number(reward), "done": int(done), "outcome": outcome if done else 0,
                    "success": int(done and outcome == SUCCESS_OUTCOME), "episode_return": json_number(ep_return),
                    "episode_length": ep_length})
        self._write("/metrics", t, msg)

        self.steps += 1
        self._prev_done = done
        self._maybe_flush(self.steps % self.flush_every == 0 or (done and self.flush_on_done))
        return t


    def _angles(self, tel: Mapping[str, np.ndarray], n: int) -> np.ndarray:
        """The beam angles (n,) rad of a scan: the telemetry's, the recorder's, or a full circle
        with beam n // 2 straight ahead (``envs.lidar``)."""
        angles = tel.get("angles", self.angles)
        if angles is None:
            return 2 * math.pi * (np.arange(n) - n // 2) / n
        return np.asarray(angles, np.float64)


class TrainingRecorder(_McapFile):
    """Writes lines of ``lt_sac.train``'s metrics (dicts of numbers or lists of numbers, one per
    run) on topic ``/training`` (schema ``lt_sac.TrainingMetrics``; non-finite values -> null).

    Log time (= publish time = the message's ``timestamp``): ``clock="env_steps"`` (default)
    ``line["env_steps"] * ns_per_step`` ns, by default 1 ms per env step, so a plot panel's time
    axis in seconds reads thousands of env steps; ``clock="wall"``: ``line["wall_time"]`` s (seconds
    since the training process started, as ``lt_sac.train`` writes it) in ns. Every line is
    flushed unless ``flush_every`` says otherwise (lines are rare)."""

    def __init__(self, path: PathLike, *, clock: str = "env_steps", ns_per_step: int = 1_000_000,
                 flush_every: int = 1, fsync: bool = False,
                 metadata: Optional[Mapping[str, Any]] = None):
        if clock not in ("env_steps", "wall"):
            raise ValueError(f"clock {clock!r} is unknown; allowed: env_steps, wall")
        super().__init__(path, fsync=fsync, metadata={"clock": clock, "ns_per_step": ns_per_step,
                                                       **(metadata or {})})
        self.clock, self.ns_per_step, self.flush_every = clock, int(ns_per_step), int(flush_every)
        self.lines = 0

    def time_of(self, line: Mapping[str, Any]) -> int:
        """The log time (ns) of ``line``."""
        key = "env_steps" if self.clock == "env_steps" else "wall_time"
        if key not in line:
            raise ValueError(f"training line has no {key!r} field (clock={self.clock!r})")
        value = float(np.mean(line[key]))
        return int(round(value * self.ns_per_step)) if self.clock == "env_steps" else int(round(value * NS))

    def add(self, line: Mapping[str, Any]) -> int:
        """Write one metrics line; returns its log time (ns)."""
        t = self.time_of(line)
        msg = {"timestamp": stamp(t)}
        for k, v in line.items():
            if k == "timestamp":
                continue
            # null is how metrics.jsonl (strict JSON) stores NaN: lines read back from it have None
            arr = np.asarray([np.nan if x is None else x for x in v] if isinstance(v, list)
                             else (np.nan if v is None else v))
            if not (arr.dtype == bool or np.issubdtype(arr.dtype, np.number)) or arr.ndim > 1:
                raise ValueError(f"training metric {k!r} = {v!r} must be a number or a list of numbers")
            msg[k] = json_number(arr) if arr.ndim == 0 else [json_number(x) for x in arr]
        self._write("/training", t, msg)
        self.lines += 1
        self._maybe_flush(self.lines % self.flush_every == 0)
        return t


def write_training(lines: Sequence[Mapping[str, Any]], path: PathLike, **options: Any) -> Path:
    """Write metrics ``lines`` (e.g. ``metrics.jsonl`` parsed) to the MCAP file ``path``;
    ``options`` go to ``TrainingRecorder``."""
    with TrainingRecorder(path, **options) as rec:
        for line in lines:
            rec.add(line)
    return Path(path)


TELEMETRY_KEYS = ("pose", "goal", "ranges", "circles", "boxes", "circle_active", "box_active",
                  "movers", "mover_active", "step", "time", "scene_id")


def write_rollout(env: Any, data: Mapping[str, np.ndarray], path: PathLike, **options: Any) -> Path:
    """Write a ``rollout`` result to the MCAP file ``path`` (``options`` go to
    ``McapRecorder.for_env``)."""
    metric_keys = [k for k in data if k.startswith("metrics/")]
    with McapRecorder.for_env(env, path, **options) as rec:
        for i in range(len(data["done"])):
            tel = {k: data[k][i] for k in TELEMETRY_KEYS if k in data}
            tel["angles"] = data["angles"]
            rec.add_step(tel, {k[len("metrics/"):]: data[k][i] for k in metric_keys},
                         {k: data[k][i] for k in ("outcome", "episode_return", "episode_length")},
                         reward=data["reward"][i], done=bool(data["done"][i]),
                         time_ns=int(data["time_ns"][i]))
    return Path(path)
