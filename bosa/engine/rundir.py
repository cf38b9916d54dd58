"""A run directory on disk: its record (config.json), CSV logs, resume checks and wall time.

    config.json              algorithm, resolved configs, data, env, seed: enough to resume
    metrics.csv              main phase, one row per chunk (mean over the chunk's updates)
    metrics-NAME.csv         pre-training phase NAME
    evals.csv                target-env evaluations with the D4RL normalized score
    columns-NAME.npz         per-transition columns a phase added (columns.json: their means)
    checkpoints/NAME.ckpt    latest state of each phase (atomic msgpack, no pickle, with its sha256)
    checkpoints/NAME.ckpt.prev  the one before it: --resume goes on from it if the latest is damaged
    tb/NAME/                 TensorBoard events of phase NAME (eval/* under main)
    result.json              written when the run finishes: steps, wall time, last evaluation
"""

from __future__ import annotations

import csv
import io
import json
import shutil
import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np

import bosa
from bosa import atomic, checkpoint, schema
from bosa.data import SOURCE, TARGET, fingerprint
from bosa.errors import UserError


class CsvLog:
    """Append-only CSV, one row per call; on resume, rows past the checkpoint are dropped first."""

    def __init__(self, path: Path, keep_until: int | None):
        self.path, self.fields = path, None
        if keep_until is not None and path.exists():
            rows = list(csv.DictReader(path.open()))
            kept = [r for r in rows if int(r["step"]) <= keep_until]
            if kept:
                self.fields = list(rows[0].keys())
                self._rewrite(kept)
            else:
                path.unlink()
        elif path.exists():
            path.unlink()

    def _rewrite(self, rows: list[dict]):
        """Replace the file (atomically) by `rows` under the header `self.fields`."""
        buf = io.StringIO()
        writer = csv.DictWriter(buf, self.fields)
        writer.writeheader()
        writer.writerows(rows)
        atomic.write_bytes(self.path, buf.getvalue().encode())

    @staticmethod
    def read(path: Path) -> list[dict]:
        """A log's rows (none if it does not exist)."""
        return list(csv.DictReader(path.open())) if path.exists() else []

    def write(self, row: dict):
        new = self.fields is None
        if new:
            self.fields = list(row)
        elif not row.keys() <= set(self.fields):  # a metric added since the run started: widen the header
            rows = list(csv.DictReader(self.path.open()))
            self.fields += [k for k in row if k not in self.fields]
            self._rewrite(rows)
        try:
            with self.path.open("a", newline="") as f:
                writer = csv.DictWriter(f, self.fields)
                if new:
                    writer.writeheader()
                writer.writerow(row)
        except OSError as err:  # a full disk: name the file
            raise OSError(err.errno, err.strerror, str(self.path)) from None


def chunk_means(metrics: dict) -> dict:
    """Mean of each metric over the steps where it was computed (NaN marks skipped steps)."""
    out = {}
    for k, v in metrics.items():
        v = np.asarray(v, np.float64)
        out[k] = float(np.nanmean(v)) if np.isfinite(v).any() else float("nan")
    return out


def run_record(algo, config, train_cfg, seed, env, data, data_info) -> dict:
    return {
        "algo": algo.name,
        "seed": seed,
        "env": env,
        "config": asdict(config),
        "train": asdict(train_cfg),
        "data": {
            **(data_info or {}),
            "n_target": int((data.domain == TARGET).sum()),
            "n_source": int((data.domain == SOURCE).sum()),
            "obs_dim": data.obs_dim,
            "act_dim": data.act_dim,
            "sha256": fingerprint(data),
        },
    }


def read_record(path: Path) -> dict:
    """A run's config.json through its schema: the record's sections by type, then the algorithm's
    and the engine's settings by field, type and range. A hand-edited or cut-short file is one
    line naming it and the key."""
    from bosa import algos
    from bosa.engine.config import TrainConfig, from_dict, validate

    record = schema.run_config(path)
    try:
        algo = algos.get(record["algo"], [f"base={record['config']['base']}"] if "base" in record["config"] else [])
    except UserError as err:
        raise UserError(f"{path}: 'algo': {err}") from None
    for section, cls in (("config", algo.Config), ("train", TrainConfig)):
        schema.fields(cls, record[section], str(path), section)
        try:
            validate(from_dict(cls, record[section]))
        except UserError as err:
            raise UserError(f"{path}: {section}.{err}") from None
    return record


def differences(a: dict, b: dict, prefix: str = "") -> dict:
    """{dotted key: (a value, b value)} where the record sections `b` defines differ."""
    out = {}
    for k, v in b.items():
        if isinstance(v, dict) and isinstance(a.get(k), dict):
            out.update(differences(a[k], v, f"{prefix}{k}."))
        elif a.get(k) != v:
            out[f"{prefix}{k}"] = (a.get(k), v)
    return out


def prepare_dir(out: Path, record: dict, resume: bool, defaults: dict) -> bool:
    """Write config.json for a new run, or check it matches when resuming. True if resuming.
    `defaults` ({section: {field: default}}) stand in for fields a run's bosa did not have yet: a
    setting added later defaults to what the code did before it existed."""
    path = out / "config.json"
    if path.exists():
        if not resume:
            raise UserError(f"{out} already holds a run; pass --resume to continue it or choose another --out")
        stored = read_record(path)
        new, defaults = json.loads(json.dumps([record, defaults], default=atomic.jsonable))
        stored |= {section: {**fields, **stored.get(section, {})} for section, fields in defaults.items()}
        new["train"]["steps"] = stored["train"]["steps"]  # extending a run with more steps is allowed
        changed = [f"{k} was {a!r}, now {b!r}" for k, (a, b) in differences(stored, new).items()]
        if changed:
            raise UserError(f"{out} was started differently ({'; '.join(changed[:3])}); use another --out")
        for stale in [*out.glob(".*.tmp"), *out.glob("checkpoints/.*.tmp")]:  # left by a write that was killed
            stale.unlink()
        atomic.write_json(path, {**stored, "train": record["train"]})
        return True
    out.mkdir(parents=True, exist_ok=True)
    atomic.write_json(
        path, {**record, "bosa_version": bosa.__version__, "command": " ".join(sys.argv)}
    )
    return False


def remove_unsaved(out: Path, before: set[Path]) -> None:
    """After a run failed before its first checkpoint, remove what it wrote (not what `out` held
    `before`): nothing is lost, and the corrected command is not refused as "already holds a run"."""
    if any((out / "checkpoints").glob("*.ckpt")):
        return
    for path in set(out.iterdir()) - before:
        shutil.rmtree(path) if path.is_dir() else path.unlink()


def snapshot(out: Path) -> dict:
    """What a refused command must leave as it was: config.json and result.json, and the
    checkpoints' identities (a command that saved none trained nothing)."""
    files = {name: (out / name).read_bytes() for name in ("config.json", "result.json") if (out / name).exists()}
    return {"files": files, "checkpoints": _checkpoint_stats(out)}


def restore_unchanged(out: Path, before: dict) -> None:
    """After a failed command that saved no checkpoint, put back config.json and result.json."""
    if not out.is_dir() or _checkpoint_stats(out) != before["checkpoints"]:
        return
    for name, data in before["files"].items():
        if not (out / name).exists() or (out / name).read_bytes() != data:
            atomic.write_bytes(out / name, data)


def _checkpoint_stats(out: Path) -> dict:
    return {p.name: (p.stat().st_ino, p.stat().st_mtime_ns, p.stat().st_size) for p in (out / "checkpoints").glob("*.ckpt")}


def recover_checkpoints(out: Path) -> list[str]:
    """Replace every damaged checkpoint of run `out` by its intact previous one; a note for each."""
    notes = []
    for ckpt in sorted((out / "checkpoints").glob("*.ckpt")):
        if checkpoint.recover(ckpt):
            notes.append(f"{ckpt}: damaged; resuming from the previous checkpoint (step {checkpoint.load_meta(ckpt).get('step')})")
    return notes


def column_summary(name: str, columns: dict, domain: np.ndarray) -> dict:
    out = {}
    for k, v in columns.items():
        v = np.asarray(v, np.float64).reshape(len(domain), -1).mean(-1)
        out[k] = {d: float(v[domain == i].mean()) for d, i in (("target", TARGET), ("source", SOURCE)) if (domain == i).any()}
    return {name: out}


def stored_wall_time(out: Path) -> float:
    """Seconds the run had spent up to its latest checkpoint (the time since then was lost)."""
    metas = [checkpoint.load_meta(p) for p in (out / "checkpoints").glob("*.ckpt")]
    return max((m.get("wall_s", 0.0) for m in metas), default=0.0)
