"""Reuse of finished pre-training phases across runs.

A pre-training phase's result is a deterministic function of the training rows, the seed, the
phase's position and settings (`Phase.identity`), the phases before it, and the code. Runs of a
sweep often share all of these: SPOT and BOSA on the same D_mix and seed fit the same behavior
CVAE; BOSA and its ablations fit the same 5-member transition ensemble (hours on a CPU). When a
phase's key matches one a finished run published, the engine copies that run's checkpoint, added
columns and metrics instead of recomputing them: the result is bit-identical, only wall time
differs (the run's `result.json` lists the reused phases).

The key hashes the code the phase computes with (`bosa.engine.phase_code`: the compute modules
and the algorithm modules that define the phase's functions), the JAX version and backend, so a
change to that code or another device starts afresh. Entries live in `$BOSA_DATA/pretrained/KEY/`
(or `$BOSA_REUSE_DIR`); deleting them is always safe.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from pathlib import Path

import jax

from bosa import atomic, files
from bosa.algos.api import Phase
from bosa.engine import phase_code
from bosa.paths import data_root


def root() -> Path:
    """$BOSA_REUSE_DIR, default $BOSA_DATA/pretrained."""
    return Path(os.environ.get("BOSA_REUSE_DIR", data_root() / "pretrained")).expanduser()


def first_key(data_sha256: str, seed: int, chunk: int) -> str:
    """The chain's start: what every phase of a run depends on (`chunk` sets the random keys)."""
    parts = (phase_code.installed_hash(), jax.__version__, jax.default_backend(), data_sha256, str(seed), str(chunk))
    return hashlib.sha256("|".join(parts).encode()).hexdigest()


def next_key(previous: str | None, index: int, phase: Phase) -> str | None:
    """The key of phase `index` given its predecessor's; None once a phase is not reusable."""
    if previous is None or phase.identity is None:
        return None
    parts = (previous, phase_code.installed_hash(phase_code.phase_modules(phase)), str(index), *map(str, settings(phase)))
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
        return files.matches(entry, json.loads((entry / "info.json").read_text()).get("sha256", {}))
    except (OSError, ValueError):
        return False


def copy_phase(src: Path, out: Path, name: str) -> Path:
    """Copy phase `name`'s columns and metrics from `src` (a cache entry or a run directory) into
    run directory `out`; return its checkpoint in `src`."""
    ckpt = Path("checkpoints") / f"{name}.ckpt"
    for rel in _files(src, name):
        if rel != ckpt:
            atomic.write_bytes(out / rel, (src / rel).read_bytes())
    return src / ckpt


def publish(key: str, out: Path, name: str) -> None:
    """Offer run `out`'s finished phase `name` to later runs (first publisher wins)."""
    entry = root() / key[:32]
    if entry.exists():
        return
    root().mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=root(), prefix=".tmp-"))
    names = [str(p) for p in _files(out, name)]
    for rel in names:
        (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(out / rel, tmp / rel)
    info = {"key": key, "phase": name, "from_run": str(out.resolve()), "files": names, "sha256": files.digests(tmp, names)}
    (tmp / "info.json").write_text(json.dumps(info, indent=2) + "\n")
    try:
        os.rename(tmp, entry)  # atomic; fails if another run published first
    except OSError:
        shutil.rmtree(tmp, ignore_errors=True)
