"""Reuse of finished pre-training phases across runs.

A pre-training phase's result is a deterministic function of the training rows, the seed, the
phase's position and settings (`Phase.identity`), the phases before it, and the code. Runs of a
sweep often share all of these: SPOT and BOSA on the same D_mix and seed fit the same behavior
CVAE; BOSA and its ablations fit the same 5-member transition ensemble (hours on a CPU). When a
phase's key matches one a finished run published, the engine copies that run's checkpoint, added
columns and metrics instead of recomputing them: the result is bit-identical, only wall time
differs (the run's `result.json` lists the reused phases).

The key hashes the bosa code on a phase's compute path (its syntax tree: comments, docstrings and
layout are left out), the JAX version and backend, so a change to that code or another device
starts afresh. That path is every module but the drivers and the A1 env, which reaches a phase
only through the rows (`OUTSIDE_CODE_HASH`), and the algorithm modules, plus the algorithm
modules that define the phase's functions (`phase_modules`): editing IQL or BOSA's losses
(`bosa.py`) leaves BOSA's published ensemble valid, editing its filter (`transition_filter.py`)
invalidates that transition phase but not the behavior CVAE (built in `common.py`).
Entries live in `$BOSA_DATA/pretrained/KEY/` (or `$BOSA_REUSE_DIR`); deleting them is always safe.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import inspect
import json
import os
import shutil
import sys
import tempfile
from pathlib import Path
from types import ModuleType

import jax

import bosa
from bosa import checkpoint
from bosa.files import digests
from bosa.files import matches as files_match
from bosa.algos.api import Phase
from bosa.paths import data_root


def root() -> Path:
    """$BOSA_REUSE_DIR, default $BOSA_DATA/pretrained."""
    return Path(os.environ.get("BOSA_REUSE_DIR", data_root() / "pretrained")).expanduser()


# Modules that cannot change a pre-training phase's result once the data's sha256 is fixed: the
# command line, `bosa train`'s driver, reports, the ledger, sweeps, benchmarks, the demo,
# rendering, progress output, cost estimates, locks, evaluation in the env, and the zoo and data
# files (they only make the rows the data hash covers). Editing them keeps published phases
# valid, so a sweep that spans edits to them still shares its phases. Every other module, a new
# one included, is hashed.
OUTSIDE_CODE_HASH = (
    "cli.py", "train.py", "report.py", "ledger.py", "ledger_report.py", "sweep.py", "bench.py", "demo.py",
    "render.py", "progress.py", "rates.py", "engine/plan.py", "runlock.py", "evaluate.py", "errors.py",
    "zoo/", "data/__init__.py", "data/formats.py", "data/validate.py", "data/augment.py", "a1.py",
)  # fmt: skip


def _is_algorithm_module(rel: str) -> bool:
    return rel.startswith("algos/") and rel not in ("algos/api.py", "algos/common.py")


def _code(path: Path) -> bytes:
    """A module's syntax tree without docstrings (the tree already drops comments and layout), so
    editing documentation keeps published phases valid."""
    tree = ast.parse(path.read_bytes())
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and body:
            first = body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) and isinstance(first.value.value, str):
                node.body = body[1:]
    return ast.dump(tree).encode()


def code_hash(package: Path, algorithm_modules: tuple[str, ...] = ()) -> str:
    """sha256 of the code of the package's modules that a pre-training phase's computation runs:
    all but `OUTSIDE_CODE_HASH` and the algorithm modules not named in `algorithm_modules`."""
    h = hashlib.sha256()
    for path in sorted(package.rglob("*.py")):
        rel = path.relative_to(package).as_posix()
        if any(rel == x or (x.endswith("/") and rel.startswith(x)) for x in OUTSIDE_CODE_HASH):
            continue
        if _is_algorithm_module(rel) and rel not in algorithm_modules:
            continue
        h.update(rel.encode())
        h.update(_code(path))
    return h.hexdigest()


def _module_of(f) -> str:
    """The module defining callable `f`: a function's, a bound method's, or a callable object's
    class's. (A closure's captured callables are not followed: reusable phases are built from
    module-level code and dataclasses, `common.cvae_phase` and `dynamics`, never closures.)"""
    f = getattr(f, "__func__", f)
    return f.__module__ if inspect.isfunction(f) else type(f).__module__


def phase_modules(phase: Phase) -> tuple[str, ...]:
    """Package-relative paths of the algorithm modules that define `phase`'s functions, with the
    algorithm modules those reference (`from bosa.algos import mopo`), transitively."""
    todo = [_module_of(f) for f in (phase.init, phase.update, phase.finish) if f is not None]
    seen: set[str] = set()
    while todo:
        name = todo.pop()
        if name in seen or not (name == "bosa.algos" or name.startswith("bosa.algos.")) or name not in sys.modules:
            continue
        seen.add(name)
        for value in vars(sys.modules[name]).values():
            todo.append(value.__name__ if isinstance(value, ModuleType) else getattr(value, "__module__", None) or "")
    rel = lambda name: "algos/__init__.py" if name == "bosa.algos" else name.removeprefix("bosa.").replace(".", "/") + ".py"
    return tuple(sorted(r for r in map(rel, seen) if _is_algorithm_module(r)))


@functools.cache
def _code_hash(algorithm_modules: tuple[str, ...] = ()) -> str:
    return code_hash(Path(bosa.__file__).parent, algorithm_modules)


def first_key(data_sha256: str, seed: int, chunk: int) -> str:
    """The chain's start: what every phase of a run depends on (`chunk` sets the random keys)."""
    parts = (_code_hash(), jax.__version__, jax.default_backend(), data_sha256, str(seed), str(chunk))
    return hashlib.sha256("|".join(parts).encode()).hexdigest()


def next_key(previous: str | None, index: int, phase: Phase) -> str | None:
    """The key of phase `index` given its predecessor's; None once a phase is not reusable."""
    if previous is None or phase.identity is None:
        return None
    parts = (previous, _code_hash(phase_modules(phase)), str(index), *map(str, settings(phase)))
    return hashlib.sha256("|".join(parts).encode()).hexdigest()


def settings(phase: Phase) -> tuple:
    """What a phase computes beyond its data, seed, predecessors and code."""
    return phase.name, phase.steps, phase.batch_size, phase.rows, phase.members, phase.target_ratio, phase.identity, phase.early_stop


def _files(out: Path, name: str) -> list[Path]:
    """A phase's outputs inside a run directory, relative to it."""
    candidates = [Path("checkpoints") / f"{name}.ckpt", Path(f"columns-{name}.npz"), Path(f"metrics-{name}.csv")]
    return [p for p in candidates if (out / p).exists()]


def published(key: str) -> bool:
    """Whether the store holds a finished phase under `key`."""
    return (root() / key[:32] / "info.json").exists()


def fetch(key: str, out: Path, name: str) -> Path | None:
    """Copy a published phase's columns and metrics into run directory `out` and return its
    checkpoint, for the engine to load and save there with the run's own metadata; None if the
    phase was never published."""
    entry = root() / key[:32]
    if published(key) and not _intact(entry):
        shutil.rmtree(entry, ignore_errors=True)  # damaged: computed again, and published again
    return copy_phase(entry, out, name) if published(key) else None


def _intact(entry: Path) -> bool:
    """Whether a published phase's files match the digests its info.json recorded."""
    try:
        return files_match(entry, json.loads((entry / "info.json").read_text()).get("sha256", {}))
    except (OSError, ValueError):
        return False


def copy_phase(src: Path, out: Path, name: str) -> Path:
    """Copy phase `name`'s columns and metrics from `src` (a cache entry or a run directory) into
    run directory `out`; return its checkpoint in `src`."""
    ckpt = Path("checkpoints") / f"{name}.ckpt"
    for rel in _files(src, name):
        if rel != ckpt:
            checkpoint.atomic_write_bytes(out / rel, (src / rel).read_bytes())
    return src / ckpt


def publish(key: str, out: Path, name: str) -> None:
    """Offer run `out`'s finished phase `name` to later runs (first publisher wins)."""
    entry = root() / key[:32]
    if entry.exists():
        return
    root().mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=root(), prefix=".tmp-"))
    files = [str(p) for p in _files(out, name)]
    for rel in files:
        (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(out / rel, tmp / rel)
    info = {"key": key, "phase": name, "from_run": str(out.resolve()), "files": files, "sha256": digests(tmp, files)}
    (tmp / "info.json").write_text(json.dumps(info, indent=2) + "\n")
    try:
        os.rename(tmp, entry)  # atomic; fails if another run published first
    except OSError:
        shutil.rmtree(tmp, ignore_errors=True)
