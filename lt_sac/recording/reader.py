"""Reading lt-sac's MCAP recordings back: ``iter_messages`` (decoded JSON in file order) and
``read`` (``{topic: {field: np.ndarray}}``), both for files whose writer was killed too.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Iterator, Mapping, NamedTuple, Union

import numpy as np
from mcap.exceptions import EndOfFile
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader

from lt_sac.recording.messages import MCAP_MAGIC, NS, yaw_of

PathLike = Union[str, "os.PathLike[str]"]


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
            "yaw": np.array([yaw_of(m["rotation"]) for m in msgs], np.float64)}


def _scan(msgs: list) -> dict:
    return {"ranges": _padded([m["ranges"] for m in msgs]),
            "intensities": _padded([m.get("intensities", []) for m in msgs]),
            "start_angle": np.array([m["start_angle"] for m in msgs], np.float64),
            "end_angle": np.array([m["end_angle"] for m in msgs], np.float64)}


def _xyyaw(pose: Mapping) -> tuple:
    return pose["position"]["x"], pose["position"]["y"], yaw_of(pose["orientation"])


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
                       c["size"]["y"], yaw_of(c["pose"]["orientation"]))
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
    - ``foxglove.LaserScan`` (``/scan``): ``ranges`` and ``intensities`` (T, n_beams; 1 a return,
      0 none), ``start_angle``, ``end_angle``;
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
