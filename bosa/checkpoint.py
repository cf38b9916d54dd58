"""Atomic, pickle-free checkpoints: a pytree and a metadata dict in one msgpack file."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path

import jax
import numpy as np
from flax import serialization

from bosa import atomic
from bosa.errors import UserError


def save(path: str | os.PathLike, state, **meta) -> None:
    """Save pytree `state` (params, optimizer states, keys, step) and JSON-able `meta`."""
    payload = {
        "state": serialization.to_state_dict(jax.device_get(state)),
        "meta": json.dumps(meta, default=atomic.jsonable),
    }
    payload["sha256"] = _digest(payload)
    if Path(path).suffix == ".ckpt":
        keep_previous(path)
    atomic.write_bytes(path, serialization.msgpack_serialize(payload))


def load(path: str | os.PathLike, template):
    """Restore (state shaped like `template`, meta). `template` gives the tree structure."""
    raw = _restore(path)
    try:
        state = serialization.from_state_dict(template, raw["state"])
    except (ValueError, KeyError, TypeError) as err:
        raise DamagedCheckpoint(f"{path}: does not fit this run's config.json ({' '.join(str(err).split())[:200]})") from None
    check_shapes(path, template, state)
    return state, json.loads(raw["meta"])


def load_meta(path: str | os.PathLike) -> dict:
    return json.loads(_restore(path)["meta"])


# --- checksums: a checkpoint holds the sha256 of its state and meta, so a damaged one is noticed ---


class DamagedCheckpoint(UserError):
    """A checkpoint that fails its checksum, is cut short, or does not fit the run's configs."""


def _digest(payload: dict) -> str:
    """sha256 of the serialized state and meta (serializing a restored checkpoint gives the same bytes)."""
    return hashlib.sha256(serialization.msgpack_serialize({"state": payload["state"], "meta": payload["meta"]})).hexdigest()


def _restore(path, hint: bool = True) -> dict:
    """The checkpoint's {state, meta}, its checksum verified (one written before checksums: as is).
    With `hint`, a damaged file's error names an intact previous checkpoint."""
    try:
        raw = serialization.msgpack_restore(Path(path).read_bytes())
        json.loads(raw["meta"])
        raw["state"]
    except Exception:  # msgpack raises several types on a cut-short file
        raise DamagedCheckpoint(f"{path}: damaged or cut short (not a readable checkpoint){_recovery(path) if hint else ''}") from None
    if set(raw) != {"state", "meta"} and raw.get("sha256") != _digest(raw):  # a key's name may be hit too
        raise DamagedCheckpoint(f"{path}: damaged (its checksum does not match){_recovery(path) if hint else ''}")
    return raw


def previous(path: str | os.PathLike) -> Path:
    """Where `save` keeps the checkpoint a new one replaced."""
    return Path(path).with_name(f"{Path(path).name}.prev")


def keep_previous(path: str | os.PathLike) -> None:
    """Keep the current checkpoint at `previous(path)` (a hard link: no copy), atomically."""
    path, prev = Path(path), previous(path)
    if not path.exists():
        return
    tmp = prev.with_name(f".{prev.name}.tmp")
    tmp.unlink(missing_ok=True)
    try:
        os.link(path, tmp)
    except OSError:  # a filesystem without hard links
        shutil.copyfile(path, tmp)
    os.replace(tmp, prev)


def intact(path: str | os.PathLike) -> bool:
    """Whether `path` exists and passes its checksum and a full read."""
    try:
        return Path(path).exists() and bool(_restore(path, hint=False))
    except DamagedCheckpoint:
        return False


def _recovery(path) -> str:
    prev = previous(path)
    if not intact(prev):
        return ""
    step = json.loads(_restore(prev, hint=False)["meta"]).get("step")
    return f"; the previous checkpoint {prev.name} (step {step}) is intact: --resume goes on from it"


def recover(path: str | os.PathLike) -> bool:
    """Put the intact previous checkpoint back in place of a damaged `path`; False if there is none."""
    if intact(path) or not intact(previous(path)):
        return False
    os.replace(previous(path), path)
    return True


def check_shapes(path, template, state) -> None:
    """A leaf whose shape differs from the template's: config.json was edited (e.g. `hidden`)."""
    flat_t = serialization.to_state_dict(template)
    flat_s = serialization.to_state_dict(state)
    for key, want, got in _leaves(flat_t, flat_s):
        if np.shape(want) != np.shape(got):
            raise DamagedCheckpoint(
                f"{path}: '{key}' has shape {np.shape(got)}, the run's config.json makes {np.shape(want)}: "
                "config.json does not match its checkpoints"
            )


def _leaves(a, b, prefix=""):
    if isinstance(a, dict) and isinstance(b, dict):
        for k in a:
            if k in b:
                yield from _leaves(a[k], b[k], f"{prefix}{k}/")
    else:
        yield prefix.rstrip("/"), a, b
