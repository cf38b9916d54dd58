"""Schemas of the documents bosa stores and reads back: a run's config.json, a ledger cell's
summary.json and request.json, and a config dataclass's fields.

A stored file may have been edited by hand or cut short. Reading it through its schema turns a
wrong type, a missing key or an unknown key into one line naming the file and the key, before any
work, instead of a KeyError or TypeError deep inside a command.
"""

from __future__ import annotations

import json
import math
import types
import typing
from pathlib import Path

from bosa.errors import UserError

NUMBER = (int, float)
# key -> (type(s), required); a tuple of types accepts any of them, None a null
RUN_CONFIG = {
    "algo": (str, True),
    "seed": (int, True),
    "env": ((str, type(None)), True),
    "config": (dict, True),
    "train": (dict, True),
    "data": (dict, True),
    "bosa_version": (str, False),
    "command": (str, False),
}
RUN_DATA = {
    "n_target": (int, True),
    "n_source": (int, True),
    "obs_dim": (int, True),
    "act_dim": (int, True),
    "sha256": (str, True),
    "target": (str, False),
    "target_fraction": (NUMBER, False),
    "subset_seed": (int, False),
    "sources": (list, False),
}
SUMMARY = {
    "final_score": (NUMBER, True),
    "last_k_mean": (NUMBER, True),
    "k": (int, False),
    "evaluations": (int, False),
    "steps": (int, False),
    "wall_s": (NUMBER, False),
    "data_sha256": (str, False),
    "target_sha256": (str, False),
}

REQUEST = {
    "algo": (str, True),
    "target": (str, True),
    "target_fraction": (NUMBER, True),
    "sources": (list, True),
    "set": (list, True),
    "tier": (str, True),
    "seed": (int, True),
    "env": ((str, type(None)), False),
    "policies": (dict, False),
}


def read_json(path: str | Path) -> dict:
    """A stored JSON object; unreadable, not JSON or not an object: one line naming the file."""
    path = Path(path)
    try:
        value = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise UserError(f"{path}: not valid JSON ({err}); was it cut short or edited by hand?") from None
    if not isinstance(value, dict):
        raise UserError(f"{path}: should hold a JSON object, got {type(value).__name__}")
    return value


def check(doc: dict, schema: dict, where: str, prefix: str = "", unknown: bool = False) -> dict:
    """`doc` if each key of `schema` has its type (and a required one is there); with `unknown`,
    keys outside `schema` are refused too."""
    for key, (kind, required) in schema.items():
        if key not in doc:
            if required:
                raise UserError(f"{where}: missing key '{prefix}{key}'")
            continue
        if not _is(doc[key], kind):
            raise UserError(f"{where}: '{prefix}{key}' should be {_name(kind)}, got {doc[key]!r}")
    extra = sorted(set(doc) - set(schema)) if unknown else []
    if extra:
        raise UserError(f"{where}: unknown key '{prefix}{extra[0]}'")
    return doc


def run_config(path: str | Path) -> dict:
    """A run's config.json (its record), checked: its sections, the data keys bosa reads."""
    doc = check(read_json(path), RUN_CONFIG, str(path), unknown=True)
    check(doc["data"], RUN_DATA, str(path), "data.")
    check(doc["train"], {"steps": (int, True)}, str(path), "train.")
    sources = doc["data"].get("sources", [])
    if not all(isinstance(s, str) for s in sources):
        raise UserError(f"{path}: 'data.sources' should be a list of strings, got {sources!r}")
    return doc


def summary(path: str | Path) -> dict:
    """A ledger cell's summary.json, checked."""
    return check(read_json(path), SUMMARY, str(path))


def request(path: str | Path) -> dict:
    """A ledger cell's request.json, checked."""
    return check(read_json(path), REQUEST, str(path))


def fields(cls, values: dict, where: str, section: str) -> dict:
    """`values` (a stored config section) if every key is a field of dataclass `cls` and has its
    type; fields it lacks take their defaults later (a field added since the run started)."""
    return typed(values, typing.get_type_hints(cls), where, f"{section}.")


def typed(doc: dict, hints: dict, where: str, prefix: str = "") -> dict:
    """`doc` if every key is one of `hints` and its value fits the type there (int, float, bool,
    str, tuple[T, ...] or list[T] as a list, dict[str, T] as a table, X | None)."""
    for key, value in doc.items():
        if key not in hints:
            raise UserError(f"{where}: unknown key '{prefix}{key}'")
        if not _fits(value, hints[key]):
            hint = f' (write {key} = ["{value}"])' if isinstance(value, str) and hints[key] == list[str] else ""
            raise UserError(f"{where}: '{prefix}{key}' should be {_hint_name(hints[key])}, got {value!r}{hint}")
    return doc


def _is(value, kind) -> bool:
    kinds = kind if isinstance(kind, tuple) else (kind,)
    return isinstance(value, kinds) and not (isinstance(value, bool) and bool not in kinds)


def _name(kind) -> str:
    kinds = kind if isinstance(kind, tuple) else (kind,)
    names = {int: "an integer", float: "a number", str: "a string", dict: "an object", list: "a list", type(None): "null", bool: "true or false"}
    return " or ".join(dict.fromkeys(names[k] for k in kinds if not (k is int and float in kinds)))


def _fits(value, hint) -> bool:
    """Whether JSON `value` fits type `hint` (int, float, bool, str, tuple[T, ...], X | None)."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        return any(_fits(value, a) for a in args)
    if hint is type(None):
        return value is None
    if origin in (tuple, list):
        return isinstance(value, list) and all(_fits(v, args[0]) for v in value)
    if origin is dict:
        return isinstance(value, dict) and all(_fits(v, args[1]) for v in value.values())
    if hint is float:
        return _is(value, NUMBER) and not (isinstance(value, float) and math.isnan(value))
    return _is(value, hint)


def _hint_name(hint) -> str:
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_hint_name(a) for a in args)
    if origin in (tuple, list):
        return f"a list of {_hint_name(args[0]).removeprefix('an ').removeprefix('a ')}s"
    if origin is dict:
        return f"a table of {_hint_name(args[1]).removeprefix('an ').removeprefix('a ')}s"
    return "a table" if hint is dict else _name(hint)


# --- a ledger cell's checksums: checksums.json, written before request.json marks the cell done ---

CELL_FILES = ("config.json", "evals.csv", "summary.json")


def seal_cell(cell: Path, request: dict) -> None:
    """Write `cell`'s checksums.json: the sha256 of its files and of the request it records."""
    from bosa import atomic

    digests = {name: _sha256((cell / name).read_bytes()) for name in CELL_FILES}
    request = json.loads(json.dumps(request, default=atomic.jsonable))  # as request.json reads back
    atomic.write_json(cell / "checksums.json", {**digests, "request": _request_digest(request)})


def read_cell(cell: Path) -> tuple[dict, dict]:
    """(request, summary) of a ledger cell, each through its schema and both checksummed."""
    asked, scores = request(cell / "request.json"), summary(cell / "summary.json")
    check_cell(cell)
    return asked, scores


def check_cell(cell: Path) -> None:
    """Refuse a cell whose files differ from its checksums.json (a cell written before checksums: as is)."""
    path = cell / "checksums.json"
    if not path.exists():
        return
    digests = read_json(path)
    for name in CELL_FILES:
        if digests.get(name) != _sha256((cell / name).read_bytes()):
            raise UserError(f"{cell / name}: checksum mismatch with {path.name}: the cell was damaged or edited; train it again")
    if digests.get("request") != _request_digest(read_json(cell / "request.json")):
        raise UserError(f"{cell / 'request.json'}: checksum mismatch with {path.name}: the cell was damaged or edited; train it again")


def _request_digest(request: dict) -> str:
    return _sha256(json.dumps(request, sort_keys=True).encode())


def _sha256(data: bytes) -> str:
    import hashlib

    return hashlib.sha256(data).hexdigest()
