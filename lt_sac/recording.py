"""MCAP recordings of rollouts (and of training metrics) that open in Foxglove and read back in Python.

    from lt_sac.recording import read, record_rollout
    rollout = record_rollout(env, agent.act, params.actor, hyper, jax.random.key(0), episodes=3,
                             path="eval.mcap")
    data = read("eval.mcap")          # {topic: {field: np.ndarray}}
    data["/tf"]["x"], data["/scan"]["ranges"], data["/metrics"]["outcome"]

File format: MCAP (the ``mcap`` package), zstd-compressed chunks, JSON messages
(message encoding ``json``) with jsonschema schemas (schema encoding ``jsonschema``). The schema
text is the project's own copy in ``lt_sac/schemas/``: the four Foxglove schemas are copied
unchanged (but for their ``$comment``, which carries Foxglove's copyright line; the MIT licence
text is ``lt_sac/schemas/FOXGLOVE_LICENSE.json``), the two metric schemas are lt-sac's.

Topics of a rollout recording (``McapRecorder``), one message each per recorded step:

- ``/tf`` ``foxglove.FrameTransform``: parent ``world`` -> child ``base_link``, the robot's pose.
- ``/scan`` ``foxglove.LaserScan``: the full-resolution scan (``env.telemetry(state)["ranges"]``)
  in ``base_link``, ``start_angle``/``end_angle`` the first and last beam angle of the env.
- ``/scene`` ``foxglove.SceneUpdate``: a ``deletions`` ALL at the step's time, then every entity:
  ``walls`` (4 cubes), ``circle_<i>`` (static cylinders), ``box_<i>`` (static cubes),
  ``mover_<i>`` (cylinders at their current positions), ``goal`` (a flat cylinder of the goal
  radius) and ``robot`` (a cylinder of the robot radius), all in ``world``. The whole scene is
  published every step so that seeking anywhere in Foxglove shows it.
- ``/trajectory`` ``foxglove.PosesInFrame``: the episode's path so far (in ``world``).
- ``/metrics`` ``lt_sac.StepMetrics``: flat numbers per step (``reward``, the env's metrics such as
  ``reward_<term>``, ``distance``; ``done``, ``outcome``, ``success``, ``episode_return``,
  ``episode_length``; ``step``, ``episode``, ``episode_step``).

What a step is (the env auto-resets: when an episode ends, the state ``step`` returns is already
the next episode's first state, so the terminal pose is never observable). Record ``k`` is the
state the policy acted in at rollout step ``k`` (its telemetry: pose, scan, movers, goal) together
with the transition that action caused (reward, reward terms, and on the episode's last transition
``done = 1`` with the outcome, return and length). An episode of length ``L`` is thus ``L``
records, from its first state to the last state before its end.

Time: sim time in nanoseconds, ``k * dt`` over the whole recording (``k`` counts steps over all its
episodes, so time is monotonic), used for log time, publish time and each message's
``timestamp``. Training metrics (``TrainingRecorder``, topic ``/training``) use env-step based
time by default (``env_steps * ns_per_step``), or the line's ``wall_time``.

Rounding: lengths (positions, ranges, sizes) to millimetres (``DECIMALS`` = 3), quaternion
components and scan angles to ``ANGLE_DECIMALS`` = 4 (0.1 mrad), metrics to ``METRIC_DECIMALS``
= 6; non-finite metrics become ``null``.

Crash safety: ``flush()`` closes the chunk in progress and writes it out; the recorders flush
every ``flush_every`` steps, at every episode end and when ``chunk_bytes`` of messages are
pending, always between steps. A writer killed before ``finish()`` leaves a file (no summary)
that ``read`` reads up to its last flush; ``finish()`` (or leaving the ``with`` block) writes the
summary and index, making a regular indexed MCAP file.
"""
from __future__ import annotations

import functools
import json
import math
import os
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, NamedTuple, Optional, Sequence, Union

import numpy as np
from mcap.exceptions import EndOfFile
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

PathLike = Union[str, "os.PathLike[str]"]

SCHEMA_DIR = Path(__file__).with_name("schemas")
SCHEMA_FILES = {
    "foxglove.FrameTransform": "FrameTransform.json",
    "foxglove.LaserScan": "LaserScan.json",
    "foxglove.SceneUpdate": "SceneUpdate.json",
    "foxglove.PosesInFrame": "PosesInFrame.json",
    "lt_sac.StepMetrics": "StepMetrics.json",
    "lt_sac.TrainingMetrics": "TrainingMetrics.json",
}
"""Schema name -> file in ``SCHEMA_DIR``."""
TOPICS = {
    "/tf": "foxglove.FrameTransform",
    "/scan": "foxglove.LaserScan",
    "/scene": "foxglove.SceneUpdate",
    "/trajectory": "foxglove.PosesInFrame",
    "/metrics": "lt_sac.StepMetrics",
    "/training": "lt_sac.TrainingMetrics",
}
"""Topic -> schema name of every topic lt-sac writes."""
WORLD_FRAME, ROBOT_FRAME = "world", "base_link"
DECIMALS, ANGLE_DECIMALS, METRIC_DECIMALS = 3, 4, 6
MCAP_MAGIC = b"\x89MCAP0\r\n"
NS = 1_000_000_000
HEIGHT = 0.3
"""Height (m) of the drawn walls, obstacles and robot (the sim is 2-D)."""
WALL_THICKNESS = 0.05
COLORS = {
    "walls": (0.55, 0.55, 0.6, 1.0), "static": (0.35, 0.35, 0.4, 1.0),
    "mover": (0.95, 0.55, 0.1, 1.0), "goal": (0.1, 0.8, 0.2, 0.6), "robot": (0.15, 0.4, 0.95, 1.0),
}


# ----------------------------------------------------------------------------------- schemas
@functools.lru_cache(maxsize=None)
def schema_text(name: str) -> bytes:
    """The project's schema text (bytes, as written into recordings) of schema ``name``."""
    if name not in SCHEMA_FILES:
        raise ValueError(f"schema {name!r} is unknown; allowed: {', '.join(SCHEMA_FILES)}")
    return (SCHEMA_DIR / SCHEMA_FILES[name]).read_bytes()


def load_schema(name: str) -> dict:
    """The project's JSON schema ``name`` (e.g. ``"foxglove.LaserScan"``) as a dict."""
    return json.loads(schema_text(name))


# ----------------------------------------------------------------------------------- helpers
def dt_ns(dt: float) -> int:
    """The control period ``dt`` (s) in whole nanoseconds."""
    return int(round(float(dt) * NS))


def _stamp(time_ns: int) -> dict:
    return {"sec": int(time_ns // NS), "nsec": int(time_ns % NS)}


def _r(x, decimals: int = DECIMALS) -> float:
    return round(float(x), decimals) + 0.0  # + 0.0: no "-0.0"


def _rlist(a, decimals: int = DECIMALS) -> list:
    return (np.round(np.asarray(a, np.float64), decimals) + 0.0).tolist()


def _num(x, decimals: int = METRIC_DECIMALS):
    """A JSON number (or None for a non-finite value) from a scalar."""
    v = np.asarray(x)
    if v.dtype == bool or np.issubdtype(v.dtype, np.integer):
        return int(v)
    v = float(v)
    return round(v, decimals) + 0.0 if math.isfinite(v) else None


def _quat(yaw: float) -> dict:
    return {"x": 0.0, "y": 0.0, "z": _r(math.sin(yaw / 2), ANGLE_DECIMALS),
            "w": _r(math.cos(yaw / 2), ANGLE_DECIMALS)}


def _pose(x: float, y: float, z: float = 0.0, yaw: float = 0.0) -> dict:
    return {"position": {"x": _r(x), "y": _r(y), "z": _r(z)}, "orientation": _quat(yaw)}


def _color(name: str) -> dict:
    return dict(zip("rgba", COLORS[name]))


def _dumps(msg: Any) -> bytes:
    return json.dumps(msg, separators=(",", ":"), allow_nan=False).encode()


def _yaw_of(q: Mapping) -> float:
    x, y, z, w = (float(q.get(k, 0.0)) for k in "xyzw")
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def _entity(time_ns: int, entity_id: str, kind: str, cubes=(), cylinders=()) -> dict:
    return {"timestamp": _stamp(time_ns), "frame_id": WORLD_FRAME, "id": entity_id,
            "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False,
            "metadata": [{"key": "kind", "value": kind}], "arrows": [], "cubes": list(cubes),
            "spheres": [], "cylinders": list(cylinders), "lines": [], "triangles": [], "texts": [],
            "models": []}


def _cylinder(x, y, radius, color, height=HEIGHT) -> dict:
    return {"pose": _pose(x, y, height / 2), "size": {"x": _r(2 * radius), "y": _r(2 * radius),
                                                      "z": _r(height)},
            "bottom_scale": 1.0, "top_scale": 1.0, "color": _color(color)}


def _cube(x, y, sx, sy, yaw, color, height=HEIGHT) -> dict:
    return {"pose": _pose(x, y, height / 2, yaw), "size": {"x": _r(sx), "y": _r(sy), "z": _r(height)},
            "color": _color(color)}


# ----------------------------------------------------------------------------------- writers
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
        data = msg if isinstance(msg, bytes) else _dumps(msg)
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
                 flush_every: int = 100, flush_on_done: bool = True, chunk_bytes: int = 1 << 20,
                 fsync: bool = False, metadata: Optional[Mapping[str, Any]] = None):
        if not dt > 0:
            raise ValueError(f"dt = {dt} must be > 0")
        if flush_every < 1:
            raise ValueError(f"flush_every = {flush_every} must be >= 1")
        meta = {"dt": dt, "world_frame": WORLD_FRAME, "robot_frame": ROBOT_FRAME}
        meta.update(metadata or {})
        super().__init__(path, chunk_bytes=chunk_bytes, fsync=fsync, metadata=meta)
        self.dt = float(dt)
        self.step_ns = dt_ns(dt)
        self.angles = None if angles is None else np.asarray(angles, np.float64)
        self.arena_half = float(arena_half)
        self.robot_radius = float(robot_radius)
        self.goal_radius = float(goal_radius)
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
                        metadata={"scenario": cfg.scenario, "n_beams": cfg.n_beams,
                                  "range_max": cfg.range_max})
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
        pose = np.asarray(tel["pose"], np.float64)
        x, y, yaw = float(pose[0]), float(pose[1]), float(pose[2])

        self._write("/tf", t, {"timestamp": _stamp(t), "parent_frame_id": WORLD_FRAME,
                               "child_frame_id": ROBOT_FRAME,
                               "translation": {"x": _r(x), "y": _r(y), "z": 0.0},
                               "rotation": _quat(yaw)})
        if "ranges" in tel:
            self._write("/scan", t, self._scan(t, tel))
        self._write("/scene", t, self._scene(t, tel, x, y, yaw))
        self._path.append(json.dumps(_pose(x, y, 0.0, yaw), separators=(",", ":")))
        head = json.dumps({"timestamp": _stamp(t), "frame_id": WORLD_FRAME}, separators=(",", ":"))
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
        msg = {"timestamp": _stamp(t)}
        msg.update({k: _num(v) for k, v in sorted(metrics.items()) if np.ndim(v) == 0})
        msg.update({"step": self.steps, "episode": self.episode, "episode_step": episode_step,
                    "reward": _num(reward), "done": int(done), "outcome": outcome if done else 0,
                    "success": int(done and outcome == 1), "episode_return": _num(ep_return),
                    "episode_length": ep_length})
        self._write("/metrics", t, msg)

        self.steps += 1
        self._prev_done = done
        self._maybe_flush(self.steps % self.flush_every == 0 or (done and self.flush_on_done))
        return t

    # --------------------------------------------------------------------------- messages
    def _scan(self, t: int, tel: Mapping[str, np.ndarray]) -> dict:
        ranges = np.asarray(tel["ranges"], np.float64).ravel()
        angles = tel.get("angles", self.angles)
        if angles is None:  # a full circle, beam n // 2 straight ahead (envs.lidar)
            n = len(ranges)
            angles = 2 * math.pi * (np.arange(n) - n // 2) / n
        angles = np.asarray(angles, np.float64).ravel()
        if len(angles) != len(ranges):
            raise ValueError(f"{len(ranges)} ranges but {len(angles)} beam angles")
        return {"timestamp": _stamp(t), "frame_id": ROBOT_FRAME, "pose": _pose(0.0, 0.0),
                "start_angle": _r(angles[0], ANGLE_DECIMALS), "end_angle": _r(angles[-1], ANGLE_DECIMALS),
                "ranges": _rlist(ranges), "intensities": []}

    def _scene(self, t: int, tel: Mapping[str, np.ndarray], x: float, y: float, yaw: float) -> dict:
        h, w = float(tel.get("half", self.arena_half)), WALL_THICKNESS
        c = h + w / 2
        walls = [_cube(0.0, c, 2 * (h + w), w, 0.0, "walls"), _cube(0.0, -c, 2 * (h + w), w, 0.0, "walls"),
                 _cube(c, 0.0, w, 2 * h, 0.0, "walls"), _cube(-c, 0.0, w, 2 * h, 0.0, "walls")]
        entities = [_entity(t, "walls", "walls", cubes=walls)]

        def rows(name):
            arr = np.asarray(tel.get(name, np.zeros((0, 3))), np.float64)
            active = np.asarray(tel.get(f"{name[:-1]}_active", np.ones(len(arr), bool)), bool)
            return [(i, arr[i]) for i in range(len(arr)) if active[i]]

        for i, (cx, cy, r) in rows("circles"):
            entities.append(_entity(t, f"circle_{i}", "static", cylinders=[_cylinder(cx, cy, r, "static")]))
        for i, b in rows("boxes"):
            entities.append(_entity(t, f"box_{i}", "static", cubes=[
                _cube(b[0], b[1], 2 * b[2], 2 * b[3], math.atan2(b[5], b[4]), "static")]))
        for i, (mx, my, r) in rows("movers"):
            entities.append(_entity(t, f"mover_{i}", "mover", cylinders=[_cylinder(mx, my, r, "mover")]))
        if "goal" in tel:
            g = np.asarray(tel["goal"], np.float64)
            entities.append(_entity(t, "goal", "goal", cylinders=[
                _cylinder(g[0], g[1], self.goal_radius, "goal", height=0.02)]))
        robot = _cylinder(x, y, self.robot_radius, "robot", height=0.2)
        robot["pose"]["orientation"] = _quat(yaw)
        entities.append(_entity(t, "robot", "robot", cylinders=[robot]))
        return {"deletions": [{"timestamp": _stamp(t), "type": 1, "id": ""}], "entities": entities}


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
        msg = {"timestamp": _stamp(t)}
        for k, v in line.items():
            if k == "timestamp":
                continue
            arr = np.asarray(v)
            if not (arr.dtype == bool or np.issubdtype(arr.dtype, np.number)) or arr.ndim > 1:
                raise ValueError(f"training metric {k!r} = {v!r} must be a number or a list of numbers")
            msg[k] = _num(arr) if arr.ndim == 0 else [_num(x) for x in arr]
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


# ----------------------------------------------------------------------------------- rollouts
@functools.lru_cache(maxsize=8)
def _rollout_fn(env: Any, act: Callable, n_steps: int) -> Callable:
    """The jitted ``run(params, hyper, key, max_steps)`` of ``n_steps`` steps (``max_steps`` is
    traced: rollouts of equal ``episodes * max_steps`` share one compile)."""
    import jax
    import jax.numpy as jnp

    def run(params, hyper, key, max_steps):
        k_reset, key = jax.random.split(key)
        state = env.reset(k_reset)

        def body(carry, _):
            state, ep_len, key = carry
            tel = env.telemetry(state)
            tel.pop("angles", None)  # constant: env.angles
            action = act(params, state.obs[None], hyper)[0]
            nxt = env.step(state, action)
            ep_len = ep_len + 1
            cut = (ep_len >= max_steps) & (nxt.done <= 0)
            done = (nxt.done > 0) | cut
            out = {**tel, "action": action, "reward": nxt.reward, "done": done, "cut": cut,
                   "outcome": jnp.where(cut, 0, nxt.info["outcome"]).astype(jnp.int32),
                   "episode_return": nxt.info["episode_return"],
                   "episode_length": nxt.info["episode_length"],
                   **{f"metrics/{k}": v for k, v in nxt.metrics.items()}}
            key, k_cut = jax.random.split(key)
            nxt = jax.lax.cond(cut, lambda: jax.tree_util.tree_map(
                lambda a, b: a.astype(b.dtype), env.reset(k_cut), nxt), lambda: nxt)
            return (nxt, jnp.where(done, 0, ep_len), key), out

        carry = (state, jnp.zeros((), jnp.int32), key)
        return jax.lax.scan(body, carry, None, n_steps)[1]

    return jax.jit(run)


def rollout(env: Any, act: Callable, params: Any, hyper: Any, key: Any, episodes: int,
            max_steps: Optional[int] = None) -> dict[str, np.ndarray]:
    """Run the deterministic policy ``act(params, obs_batch, hyper)`` (e.g. ``Agent.act``) on ONE
    ``NavEnv`` for ``episodes`` episodes in a jitted ``lax.scan``; an episode not ended by the env
    within ``max_steps`` steps (default ``env.config.max_steps``) is cut (``done``, outcome 0) and
    the env reset. Returns per-record NumPy arrays (leading axis T, records as in the module
    docstring): the telemetry (``pose``, ``goal``, ``ranges``, ``movers``, ``circles``, ...),
    ``action``, ``reward``, ``metrics/<key>``, ``done``, ``cut``, ``outcome``,
    ``episode_return``, ``episode_length``, ``episode`` (index within the rollout, 0..episodes-1)
    and ``time_ns``; plus ``angles`` (n_beams,)."""
    import jax

    episodes = int(episodes)
    max_steps = int(env.config.max_steps if max_steps is None else max_steps)
    if episodes < 1 or max_steps < 1:
        raise ValueError(f"episodes = {episodes} and max_steps = {max_steps} must be >= 1")
    run = _rollout_fn(env, act, episodes * max_steps)
    out = jax.device_get(run(params, hyper, key, np.int32(max_steps)))
    out = {k: np.asarray(v) for k, v in out.items()}
    ends = np.flatnonzero(out["done"])
    n = int(ends[episodes - 1]) + 1 if len(ends) >= episodes else len(out["done"])
    out = {k: v[:n] for k, v in out.items()}
    out["episode"] = np.concatenate([[0], np.cumsum(out["done"][:-1])]).astype(np.int32)
    out["time_ns"] = np.arange(n, dtype=np.int64) * dt_ns(env.config.dt)
    out["angles"] = np.asarray(env.angles)
    return out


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


def record_rollout(env: Any, act: Callable, params: Any, hyper: Any, key: Any, episodes: int,
                   path: PathLike, max_steps: Optional[int] = None, **options: Any) -> dict[str, np.ndarray]:
    """``rollout`` then ``write_rollout`` to ``path``; returns the rollout's arrays."""
    data = rollout(env, act, params, hyper, key, episodes, max_steps)
    write_rollout(env, data, path, **options)
    return data


# ----------------------------------------------------------------------------------- reading
class RecordedMessage(NamedTuple):
    topic: str
    schema: str  # schema name
    schema_data: bytes  # the schema text stored in the file
    log_time: int
    publish_time: int
    sequence: int
    message: Any  # the decoded JSON


def iter_messages(path: PathLike, allow_truncated: bool = True) -> Iterator[RecordedMessage]:
    """Every JSON message of the MCAP file ``path`` in file order, read sequentially (no summary
    needed). A file that ends early (a writer killed before ``finish()``) yields what was flushed;
    with ``allow_truncated=False`` it raises. Raises ValueError naming the file when it is missing,
    not MCAP, or corrupt (bad CRC, bad compression, undecodable message)."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"{p}: no such MCAP file")
    size = p.stat().st_size
    if size < len(MCAP_MAGIC):
        raise ValueError(f"{p}: not an MCAP file ({size} bytes)")
    with open(p, "rb") as f:
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise ValueError(f"{p}: not an MCAP file (bad magic)")
        f.seek(-len(MCAP_MAGIC), os.SEEK_END)
        finished = size >= 2 * len(MCAP_MAGIC) and f.read() == MCAP_MAGIC
        f.seek(0)
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        records = StreamReader(f, validate_crcs=True, record_size_limit=size).records
        while True:
            try:
                record = next(records)
            except StopIteration:
                return
            except Exception as e:  # EndOfFile, CRC, zstd, struct, record length, unicode ...
                # A record cut off by the end of the file: a writer killed mid-write (or after its
                # last flush) when the file has no closing magic; corruption when it has.
                if isinstance(e, EndOfFile) or f.tell() >= size:
                    if finished or not allow_truncated:
                        why = "" if finished else "; its writer did not finish"
                        raise ValueError(f"{p}: truncated or corrupt MCAP file (it ends inside a "
                                         f"record{why})") from e
                    return
                raise ValueError(f"{p}: corrupt MCAP file ({type(e).__name__}: {e})") from e
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message):
                channel = channels.get(record.channel_id)
                if channel is None:
                    raise ValueError(f"{p}: corrupt MCAP file (message on unknown channel "
                                     f"{record.channel_id})")
                if channel.message_encoding != "json":
                    continue
                schema = schemas.get(channel.schema_id)
                try:
                    msg = json.loads(record.data)
                except ValueError as e:
                    raise ValueError(f"{p}: corrupt MCAP file (message on {channel.topic} is not "
                                     f"JSON: {e})") from e
                yield RecordedMessage(channel.topic, schema.name if schema else "",
                                      schema.data if schema else b"", record.log_time,
                                      record.publish_time, record.sequence, msg)


def _padded(rows: list, width_shape: tuple = ()) -> np.ndarray:
    """Rows of unequal length (lists of numbers or of tuples) as a NaN-padded float array."""
    n = max((len(r) for r in rows), default=0)
    out = np.full((len(rows), n) + width_shape, np.nan)
    for i, r in enumerate(rows):
        if len(r):
            out[i, :len(r)] = np.asarray(r, np.float64).reshape((len(r),) + width_shape)
    return out


def _column(values: list) -> np.ndarray:
    if all(isinstance(v, (bool, int)) for v in values):
        return np.asarray(values, np.int64)
    if all(isinstance(v, (bool, int, float)) or v is None for v in values):
        return np.asarray([np.nan if v is None else v for v in values], np.float64)
    return _padded([[np.nan if x is None else x for x in (v if isinstance(v, list) else [])]
                    for v in values])


def _ns(stamp: Mapping) -> int:
    return int(stamp["sec"]) * NS + int(stamp["nsec"])


def _flat(msgs: list) -> dict:
    keys: list = []
    for m in msgs:
        keys += [k for k, v in m.items() if k not in keys and not isinstance(v, (dict, str))]
    out = {}
    for k in keys:
        values = [m.get(k) for m in msgs]
        if all(v is None or isinstance(v, (bool, int, float)) for v in values) or \
                all(isinstance(v, list) for v in values if v is not None):
            out[k] = _column(values)
    return out


def _tf(msgs: list) -> dict:
    return {"x": np.array([m["translation"]["x"] for m in msgs], np.float64),
            "y": np.array([m["translation"]["y"] for m in msgs], np.float64),
            "z": np.array([m["translation"]["z"] for m in msgs], np.float64),
            "yaw": np.array([_yaw_of(m["rotation"]) for m in msgs], np.float64)}


def _scan(msgs: list) -> dict:
    return {"ranges": _padded([m["ranges"] for m in msgs]),
            "start_angle": np.array([m["start_angle"] for m in msgs], np.float64),
            "end_angle": np.array([m["end_angle"] for m in msgs], np.float64)}


def _xyyaw(pose: Mapping) -> tuple:
    return pose["position"]["x"], pose["position"]["y"], _yaw_of(pose["orientation"])


def _scene_arrays(msgs: list) -> dict:
    def indexed(entities, prefix):
        found = {}
        for e in entities:
            tail = e["id"][len(prefix):]
            if e["id"].startswith(prefix) and tail.isdigit():
                found[int(tail)] = e
        return [found[i] for i in sorted(found)]

    robot, goal, movers, circles, boxes = [], [], [], [], []
    for m in msgs:
        by_id = {e["id"]: e for e in m["entities"]}
        r = by_id.get("robot")
        robot.append(_xyyaw(r["cylinders"][0]["pose"]) if r else (np.nan,) * 3)
        g = by_id.get("goal")
        goal.append(_xyyaw(g["cylinders"][0]["pose"])[:2] if g else (np.nan,) * 2)
        cyl = lambda e: _xyyaw(e["cylinders"][0]["pose"])[:2] + (e["cylinders"][0]["size"]["x"] / 2,)
        movers.append([cyl(e) for e in indexed(m["entities"], "mover_")])
        circles.append([cyl(e) for e in indexed(m["entities"], "circle_")])
        boxes.append([(c["pose"]["position"]["x"], c["pose"]["position"]["y"], c["size"]["x"],
                       c["size"]["y"], _yaw_of(c["pose"]["orientation"]))
                      for c in (e["cubes"][0] for e in indexed(m["entities"], "box_"))])
    return {"robot": np.asarray(robot, np.float64).reshape(-1, 3),
            "goal": np.asarray(goal, np.float64).reshape(-1, 2),
            "movers": _padded(movers, (3,)), "circles": _padded(circles, (3,)),
            "boxes": _padded(boxes, (5,)),
            "entities": np.array([len(m["entities"]) for m in msgs], np.int64)}


def _poses(msgs: list) -> dict:
    paths = [[_xyyaw(p) for p in m["poses"]] for m in msgs]
    arr = _padded(paths, (3,))
    return {"count": np.array([len(p) for p in paths], np.int64), "x": arr[..., 0], "y": arr[..., 1],
            "yaw": arr[..., 2]}


_PARSERS = {"foxglove.FrameTransform": _tf, "foxglove.LaserScan": _scan,
            "foxglove.SceneUpdate": _scene_arrays, "foxglove.PosesInFrame": _poses}


def read(path: PathLike, allow_truncated: bool = True) -> dict[str, dict[str, np.ndarray]]:
    """The recording ``path`` as ``{topic: {field: np.ndarray}}`` (leading axis: messages):

    - every topic: ``time`` (log time, int64 ns), ``publish_time``, and ``stamp`` (the message's
      ``timestamp`` in ns) when it has one;
    - ``foxglove.FrameTransform`` (``/tf``): ``x``, ``y``, ``z``, ``yaw``;
    - ``foxglove.LaserScan`` (``/scan``): ``ranges`` (T, n_beams), ``start_angle``, ``end_angle``;
    - ``foxglove.SceneUpdate`` (``/scene``): ``robot`` (T, 3) x, y, yaw; ``goal`` (T, 2);
      ``movers`` and ``circles`` (T, K, 3) x, y, r; ``boxes`` (T, K, 5) x, y, width, height, yaw
      (K: entity slot index, NaN where absent); ``entities`` (T,) count;
    - ``foxglove.PosesInFrame`` (``/trajectory``): ``count`` (T,), ``x``, ``y``, ``yaw`` (T, max
      count) NaN-padded;
    - other topics (``/metrics``, ``/training``): every top-level number (int64 when all are
      integers, else float64 with NaN for null or missing) and list of numbers (T, K).

    Files without a summary (killed writers) read up to their last flush. Raises ValueError naming
    the file for a missing, non-MCAP or corrupt file."""
    grouped: dict[str, list] = {}
    for rec in iter_messages(path, allow_truncated):
        grouped.setdefault(rec.topic, []).append(rec)
    out = {}
    for topic, recs in grouped.items():
        msgs = [r.message for r in recs]
        try:
            if not all(isinstance(m, dict) for m in msgs):
                raise TypeError("messages are not JSON objects")
            fields = {"time": np.array([r.log_time for r in recs], np.int64),
                      "publish_time": np.array([r.publish_time for r in recs], np.int64)}
            if all(isinstance(m.get("timestamp"), dict) for m in msgs):
                fields["stamp"] = np.array([_ns(m["timestamp"]) for m in msgs], np.int64)
            parser = _PARSERS.get(recs[0].schema, _flat)
            fields.update(parser(msgs))
        except (KeyError, TypeError, IndexError, ValueError) as e:
            raise ValueError(f"{Path(path)}: messages on {topic} do not match their schema "
                             f"{recs[0].schema!r} ({type(e).__name__}: {e})") from e
        out[topic] = fields
    return out


__all__ = ["McapRecorder", "RecordedMessage", "SCHEMA_FILES", "TOPICS", "TrainingRecorder",
           "iter_messages", "load_schema", "read", "record_rollout", "rollout", "schema_text",
           "write_rollout", "write_training"]
