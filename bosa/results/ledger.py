"""The results ledger: what each finished run showed, a few KB each, kept in the repository.

A cell of the ledger is one run at one seed::

    results/<tier>/<suite>/<task>/<run>/seed<k>/
        request.json   what was asked: algo, data (names, fraction, sources), --set, tier, seed
        config.json    the resolved configs and data record of the run (its run directory's)
        evals.csv      its target-env evaluations
        summary.json   final score, mean of the last K evaluations, the last logged training
                       metrics (Q, losses), wall time, tier, commit, data sha256, machine
        checksums.json the sha256 of the files above and of the request: a damaged or edited cell is refused

Checkpoints never enter it. Two cells hold the same run when they agree on the algorithm, the
data (names or files, fraction, sources, each zoo name's shipped policies), the seed and every
setting the run trained with, however its `--set` spelled them: a cell's `config.json` pins the
settings, the request only names what differs from the defaults. A cell whose run a new request
asks for is done: `bosa train --ledger` and `bosa sweep --ledger` skip it, and one of another suite
of the ledger is copied rather than trained again (one run can fill a column of two suites, e.g.
SPOT on the mix in Table 1 and in the development suite, and the run a default names once it
changed). The data are named by recipe (`policy_tag` for zoo names), not by their rows' sha256,
which varies across CPUs (docs/zoo.md): cells trained on other machines add up, and
`summary.json` keeps each one's sha256 to pair them. A cell is stale when its own request no
longer asks for its run: a zoo variant it names was exported again, or a default it trained with
(an algorithm's, a task's, a tier's) changed.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import json
import math
import shutil
import subprocess
import time
from pathlib import Path

import bosa
from bosa import atomic, schema
from bosa.errors import UserError

LAST_K = 3  # a run's score: its final evaluation, and the mean of its last K


def request(algo: str, target: str, target_fraction: float, sources, sets, tier: str, seed: int, env: str | None) -> dict:
    """What a run is asked to do, as the ledger compares it."""
    return {
        "algo": algo, "target": target, "target_fraction": float(target_fraction), "sources": list(sources),
        "set": list(sets), "tier": tier, "seed": int(seed), "env": env, "policies": policies([target, *sources]),
    }  # fmt: skip


def policies(names) -> dict:
    """Each zoo name's shipped-policy tag (random data has none): which zoo export made its rows."""
    from bosa import zoo
    from bosa.data import is_augmentation
    from bosa.zoo import collect

    named = [n for n in names if isinstance(n, str) and not is_augmentation(n) and zoo.is_name(n)]
    return {n: collect.name_tag(n).removeprefix("-policies") for n in named}


SAME_RUN = ("algo", "target", "target_fraction", "sources", "seed", "env", "policies")  # and the settings


def settings(asked: dict) -> dict | None:
    """The configs a request resolves to today (the defaults, the task's, the tier's, then its
    --set), as `config.json` records them; None for a dataset file not on this machine, whose
    metadata names the task."""
    from bosa import algos, engine, zoo
    from bosa.zoo import collect

    target, file = asked["target"], Path(asked["target"]).expanduser()
    if zoo.is_name(target):
        env, quality = collect.parse_name(target)
    elif file.exists():
        env, quality = _file_task(str(file.resolve()), file.stat().st_mtime_ns)
    else:
        return None
    return _as_record(engine.resolve(algos.get(asked["algo"], asked["set"]), asked["set"], asked["env"] or env, quality, None, asked["tier"]))


@functools.lru_cache(maxsize=None)
def _file_task(path: str, mtime_ns: int) -> tuple[str | None, str | None]:
    """A dataset file's (env, quality) from its metadata, read once per version of the file."""
    from bosa import zoo

    metadata = zoo.load(path).metadata
    return metadata.get("env"), metadata.get("quality")


def _as_record(configs) -> dict:
    config, train = configs
    return json.loads(json.dumps({"config": dataclasses.asdict(config), "train": dataclasses.asdict(train)}))


@functools.lru_cache(maxsize=None)
def _code_defaults(algo: str, sets: tuple) -> dict:
    """The algorithm's own configs (no task, paper tier, no --set but a wrapper's base); read only."""
    from bosa import algos, engine

    return _as_record(engine.resolve(algos.get(algo, sets)))


def _trained_settings(cell: Path, asked: dict) -> dict:
    """The settings the cell of request `asked` trained with: its config.json's, a setting added
    to the code since at the code's default (the value a new setting keeps the earlier behavior with)."""
    record = schema.read_json(cell / "config.json")
    defaults = _code_defaults(asked["algo"], tuple(asked["set"]))
    return {part: {**defaults[part], **record[part]} for part in defaults}


def _holds_run(cell: Path, wanted: dict, wanted_settings: dict | None) -> bool:
    path = cell / "request.json"
    if not (path.exists() and (cell / "summary.json").exists()):
        return False
    try:  # a damaged cell holds no run: it is trained again
        schema.check_cell(cell)
        asked = schema.request(path)
        if wanted_settings is None:  # a dataset file not on this machine: its request alone
            return asked == wanted
        if any(asked.get(k) != wanted[k] for k in SAME_RUN):
            return False
        trained = _trained_settings(cell, asked)
    except UserError:
        return False
    return all(trained[part].get(k) == v for part, values in wanted_settings.items() for k, v in values.items())  # a setting removed since does not count


def holds(cell: Path, wanted: dict) -> bool:
    """Whether `cell` is finished with the run `wanted` asks for: the same algorithm, data and
    seed, and every setting `wanted` resolves to today."""
    return _holds_run(Path(cell), json.loads(json.dumps(wanted)), settings(wanted))


def current(cell: Path) -> bool:
    """Whether a cell's own request still asks for its run: its zoo datasets still come from the
    shipped policies and its settings are still what its request resolves to. A stale cell is
    left out of reports, and the next sweep trains it again."""
    cell = Path(cell)
    asked = schema.request(cell / "request.json")
    return holds(cell, {**asked, "policies": policies(list(asked["policies"]))})


def cell_dir(ledger: str | Path, seed: int) -> Path:
    """The cell of `seed` below a run's ledger folder (`results/<tier>/<suite>/<task>/<run>`)."""
    return Path(ledger) / f"seed{seed}"


def find(tier_root: str | Path, wanted: dict) -> Path | None:
    """A finished cell below `tier_root` (`results/<tier>`) with the run `wanted` asks for, if any."""
    wanted_settings = settings(wanted)
    wanted = json.loads(json.dumps(wanted))
    return next((c for c in cells(tier_root) if _holds_run(c, wanted, wanted_settings)), None)


def same_elsewhere(run_ledger: str | Path, wanted: dict) -> Path | None:
    """Another finished cell with the run `wanted` asks for, for a run recording into `run_ledger`
    (`results/<tier>/<suite>/<task>/<run>`): searched from the folder two above it, the tier's
    (or the whole ledger's for a suite without tasks; the request names the tier)."""
    return find(Path(run_ledger).parents[2], wanted)


def adopt(run_ledger: str | Path, seed: int, wanted: dict) -> Path | None:
    """Copy into the run's cell of `seed` the cell elsewhere that holds the run `wanted` asks for;
    the original's folder, or None if there is none."""
    same = same_elsewhere(run_ledger, wanted)
    if same is not None:
        copy_cell(same, cell_dir(run_ledger, seed), wanted)
    return same


def copy_cell(source: Path, cell: Path, wanted: dict) -> dict:
    """Record in `cell`, as asked by `wanted`, the run that `source` records; its summary names
    the original in `copy_of`, so a table can count the run once. Returns the summary."""
    summary = schema.read_json(source / "summary.json")
    summary.setdefault("copy_of", source.relative_to(source.parents[4]).as_posix())  # a copy's copy names the original
    cell.mkdir(parents=True, exist_ok=True)
    for name in ("evals.csv", "config.json"):
        shutil.copyfile(source / name, cell / name)
    atomic.write_json(cell / "summary.json", summary)
    schema.seal_cell(cell, wanted)
    atomic.write_json(cell / "request.json", wanted)  # last: a cell without it is not done
    return summary


def code_commit() -> str:
    """The code's git commit (with `+dirty` for uncommitted changes), or bosa's version outside git."""
    root = Path(bosa.__file__).parent.parent
    try:
        sha = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--", "bosa"], capture_output=True, text=True).stdout.strip()
        return sha + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return f"bosa {bosa.__version__}"


def scores(evals: list[dict], k: int = LAST_K) -> tuple[float, float]:
    """(final normalized score, mean of the last `k`)."""
    values = [float(r["normalized_mean"]) for r in evals]
    return values[-1], sum(values[-k:]) / len(values[-k:])


def last_metrics(run_dir: Path) -> dict:
    """The main phase's last logged training metrics (Q, losses; None where the batch had no such
    row), without the step and the rate."""
    path = Path(run_dir) / "metrics.csv"
    rows = list(csv.DictReader(path.open())) if path.exists() else []
    values = {k: float(v) for k, v in (rows[-1] if rows else {}).items() if k not in ("step", "updates_per_s") and v}
    return {k: v if math.isfinite(v) else None for k, v in values.items()}


def write(run_dir: Path, cell: Path, wanted: dict, commit: str | None = None, target_sha256: str | None = None) -> dict:
    """Record the finished run in `run_dir` as ledger cell `cell`; returns its summary. `commit`
    is the code the run trained with (`code_commit()` when it started; default: now);
    `target_sha256` the sha256 of its target rows, which pairs it with a run on the target alone."""
    from bosa.zoo import provenance

    run_dir = Path(run_dir)
    evals = list(csv.DictReader((run_dir / "evals.csv").open()))
    result = json.loads((run_dir / "result.json").read_text())
    record = json.loads((run_dir / "config.json").read_text())
    final, last_k = scores(evals)
    summary = {
        "final_score": final, "last_k_mean": last_k, "k": min(LAST_K, len(evals)), "evaluations": len(evals),
        "last_metrics": last_metrics(run_dir), "steps": result["steps"], "wall_s": result["wall_s"], "reused_phases": result["reused_phases"],
        "phase_steps": result.get("phase_steps", {}),
        "tier": record["train"].get("tier", "paper"), "commit": commit or code_commit(), "data_sha256": record["data"]["sha256"],
        "machine": provenance.machine(), "written": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }  # fmt: skip
    if target_sha256 is not None:
        summary["target_sha256"] = target_sha256
    if (run_dir / "filter.json").exists():  # BOSA's filter audit (`bosa.filter_audit`)
        summary["filter"] = json.loads((run_dir / "filter.json").read_text())
    cell.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(run_dir / "evals.csv", cell / "evals.csv")
    if (run_dir / "filter.png").exists():
        shutil.copyfile(run_dir / "filter.png", cell / "filter.png")
    record.pop("command", None)  # the command line names this machine's paths
    atomic.write_json(cell / "config.json", record)
    atomic.write_json(cell / "summary.json", summary)
    schema.seal_cell(cell, wanted)
    atomic.write_json(cell / "request.json", wanted)  # last: a cell without it is not done
    return summary


def cells(root: str | Path) -> list[Path]:
    """Every finished cell below `root`."""
    return sorted(p.parent for p in Path(root).rglob("request.json") if (p.parent / "summary.json").exists())
