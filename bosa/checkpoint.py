"""Atomic, pickle-free checkpoints: a pytree and a metadata dict in one msgpack file."""

from __future__ import annotations

import json
import os
from pathlib import Path

import jax
from flax import serialization

from bosa import atomic


def save(path: str | os.PathLike, state, **meta) -> None:
    """Save pytree `state` (params, optimizer states, keys, step) and JSON-able `meta`."""
    payload = {
        "state": serialization.to_state_dict(jax.device_get(state)),
        "meta": json.dumps(meta, default=atomic.jsonable),
    }
    atomic.write_bytes(path, serialization.msgpack_serialize(payload))


def load(path: str | os.PathLike, template):
    """Restore (state shaped like `template`, meta). `template` gives the tree structure."""
    raw = serialization.msgpack_restore(Path(path).read_bytes())
    state = serialization.from_state_dict(template, raw["state"])
    return state, json.loads(raw["meta"])


def load_meta(path: str | os.PathLike) -> dict:
    return json.loads(serialization.msgpack_restore(Path(path).read_bytes())["meta"])
