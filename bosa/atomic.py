"""Atomic file writes: a reader sees the old file or the new one, never half of one."""

from __future__ import annotations

import json
import os
from contextlib import contextmanager
from pathlib import Path

import jax
import numpy as np

from bosa import files


@contextmanager
def replacing(path: str | os.PathLike):
    """Yield a temp path beside `path` to write; once the block succeeds it is fsynced and renamed
    over `path`, otherwise removed (a half-written temp file would keep a full disk full)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / files.staging_name(path.name)  # its writer's pid: a killed writer's is swept later
    try:
        open(tmp, "xb").close()  # created like any file (umask applies, unlike mkstemp's 0600)
        yield tmp
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as err:
        if err.filename is None:  # e.g. a full disk: name the file, not just "[Errno 28]"
            raise OSError(err.errno, err.strerror, str(path)) from None
        raise
    finally:
        tmp.unlink(missing_ok=True)
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def write_bytes(path: str | os.PathLike, data: bytes) -> None:
    with replacing(path) as tmp:
        tmp.write_bytes(data)


def write_json(path: str | os.PathLike, obj) -> None:
    write_bytes(path, (json.dumps(obj, indent=2, default=jsonable) + "\n").encode())


def jsonable(x):
    """`json.dumps`'s `default`: arrays as lists, paths as strings."""
    if isinstance(x, (np.generic, np.ndarray, jax.Array)):
        return np.asarray(x).tolist()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"not JSON serializable: {type(x).__name__}")
