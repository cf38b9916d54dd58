"""The results ledger: what each finished run showed, a few KB each, kept in the repository.

A cell of the ledger is one run at one seed::

    results/<tier>/<suite>/<task>/<run>/seed<k>/
        request.json   what was asked: algo, data (names, fraction, sources), --set, tier and
                       the tier's values it sets (`budget`), seed
        config.json    the resolved configs and data record of the run (its run directory's)
        evals.csv      its target-env evaluations
        summary.json   final score, mean of the last K evaluations, the last logged training
                       metrics (Q, losses), wall time, tier, commit, data sha256, machine

Checkpoints never enter it. A cell whose `request.json` equals a new request is done: `bosa train
--ledger` and `bosa sweep --ledger` skip it, and a cell of another suite of the same tier with an
equal request is copied rather than trained again (one run can fill a column of two suites, e.g.
SPOT on the mix in Table 1 and in the development suite). The request names the data by its
recipe (zoo names or files, fraction, seeds) and each zoo name's shipped policies (`policy_tag`),
not by its rows' sha256, which varies across CPUs (docs/zoo.md): cells trained on other machines
add up, a re-exported zoo variant or a changed tier makes its cells stale, and `summary.json`
keeps each one's sha256 to pair them.
"""

from __future__ import annotations

import csv
import json
import math
import shutil
import subprocess
import time
import typing
from pathlib import Path

import bosa
from bosa import checkpoint

LAST_K = 3  # a run's score: its final evaluation, and the mean of its last K


def request(algo: str, target: str, target_fraction: float, sources, sets, tier: str, seed: int, env: str | None) -> dict:
    """What a run is asked to do, as the ledger compares it."""
    return {
        "algo": algo, "target": target, "target_fraction": float(target_fraction), "sources": list(sources),
        "set": list(sets), "tier": tier, "seed": int(seed), "env": env, "policies": policies([target, *sources]),
        "budget": budget(algo, tier, sets),
    }  # fmt: skip


def budget(algo: str, tier: str, sets) -> dict:
    """The tier's values (`bosa.engine.tiers`) of the settings `algo` has and no `--set` names."""
    from bosa import algos
    from bosa.engine import TrainConfig, tiers

    keys = {*typing.get_type_hints(algos.get(algo).Config), *typing.get_type_hints(TrainConfig)}
    named = {item.split("=", 1)[0].strip() for item in sets}
    return {k: v for k, v in tiers.tier_overrides(tier, keys).items() if k not in named}


def _trained_budget(cell: Path, asked: dict) -> dict:
    """The budget a cell ran with: its request's, or for a cell recorded before requests named
    one, its resolved config's values of the keys the budget has now."""
    if "budget" in asked:
        return asked["budget"]
    record = json.loads((cell / "config.json").read_text())
    values = {**record.get("train", {}), **record.get("config", {})}
    return {k: values.get(k) for k in budget(asked["algo"], asked["tier"], asked["set"])}


def policies(names) -> dict:
    """Each zoo name's shipped-policy tag (random data has none): which zoo export made its rows."""
    from bosa import zoo
    from bosa.data import is_augmentation
    from bosa.zoo import collect

    named = [n for n in names if isinstance(n, str) and not is_augmentation(n) and zoo.is_name(n)]
    return {n: collect.policy_tag(*collect.parse_name(n)).removeprefix("-policies") for n in named}


def current(cell: Path) -> bool:
    """Whether a cell's zoo datasets still come from the shipped policies and its tier's values
    are still the tier's. A stale cell (a zoo variant exported again since, a tier changed) is
    left out of reports, and the next sweep trains it again."""
    asked = json.loads((Path(cell) / "request.json").read_text())
    trained_on = asked.get("policies", {})
    return policies(list(trained_on)) == trained_on and _trained_budget(Path(cell), asked) == budget(asked["algo"], asked["tier"], asked["set"])


def cell_dir(ledger: str | Path, seed: int) -> Path:
    """The cell of `seed` below a run's ledger folder (`results/<tier>/<suite>/<task>/<run>`)."""
    return Path(ledger) / f"seed{seed}"


def holds(cell: Path, wanted: dict) -> bool:
    """Whether `cell` is finished with exactly this request (budget included)."""
    path, summary = cell / "request.json", cell / "summary.json"
    if not (path.exists() and summary.exists()):
        return False
    asked, wanted = json.loads(path.read_text()), json.loads(json.dumps(wanted))
    same = {k: v for k, v in asked.items() if k != "budget"} == {k: v for k, v in wanted.items() if k != "budget"}
    return same and _trained_budget(cell, asked) == wanted.get("budget", {})


def find(tier_root: str | Path, wanted: dict) -> Path | None:
    """A finished cell below `tier_root` (`results/<tier>`) with exactly this request, if any."""
    return next((c for c in cells(tier_root) if holds(c, wanted)), None)


def same_elsewhere(run_ledger: str | Path, wanted: dict) -> Path | None:
    """Another finished cell with this request, for a run recording into `run_ledger`
    (`results/<tier>/<suite>/<task>/<run>`): searched from the folder two above it, the tier's
    (or the whole ledger's for a suite without tasks; the request names the tier)."""
    return find(Path(run_ledger).parents[2], wanted)


def adopt(run_ledger: str | Path, seed: int, wanted: dict) -> Path | None:
    """Copy into the run's cell of `seed` the cell elsewhere that holds this request; the
    original's folder, or None if there is none."""
    same = same_elsewhere(run_ledger, wanted)
    if same is not None:
        copy_cell(same, cell_dir(run_ledger, seed))
    return same


def copy_cell(source: Path, cell: Path) -> dict:
    """Record in `cell` the run that `source` records (an equal request); its summary names the
    original in `copy_of`, so a table can count the run once. Returns the summary."""
    summary = json.loads((source / "summary.json").read_text())
    summary.setdefault("copy_of", source.relative_to(source.parents[4]).as_posix())  # a copy's copy names the original
    cell.mkdir(parents=True, exist_ok=True)
    for name in ("evals.csv", "config.json"):
        shutil.copyfile(source / name, cell / name)
    checkpoint.atomic_write_json(cell / "summary.json", summary)
    shutil.copyfile(source / "request.json", cell / "request.json")  # last: a cell without it is not done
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


def write(run_dir: Path, cell: Path, wanted: dict, commit: str | None = None) -> dict:
    """Record the finished run in `run_dir` as ledger cell `cell`; returns its summary. `commit`
    is the code the run trained with (`code_commit()` when it started; default: now)."""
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
    cell.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(run_dir / "evals.csv", cell / "evals.csv")
    record.pop("command", None)  # the command line names this machine's paths
    checkpoint.atomic_write_json(cell / "config.json", record)
    checkpoint.atomic_write_json(cell / "summary.json", summary)
    checkpoint.atomic_write_json(cell / "request.json", wanted)  # last: a cell without it is not done
    return summary


def cells(root: str | Path) -> list[Path]:
    """Every finished cell below `root`."""
    return sorted(p.parent for p in Path(root).rglob("request.json") if (p.parent / "summary.json").exists())
