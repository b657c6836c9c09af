"""Checkpoints: a pytree's leaves in one ``.npz`` (named by their key paths) plus JSON metadata,
written atomically (temporary file in the same folder, then ``os.replace``), so a killed run
always leaves the previous complete checkpoint.

``CheckpointWriter`` writes them on a worker thread, one at a time and in order, so that training
goes on while the last one is serialised and flushed (a 5-seed run's 244 MB checkpoint took 0.87 s
to write on this project's 2-core CPU, about 15% of its wall with one every chunk; there the thread
saves about a third of that cost, since the serialisation shares the two cores with the chunk:
``benchmarks/checkpoint_overlap.py``).
"""
from __future__ import annotations

import io
import json
import os
import tempfile
import threading
import zipfile
from pathlib import Path
from typing import Any, Optional

import jax
import numpy as np

META = "__meta__"


def write_atomic(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _leaves(tree: Any) -> dict[str, np.ndarray]:
    flat, _ = jax.tree_util.tree_flatten_with_path(tree)
    return {jax.tree_util.keystr(p): np.asarray(x) for p, x in flat}


def save_checkpoint(path: str | os.PathLike, tree: Any, meta: dict) -> None:
    """Save ``tree`` (arrays) and ``meta`` (JSON-serialisable) to ``path`` atomically."""
    arrays = _leaves(tree)
    arrays[META] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    write_atomic(path, buf.getvalue())


class CheckpointWriter:
    """``save_checkpoint`` on a worker thread: ``submit`` copies the tree (the caller's buffers may
    be donated to the next compiled step), waits for the write before it, and returns while this
    one is written; ``wait`` blocks until the last is on disk and raises what a write raised. The
    thread is not a daemon: an interpreter that exits mid-write finishes it first."""

    def __init__(self):
        self._thread: Optional[threading.Thread] = None
        self._error: Optional[BaseException] = None

    def submit(self, path: str | os.PathLike, tree: Any, meta: dict) -> None:
        self.wait()
        copied = jax.tree_util.tree_map(np.array, tree)
        self._thread = threading.Thread(target=self._write, args=(path, copied, meta),
                                        name="checkpoint-writer")
        self._thread.start()

    def _write(self, path: str | os.PathLike, tree: Any, meta: dict) -> None:
        try:
            save_checkpoint(path, tree, meta)
        except BaseException as e:  # re-raised on the caller's thread by wait()
            self._error = e

    def wait(self) -> None:
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        error, self._error = self._error, None
        if error is not None:
            raise error


def read_meta(path: str | os.PathLike) -> dict:
    """The metadata of the checkpoint at ``path``; ValueError naming the file if it is unreadable."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"checkpoint {path} does not exist")
    try:
        with np.load(path) as data:
            meta = data[META].tobytes() if META in data.files else None
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as e:  # ValueError: not a zip, pickle
        raise ValueError(f"checkpoint {path} is corrupt or unreadable: {e}") from None
    if meta is None:
        raise ValueError(f"checkpoint {path} has no metadata; not an lt-sac checkpoint")
    try:
        return json.loads(meta.decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"checkpoint {path} is corrupt: its metadata is not JSON ({e})") from None


def load_checkpoint(path: str | os.PathLike, template: Any) -> tuple[Any, dict]:
    """The tree saved at ``path``, in the structure of ``template``, and its metadata.

    Raises ValueError naming the file when it is missing, corrupt or does not fit ``template``."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"checkpoint {path} does not exist")
    try:
        with np.load(path) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as e:
        raise ValueError(f"checkpoint {path} is corrupt or unreadable: {e}") from None
    if META not in arrays:
        raise ValueError(f"checkpoint {path} has no metadata; not an lt-sac checkpoint")
    meta = json.loads(arrays.pop(META).tobytes().decode())
    flat, treedef = jax.tree_util.tree_flatten_with_path(template)
    leaves = []
    for p, x in flat:
        name = jax.tree_util.keystr(p)
        if name not in arrays:
            raise ValueError(f"checkpoint {path} lacks {name}: it was written by another config")
        value = arrays[name]
        if value.shape != np.shape(x):
            raise ValueError(f"checkpoint {path}: {name} has shape {value.shape}, the config "
                             f"expects {np.shape(x)}")
        # x may be a jax.ShapeDtypeStruct (a template from jax.eval_shape): np.asarray of it is
        # an object array, so take its dtype directly.
        leaves.append(value.astype(x.dtype if hasattr(x, "dtype") else np.asarray(x).dtype))
    return jax.tree_util.tree_unflatten(treedef, leaves), meta
