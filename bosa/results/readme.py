"""The README's results block: rendered from the ledger between two markers, so the numbers a
reader sees are the ledger's."""

from __future__ import annotations

import os
from pathlib import Path

from bosa import atomic
from bosa.errors import UserError
from bosa.results.suites import Cell, columns, named, pairing, stale, stale_note, values
from bosa.results.tables import caption, markdown, mean_std_n, table

DEVELOPMENT = ("hopper-mass-medium", "walker2d-joint-medium")  # the block's first table
START, END = "<!-- results:start -->", "<!-- results:end -->"


def development(root: str | Path) -> tuple[list[Cell], list[dict]]:
    """The development tasks' cells of every suite below `root`, and their table: a row per suite
    (`TIER/SUITE`) and run, a column per task, `mean ± std (n)` of the final score. A copied cell
    (`bosa.results.ledger.copy_cell`) counts once, in the suite that trained it."""
    found = {name: (folder, [c for c in cells if "copy_of" not in c.summary]) for name, (folder, cells) in named(root).items()}
    dev = [c for _, cells in found.values() for c in cells if c.task in DEVELOPMENT]
    rows = [
        {"run": f"{name}: {label}", **{t: mean_std_n(values(cells).get((t, run))) for t in DEVELOPMENT}}
        for name, (folder, cells) in found.items() for run, label in columns(folder.name, cells).items()
        if any(c.run == run and c.task in DEVELOPMENT for c in cells)
    ]  # fmt: skip
    return dev, rows


def render(root: str | Path, base: str | Path = ".") -> str:
    """The README's results block: the development tasks over every suite's runs, Table 1's
    tasks, and links to each suite's report (paths relative to `base`, the README's folder)."""
    found = named(root)
    if not found:
        return (
            f"The results ledger (`{Path(os.path.relpath(root, base)).as_posix()}/`) holds no cells yet: `bosa sweep "
            "sweeps/table1.toml --tier cpu --ledger results --next 1` trains Table 1's next task at one seed into it.\n"
        )
    parts = []
    dev, rows = development(root)
    if rows:
        parts.append(f"{caption(dev, 'The development tasks: final score')}\n\n{markdown(rows)}")
    for name, (folder, cells) in found.items():
        if folder.name == "table1":
            parts.append(f"{caption(cells, f'Table 1 ({name}): final score')}\n\n{markdown(table(cells, 'table1'))}")
            if note := unpaired(cells):
                parts.append(note)
    links = ", ".join(f"[{s}]({Path(os.path.relpath(folder, base), 'report.md').as_posix()})" for s, (folder, _) in found.items())
    parts.append(f"Each suite's tables, aggregates (IQM, optimality gap, probability of improvement) and figures: {links}.\n")
    if left_out := stale(root):
        parts.append(stale_note(left_out, Path(root)))
    return "\n".join(parts)


def unpaired(cells: list[Cell]) -> str:
    """A line naming the seeds at which BOSA and a SPOT column of a row trained on other rows
    (`suites.pairing`), so the row compares builds, not methods; "" where every seed pairs."""
    at = {(c.task, c.run, c.seed): c for c in cells}
    found = [
        f"{task} seed {seed} (BOSA and {other})"
        for (task, run, seed), c in sorted(at.items()) if run == "bosa"
        for other in ("spot-mix", "spot-target") if (task, other, seed) in at and pairing(c, at[task, other, seed]) is None
    ]  # fmt: skip
    return f"Not paired, trained on rows of other builds: {', '.join(found)}.\n" if found else ""


def update(path: str | Path, root: str | Path) -> bool:
    """Rewrite the block between the results markers of the README at `path`; True if it changed."""
    path = Path(path)
    text = path.read_text()
    start, end = text.find(START), text.find(END)
    if start < 0 or end < start:
        raise UserError(f"{path}: no {START} ... {END} block")
    new = text[: start + len(START)] + "\n" + render(root, path.parent) + text[end:]
    if new != text:
        atomic.write_bytes(path, new.encode())
    return new != text


def block(path: str | Path) -> str:
    """The text between the README's results markers, as `update` writes it."""
    text = Path(path).read_text()
    return text[text.index(START) + len(START) + 1 : text.index(END)]
