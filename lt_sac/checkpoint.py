"""Checkpoints: a pytree's leaves in one ``.npz`` (named by their key paths) plus JSON metadata,
written atomically (temporary file in the same folder, then ``os.replace``), so a killed run
always leaves the previous complete checkpoint.
"""
from __future__ import annotations

import io
import json
import os
import tempfile
import zipfile
from pathlib import Path
from typing import Any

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
