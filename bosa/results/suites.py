"""The ledger's current cells as a report reads them: by suite, task and run.

A suite is the folder above its tasks (`RESULTS/<tier>/<suite>/<task>/<run>/seed<k>/`); its
columns are its runs, the paper's first in the paper's order where it has one (`LAYOUT`).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bosa import schema
from bosa.results import ledger

LAYOUT = {  # the paper's columns: run name -> label, in its order
    "table1": {"spot-target": "SPOT 10%", "spot-mix": "SPOT mix", "bosa": "BOSA", "spot-full-target": "SPOT 100%"},
    "table2": {"finetune": "Finetune", "dara-bcq": "DARA-BCQ", "dara-cql": "DARA-CQL", "dara-mopo": "DARA-MOPO", "mabe": "MABE", "bosa": "BOSA"},
    "quadruped": {"bc": "BC", "spot": "SPOT", "dara": "DARA", "bosa": "BOSA"},
    "development": {"spot-target": "SPOT 10%", "spot-mix": "SPOT mix", "bosa": "BOSA"},
}  # fmt: skip


@dataclass(frozen=True)
class Cell:
    task: str
    run: str
    seed: int
    summary: dict
    folder: Path
    algo: str  # the request's algorithm
    sources: tuple = ()  # the request's sources: none for a run on the target alone


def suites(root: str | Path) -> dict[Path, list[Cell]]:
    """The current cells (`bosa.results.ledger.current`) below `root` by suite folder (the folder
    above their tasks): `root` may be the ledger or one suite of it."""
    found: dict[Path, list[Cell]] = {}
    for c in ledger.cells(root):  # a damaged cell is refused here, not left out as stale
        schema.read_cell(c)
    for c in filter(ledger.current, ledger.cells(root)):
        summary, request = schema.summary(c / "summary.json"), schema.request(c / "request.json")
        cell = Cell(c.parents[1].name, c.parent.name, int(c.name.removeprefix("seed")), summary, c, request["algo"], tuple(request["sources"]))
        found.setdefault(c.parents[2], []).append(cell)
    return found


def named(root: str | Path) -> dict[str, tuple[Path, list[Cell]]]:
    """`suites(root)` keyed by each suite folder's path below `root` (`cpu/table1`)."""
    return {Path(os.path.relpath(folder, root)).as_posix(): (folder, cells) for folder, cells in sorted(suites(root).items())}


def stale(root: str | Path) -> list[Path]:
    """The cells below `root` trained on zoo policies exported again since, left out of reports."""
    return [c for c in ledger.cells(root) if not ledger.current(c)]


def stale_note(cells: list[Path], root: Path) -> str:
    names = ", ".join(Path(os.path.relpath(c, root)).as_posix() for c in cells)
    return f"Left out, trained on zoo policies exported again since or at a tier changed since (the next sweep trains them again): {names}.\n"


def natural(name: str) -> tuple:
    """Sort key that orders numbers by value, reading the sweeps' `0p08` as 0.08: hopper-5pct before
    hopper-10pct, filter-threshold-0p01 before -0p08 before -0p1. Ties fall back to the text, so the
    order never depends on the order the cells were read in."""
    parts = re.split(r"(\d+(?:p\d+)?)", name)
    return [float(part.replace("p", ".")) if part[:1].isdigit() else part for part in parts], name


def columns(suite: str, cells: list[Cell]) -> dict[str, str]:
    """Run name -> column label: the paper's columns first (`LAYOUT`), then the other runs by name."""
    layout = LAYOUT.get(suite, {})
    present = {c.run for c in cells}
    rest = sorted(present - set(layout), key=natural)
    return {**{r: label for r, label in layout.items() if r in present}, **{r: r for r in rest}}


def tasks(cells: list[Cell]) -> list[str]:
    return sorted({c.task for c in cells}, key=natural)


def values(cells: list[Cell], key: str = "final_score") -> dict[tuple[str, str], np.ndarray]:
    """(task, run) -> the seeds' `key` from summary.json, in seed order."""
    found: dict[tuple[str, str], list] = {}
    for c in sorted(cells, key=lambda c: c.seed):
        found.setdefault((c.task, c.run), []).append(float(c.summary[key]))
    return {k: np.array(v) for k, v in found.items()}


def _machine(cell: Cell) -> tuple:
    """The machine's fields that decide a dataset's arrays (`bosa.zoo.provenance`), but the CPU's model name."""
    return tuple(sorted((k, str(v)) for k, v in cell.summary.get("machine", {}).items() if k not in ("cpu", "python")))


def _target_rows(cell: Cell) -> str | None:
    """The sha256 of the cell's target rows: recorded by its run, or its data's for a run on the target alone."""
    return cell.summary.get("target_sha256") or (cell.summary.get("data_sha256") if not cell.sources else None)


def pairing(a: Cell, b: Cell) -> str | None:
    """How seeds of `a` and `b` pair: "data" where the rows both trained on have one sha256 (D_mix's
    when both trained on it, else the target rows'), "machine" where a cell predates the target
    rows' sha256 and both builds ran on one kind of machine, None where the rows differ: a dataset
    rebuilt on another CPU can hold other rows (docs/zoo.md)."""
    if a.sources and b.sources:
        return "data" if a.summary.get("data_sha256") == b.summary.get("data_sha256") else None
    mine, theirs = _target_rows(a), _target_rows(b)
    if mine is not None and theirs is not None:
        return "data" if mine == theirs else None
    return "machine" if _machine(a) == _machine(b) else None
