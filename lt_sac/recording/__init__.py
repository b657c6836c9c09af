"""MCAP recordings of rollouts and training metrics that open in Foxglove and read back in Python.

    from lt_sac.recording import read
    from lt_sac.rollout import record_rollout
    record_rollout(env, policy, jax.random.key(0), episodes=3, path="eval.mcap")
    data = read("eval.mcap")          # {topic: {field: np.ndarray}}
    data["/tf"]["x"], data["/scan"]["ranges"], data["/metrics"]["outcome"]

File format: MCAP (the ``mcap`` package), zstd-compressed chunks, JSON messages with jsonschema
schemas named after the Foxglove ones. ``messages`` builds each message (schemas, rounding),
``writer`` writes recordings step by step (topics, time, crash safety), ``reader`` reads them.
"""
from lt_sac.recording.messages import SCHEMA_FILES, TOPICS, load_schema, schema_text
from lt_sac.recording.reader import RecordedMessage, iter_messages, read
from lt_sac.recording.writer import McapRecorder, TrainingRecorder, write_rollout, write_training

__all__ = ["McapRecorder", "RecordedMessage", "SCHEMA_FILES", "TOPICS", "TrainingRecorder",
           "iter_messages", "load_schema", "read", "schema_text", "write_rollout", "write_training"]
