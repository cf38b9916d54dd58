"""`bosa report`: report.md, report.tex and PNGs, of run folders or of the ledger's suites.

Run folders (`bosa train`, `bosa sweep` output) get one report in the first folder: a row per
group of seeds (`bosa.results.runs`) and their learning curves. A ledger gets one per suite, in
the suite's folder: its tables (`bosa.results.tables`), its learning curves per task and its
figures (`bosa.results.figures`); a stale cell is left out and named.
"""

from __future__ import annotations

from pathlib import Path

from bosa import atomic
from bosa.errors import UserError
from bosa.results import figures, runs, tables
from bosa.results.stats import REPS, SEED, THRESHOLD
from bosa.results.suites import Cell, stale, stale_note, suites


def write_runs(*roots: str | Path, last: int = 3) -> tuple[list[dict], Path]:
    """Summarize every run under `roots`; write report.md, report.tex, report.png into the first."""
    roots = [Path(r) for r in roots]
    if last < 1:
        raise UserError(f"--last must be at least 1, got {last}")
    if not roots:
        raise UserError("no runs folder given")
    root = roots[0]
    results = [r for d in roots for r in runs.collect(d, f"{d.name}/" if len(roots) > 1 else "")]
    rows = runs.summarize(results, last)
    atomic.write_bytes(root / "report.md", tables.markdown(rows).encode())
    atomic.write_bytes(root / "report.tex", tables.latex(rows).encode())
    figures.learning_curves(runs.mean_curves(results), root / "report.png", f"{root.name}: mean ± std over seeds")
    return rows, root


def write_suite(folder: Path, cells: list[Cell]) -> list[dict]:
    """report.md, report.tex and the PNGs of one suite into its folder; returns the final-score rows."""
    suite = folder.name
    k = ", ".join(str(n) for n in sorted({int(c.summary["k"]) for c in cells}))
    final, last = tables.table(cells, suite), tables.table(cells, suite, "last_k_mean")
    per_run, poi = tables.aggregates(cells, suite)
    diffs, diffs_last = tables.paired_differences(cells, suite), tables.paired_differences(cells, suite, "last_k_mean")
    q, audit = tables.q_levels(cells, suite), tables.filter_audits(cells)
    ci = f"95% stratified bootstrap CIs ({REPS} replicates, seed {SEED})"
    parts = [
        (final, tables.caption(cells, "Final score")), (last, tables.caption(cells, f"Mean of the last {k} evaluations")),
        (per_run, f"Over tasks, of each run's final scores: IQM and optimality gap (below {THRESHOLD:g}), {ci}."),
        *([(poi, f"Over the tasks where both ran: probability that BOSA's final score beats SPOT's on the mix, {ci}.")] if poi else []),
        *([(diffs, "Per task, each BOSA run's final score minus SPOT's at the seeds where both trained on the same rows, with a 95% Student-t CI over those n seeds.")] if diffs else []),
        *([(diffs_last, f"The same differences of the mean of the last {k} evaluations.")] if diffs_last else []),
        *([(q, "The critic's last logged mean Q: on its batch, or on the target rows and the source rows whose TD term BOSA's filter keeps or cuts, with the share of source rows it keeps.")] if q else []),
        *([(audit, tables.FILTER_AUDIT_CAPTION)] if audit else []),
    ]  # fmt: skip
    drawn = [*figures.task_curves(cells, folder, suite), *figures.FIGURES.get(suite, lambda *_: [])(cells, folder)]
    for old in set(folder.glob("*.png")) - set(drawn):  # a figure of cells no longer reported
        old.unlink()
    md = [f"# {suite}\n"] + [f"{text}\n\n{tables.markdown(rows)}" for rows, text in parts]
    md.append("Figures: " + ", ".join(f"[{p.name}]({p.name})" for p in drawn) + "\n")
    if left_out := stale(folder):
        md.append(stale_note(left_out, folder))
    atomic.write_bytes(folder / "report.md", "\n".join(md).encode())
    atomic.write_bytes(folder / "report.tex", "\n".join(tables.latex_table(rows, text) for rows, text in parts).encode())
    return final


def write_ledger(root: str | Path) -> dict[Path, list[dict]]:
    """Every suite's report below the ledger `root`; suite folder -> its final-score rows."""
    found = suites(root)
    if not found:
        raise UserError(f"{root}: no ledger cells (request.json and summary.json) below it")
    return {folder: write_suite(folder, cells) for folder, cells in sorted(found.items())}
