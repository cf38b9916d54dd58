"""`bosa report RESULTS`: the paper's tables and figures from the results ledger (`bosa.ledger`).

Each suite (`RESULTS/<tier>/<suite>/<task>/<run>/seed<k>/`) gets `report.md` and `report.tex` in its
folder: a table of the runs' final scores and one of the mean of their last K evaluations, rows
= tasks and columns = runs (the paper's order where it has one), each cell `mean ± std (n)` over
the seeds (population std); then aggregates over tasks of each run's final scores: the
interquartile mean (IQM), the optimality gap (below 100 normalized) and P(BOSA > SPOT on the mix),
and per task each BOSA run's (a variant's too) paired difference to SPOT on the mix and on the
target alone, each with a 95% stratified bootstrap CI (Agarwal et al., "Deep RL at the edge of
the statistical precipice", 2021): a replicate resamples each task's seeds with replacement and
keeps every task. The bootstrap draws from a fixed seed, so a report is reproducible. Last, the
critics' last mean Q (for BOSA also on the source rows its filter keeps and cuts). PNGs beside
them: learning curves per task, the figures of the ablations (percent difference to the full
BOSA) and of the sensitivity study (score vs target fraction, score vs exp(threshold)), and the
quadruped's bar chart with its filmstrips.

`rliable` computes the same statistics but is not used: rliable 1.2.0 installs next to numpy
2.4.6 yet fails to import (its dependency arch 7.2.0 breaks on pandas 3), and it pulls pandas,
seaborn, statsmodels and arch for what `bootstrap` does in a few lines of numpy.
"""

from __future__ import annotations

import io
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bosa import checkpoint, ledger, report, schema
from bosa.errors import UserError

THRESHOLD = 100.0  # the optimality gap's target: an expert's normalized score
REPS, SEED = 2000, 0  # bootstrap replicates and their fixed seed
LAYOUT = {  # the paper's columns: run name -> label, in its order
    "table1": {"spot-target": "SPOT 10%", "spot-mix": "SPOT mix", "bosa": "BOSA", "spot-full-target": "SPOT 100%"},
    "table2": {"finetune": "Finetune", "dara-bcq": "DARA-BCQ", "dara-cql": "DARA-CQL", "dara-mopo": "DARA-MOPO", "mabe": "MABE", "bosa": "BOSA"},
    "quadruped": {"bc": "BC", "spot": "SPOT", "dara": "DARA", "bosa": "BOSA"},
    "development": {"spot-target": "SPOT 10%", "spot-mix": "SPOT mix", "bosa": "BOSA"},
}  # fmt: skip
DEVELOPMENT = ("hopper-mass-medium", "walker2d-joint-medium")  # the README's first table
README_START, README_END = "<!-- results:start -->", "<!-- results:end -->"


@dataclass(frozen=True)
class Cell:
    task: str
    run: str
    seed: int
    summary: dict
    folder: Path
    algo: str  # the request's algorithm


def suites(root: str | Path) -> dict[Path, list[Cell]]:
    """The current cells (`bosa.ledger.current`) below `root` by suite folder (the folder above
    their tasks): `root` may be the ledger or one suite of it."""
    found: dict[Path, list[Cell]] = {}
    for c in ledger.cells(root):  # a damaged cell is refused here, not left out as stale
        schema.read_cell(c)
    for c in filter(ledger.current, ledger.cells(root)):
        summary, algo = schema.summary(c / "summary.json"), schema.request(c / "request.json")["algo"]
        found.setdefault(c.parents[2], []).append(Cell(c.parents[1].name, c.parent.name, int(c.name.removeprefix("seed")), summary, c, algo))
    return found


def stale(root: str | Path) -> list[Path]:
    """The cells below `root` trained on zoo policies exported again since, left out of reports."""
    return [c for c in ledger.cells(root) if not ledger.current(c)]


def _stale_note(cells: list[Path], root: Path) -> str:
    names = ", ".join(Path(os.path.relpath(c, root)).as_posix() for c in cells)
    return f"Left out, trained on zoo policies exported again since or at a tier changed since (the next sweep trains them again): {names}.\n"


def _natural(name: str) -> tuple:
    """Sort key that orders numbers by value, reading the sweeps' `0p08` as 0.08: hopper-5pct before
    hopper-10pct, filter-threshold-0p01 before -0p08 before -0p1. Ties fall back to the text, so the
    order never depends on the order the cells were read in."""
    parts = re.split(r"(\d+(?:p\d+)?)", name)
    return [float(part.replace("p", ".")) if part[:1].isdigit() else part for part in parts], name


def columns(suite: str, cells: list[Cell]) -> dict[str, str]:
    """Run name -> column label: the paper's columns first (`LAYOUT`), then the other runs by name."""
    layout = LAYOUT.get(suite, {})
    present = {c.run for c in cells}
    rest = sorted(present - set(layout), key=_natural)
    return {**{r: label for r, label in layout.items() if r in present}, **{r: r for r in rest}}


def tasks(cells: list[Cell]) -> list[str]:
    return sorted({c.task for c in cells}, key=_natural)


def values(cells: list[Cell], key: str = "final_score") -> dict[tuple[str, str], np.ndarray]:
    """(task, run) -> the seeds' `key` from summary.json, in seed order."""
    found: dict[tuple[str, str], list] = {}
    for c in sorted(cells, key=lambda c: c.seed):
        found.setdefault((c.task, c.run), []).append(float(c.summary[key]))
    return {k: np.array(v) for k, v in found.items()}


def _number(v: float) -> str:
    """One decimal; three significant digits past 10⁵ (a diverged critic's Q)."""
    return f"{v:.3g}" if abs(v) >= 1e5 else f"{v:.1f}"


def mean_std_n(x: np.ndarray | None) -> str:
    return "-" if x is None or len(x) == 0 else f"{_number(x.mean())} ± {_number(x.std())} ({len(x)})"


def table(cells: list[Cell], suite: str, key: str = "final_score") -> list[dict]:
    """Rows = tasks, columns = runs, each cell `mean ± std (n)` of `key` over the seeds."""
    scores, cols = values(cells, key), columns(suite, cells)
    return [{"task": t, **{label: mean_std_n(scores.get((t, r))) for r, label in cols.items()}} for t in tasks(cells)]


def caption(cells: list[Cell], what: str) -> str:
    """What a table holds and the budget its cells ran at (tier, updates)."""
    tiers = ", ".join(sorted({c.summary["tier"] for c in cells}))
    steps = ", ".join(report.step_label(s) for s in sorted({int(c.summary["steps"]) for c in cells}))
    return f"{what}, D4RL-normalized in the target env: mean ± std (number of seeds); tier {tiers}, {steps} updates."


def iqm(x: np.ndarray) -> float:
    """Mean of the middle half (scipy's trim_mean(x, 0.25))."""
    x, cut = np.sort(x), int(0.25 * len(x))
    return float(x[cut : len(x) - cut].mean())


def optimality_gap(x: np.ndarray) -> float:
    return float(np.mean(THRESHOLD - np.minimum(x, THRESHOLD)))


def improvement(x: np.ndarray, y: np.ndarray) -> float:
    """P(X > Y) of one task's seeds, ties half (the Mann-Whitney U statistic over |X||Y|)."""
    return float(np.mean((x[:, None] > y[None]) + 0.5 * (x[:, None] == y[None])))


def bootstrap(metric, groups: list[tuple[np.ndarray, ...]], reps: int = REPS, seed: int = SEED) -> tuple[float, float, float]:
    """(point estimate, 95% CI) of `metric(groups)`; `groups` holds per task the seeds' scores of
    each run compared. Stratified: a replicate resamples each array's seeds with replacement."""
    rng = np.random.default_rng(seed)
    draw = lambda a: a[rng.integers(len(a), size=len(a))]
    replicates = [metric([tuple(draw(a) for a in g) for g in groups]) for _ in range(reps)]
    lo, hi = np.percentile(replicates, [2.5, 97.5])
    return metric(groups), float(lo), float(hi)


def _estimate(point: float, lo: float, hi: float, digits: int = 1) -> str:
    return f"{point:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def aggregates(cells: list[Cell], suite: str) -> tuple[list[dict], list[dict]]:
    """(IQM and optimality gap per run over its tasks, P(BOSA > SPOT mix) where both ran)."""
    scores, rows = values(cells), []
    pooled = lambda f: lambda groups: f(np.concatenate([a for (a,) in groups]))
    for run, label in columns(suite, cells).items():
        groups = [(a,) for (_, r), a in scores.items() if r == run]
        rows.append({
            "run": label, "tasks": str(len(groups)),
            "IQM [95% CI]": _estimate(*bootstrap(pooled(iqm), groups)),
            "optimality gap [95% CI]": _estimate(*bootstrap(pooled(optimality_gap), groups)),
        })  # fmt: skip
    pairs = [(scores[t, "bosa"], scores[t, "spot-mix"]) for t in tasks(cells) if (t, "bosa") in scores and (t, "spot-mix") in scores]
    mean_improvement = lambda groups: float(np.mean([improvement(x, y) for x, y in groups]))
    poi = [{"comparison": "P(BOSA > SPOT mix)", "tasks": str(len(pairs)), "estimate [95% CI]": _estimate(*bootstrap(mean_improvement, pairs), 2)}] if pairs else []
    return rows, poi


def data_build(cell: Cell) -> tuple:
    """What decides a dataset's arrays besides its seed: the machine's fields but its CPU's model
    name (`bosa.zoo.provenance`). A dataset rebuilt elsewhere can differ, so two cells pair only
    where their builds agree."""
    return tuple(sorted((k, str(v)) for k, v in cell.summary.get("machine", {}).items() if k not in ("cpu", "python")))


def paired_differences(cells: list[Cell], suite: str, key: str = "final_score") -> list[dict]:
    """Per task and BOSA run (a variant's too), its `key` (the final score, or `last_k_mean`: one
    evaluation's noise can move the final score by tens of points) minus SPOT's on the mix and on
    the target alone at the seeds both ran on data of one build (paired: a seed shares the phases'
    keys), with a 95% bootstrap CI over those seeds. A variant V is also set beside `spot-mix-V`
    and `spot-target-V`, SPOT with V's change (e.g. the same λ), where the suite has them, and
    beside the BOSA run it varies: the longest run P whose name V extends as `P-...` (`lam0.5`
    for `lam0.5-cons-0.1`, whose SPOT runs `spot-mix-lam0.5` are then its own too), else the
    defaults' `bosa`. That last difference is the one a default's choice rests on."""
    by_seed: dict[tuple[str, str], dict[int, tuple[float, tuple]]] = {}
    for c in cells:
        by_seed.setdefault((c.task, c.run), {})[c.seed] = (float(c.summary[key]), data_build(c))
    labels, rows = columns(suite, cells), []
    variants = [run for run in labels if run == "bosa" or any(c.run == run and c.algo == "bosa" for c in cells)]
    for task in tasks(cells):
        for run in variants:
            mine = by_seed.get((task, run), {})
            bases = [p for p in variants if run.startswith(f"{p}-")]
            changes = [run, *bases]
            spots = [f"spot-{data}-{change}" for change in changes for data in ("mix", "target")]
            base = [max(bases, key=len)] if bases else ["bosa"] if run != "bosa" else []
            for other in ("spot-mix", "spot-target", *spots, *base):
                theirs = by_seed.get((task, other), {})
                both = sorted(set(mine) & set(theirs))
                if not both:
                    continue
                seeds = [k for k in both if mine[k][1] == theirs[k][1]]
                row = {"task": task, "difference": f"{labels[run]} − {labels[other]}"}
                if seeds:
                    d = np.array([mine[k][0] - theirs[k][0] for k in seeds])
                    estimate = bootstrap(lambda groups: float(groups[0][0].mean()), [(d,)])
                    rows.append({**row, "seeds": str(len(seeds)), "mean [95% CI]": _estimate(*estimate)})
                if len(seeds) < len(both):
                    rows.append({**row, "seeds": f"{len(both) - len(seeds)} unpaired", "mean [95% CI]": "data built on another machine"})
    return rows


Q_METRICS = {"q": "Q (batch)", "q_target": "Q, target rows", "q_passed": "Q, source rows kept", "q_cut": "Q, source rows cut", "pass_source": "source rows kept, %"}


def q_levels(cells: list[Cell], suite: str) -> list[dict]:
    """Per task and run, the critic's last logged mean Q on its batch or, for BOSA, on the target
    rows and on the source rows whose TD term the filter keeps and cuts, with the share it keeps:
    `mean ± std (n)` over seeds."""
    rows = []
    for task in tasks(cells):
        for run, label in columns(suite, cells).items():
            mine = [c.summary.get("last_metrics", {}) for c in cells if c.task == task and c.run == run]
            found = {k: np.array([m[k] * (100 if k == "pass_source" else 1) for m in mine if m.get(k) is not None]) for k in Q_METRICS}
            if any(len(x) for x in found.values()):
                rows.append({"task": task, "run": label, **{name: mean_std_n(found[k]) for k, name in Q_METRICS.items()}})
    return rows


def curves(cells: list[Cell], folder: Path, suite: str) -> list[Path]:
    """One PNG per task: normalized score vs updates, mean ± std over seeds, a line per run."""
    written = []
    for task in tasks(cells):
        results = [
            report.RunResult(label, c.seed, c.run, c.summary["steps"], report._rows(c.folder / "evals.csv"), True, c.summary["wall_s"], {})
            for run, label in columns(suite, cells).items() for c in cells if c.task == task and c.run == run
        ]  # fmt: skip
        path = folder / f"curves-{task}.png"
        report.plot(report.curves(results), path, f"{suite}: {task}, mean ± std over seeds")
        written.append(path)
    return written


def _figure(path: Path, draw, xlabel: str, ylabel: str, title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    draw(ax)
    ax.set(xlabel=xlabel, ylabel=ylabel, title=title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    fig.tight_layout()
    buf = io.BytesIO()  # written whole or not at all
    fig.savefig(buf, dpi=120, format="png")
    checkpoint.atomic_write_bytes(path, buf.getvalue())
    plt.close(fig)
    return path


def ablation_figure(cells: list[Cell], folder: Path) -> list[Path]:
    """The paper's Figure 6: each ablation's percent difference to the full BOSA, per task."""
    scores = values(cells)
    ablations = [r for r in columns("ablations", cells) if r != "bosa"]
    shown = [t for t in tasks(cells) if (t, "bosa") in scores and scores[t, "bosa"].mean() != 0]

    def draw(ax):
        width = 0.8 / max(len(shown), 1)
        for i, t in enumerate(shown):
            base = scores[t, "bosa"].mean()
            pct = [100 * (scores[t, r].mean() - base) / abs(base) if (t, r) in scores else np.nan for r in ablations]
            ax.bar(np.arange(len(ablations)) + i * width, pct, width, label=t)
        ax.set_xticks(np.arange(len(ablations)) + width * (len(shown) - 1) / 2, ablations)
        ax.axhline(0, color="black", linewidth=0.8)

    if not shown or not ablations:
        return []
    return [_figure(folder / "ablations.png", draw, "ablation", "% difference to the full BOSA (mean final score)", "ablations vs BOSA")]


def sensitivity_figures(cells: list[Cell], folder: Path) -> list[Path]:
    """Score vs the target fraction (tasks BASE-Npct) for BOSA and SPOT on the mix, and score vs
    exp(threshold) of the runs policy-threshold-0p1 and filter-threshold-0p1 (0p1 = 0.1)."""
    scores, written = values(cells), []
    fractions: dict[tuple[str, str], list] = {}
    thresholds: dict[tuple[str, str], list] = {}
    for (task, run), x in sorted(scores.items(), key=lambda kv: _natural(kv[0][0] + " " + kv[0][1])):
        pct, th = re.fullmatch(r"(.+)-(\d+)pct", task), re.fullmatch(r"(policy|filter)-threshold-(\d+)p(\d+)", run)
        if pct and run in ("bosa", "spot-mix"):
            fractions.setdefault((pct[1], run), []).append((int(pct[2]), x))
        if th:
            thresholds.setdefault((th[1], task), []).append((float(f"{th[2]}.{th[3]}"), x))
    if fractions:
        written.append(_lines(folder / "sensitivity-fraction.png", fractions, "target data (% of the target dataset)", False))
    if thresholds:
        written.append(_lines(folder / "sensitivity-threshold.png", thresholds, "exp(threshold)", True))
    return written


def _lines(path: Path, lines: dict[tuple[str, str], list], xlabel: str, log: bool) -> Path:
    """One line of (x, seeds' scores) points per (group, name), with ± one std bars."""

    def draw(ax):
        for (group, name), pts in lines.items():
            pts = sorted(pts, key=lambda p: p[0])
            ys = [p[1] for p in pts]
            ax.errorbar([p[0] for p in pts], [y.mean() for y in ys], [y.std() for y in ys], marker="o", capsize=3, label=f"{group}: {name}")
        if log:
            ax.set_xscale("log")

    return _figure(path, draw, xlabel, "final normalized score, mean ± std over seeds", path.stem)


def quadruped_figures(cells: list[Cell], folder: Path) -> list[Path]:
    """The paper's quadruped figure: each run's final score as a bar (mean ± std, the seeds as
    dots); and the filmstrips in `FOLDER/filmstrips/` (`bosa render RUN_DIR --filmstrip --out
    results/quadruped/filmstrips`) stacked into one PNG, one policy per row."""
    scores, cols = values(cells), columns("quadruped", cells)

    def draw(ax):
        for i, t in enumerate(tasks(cells)):
            x = np.arange(len(cols)) + 0.8 * i / max(len(tasks(cells)), 1)
            ys = [scores.get((t, r), np.array([np.nan])) for r in cols]
            ax.bar(x, [y.mean() for y in ys], 0.8 / len(tasks(cells)), yerr=[y.std() for y in ys], capsize=4, label=t)
            for xi, y in zip(x, ys):
                ax.scatter(np.full(len(y), xi), y, color="black", s=10, zorder=3)
        ax.set_xticks(np.arange(len(cols)), list(cols.values()))

    written = [_figure(folder / "quadruped.png", draw, "algorithm", "final normalized score in the target A1", "quadruped")]
    strips = sorted((folder / "filmstrips").glob("*.png"))
    if strips:
        from PIL import Image

        images = [Image.open(p).convert("RGB") for p in strips]
        sheet = Image.new("RGB", (max(i.width for i in images), sum(i.height for i in images)), "white")
        for k, image in enumerate(images):
            sheet.paste(image, (0, sum(i.height for i in images[:k])))
        sheet.save(folder / "filmstrips.png")
        written.append(folder / "filmstrips.png")
    return written


FIGURES = {"ablations": ablation_figure, "sensitivity": sensitivity_figures, "quadruped": quadruped_figures}


def _latex_table(rows: list[dict], text: str) -> str:
    body = report.latex(rows)
    text = text.replace("%", "\\%").replace("±", "$\\pm$").replace("_", "\\_")
    return f"\\begin{{table}}[t]\n\\centering\n\\caption{{{text}}}\n{body}\\end{{table}}\n"


def write_suite(folder: Path, cells: list[Cell]) -> list[dict]:
    """report.md, report.tex and the PNGs of one suite into its folder; returns the final-score rows."""
    suite = folder.name
    k = ", ".join(str(n) for n in sorted({int(c.summary["k"]) for c in cells}))
    final, last = table(cells, suite), table(cells, suite, "last_k_mean")
    runs, poi = aggregates(cells, suite)
    diffs, diffs_last = paired_differences(cells, suite), paired_differences(cells, suite, "last_k_mean")
    q = q_levels(cells, suite)
    ci = f"95% stratified bootstrap CIs ({REPS} replicates, seed {SEED})"
    parts = [
        (final, caption(cells, "Final score")), (last, caption(cells, f"Mean of the last {k} evaluations")),
        (runs, f"Over tasks, of each run's final scores: IQM and optimality gap (below {THRESHOLD:g}), {ci}."),
        *([(poi, f"Over the tasks where both ran: probability that BOSA's final score beats SPOT's on the mix, {ci}.")] if poi else []),
        *([(diffs, f"Per task, each BOSA run's final score minus SPOT's at the seeds both ran, {ci} over those seeds.")] if diffs else []),
        *([(diffs_last, f"The same differences of the mean of the last {k} evaluations.")] if diffs_last else []),
        *([(q, "The critic's last logged mean Q: on its batch, or on the target rows and the source rows whose TD term BOSA's filter keeps or cuts, with the share of source rows it keeps.")] if q else []),
    ]  # fmt: skip
    figures = [*curves(cells, folder, suite), *FIGURES.get(suite, lambda *_: [])(cells, folder)]
    for old in set(folder.glob("*.png")) - set(figures):  # a figure of cells no longer reported
        old.unlink()
    md = [f"# {suite}\n"] + [f"{text}\n\n{report.markdown(rows)}" for rows, text in parts]
    md.append("Figures: " + ", ".join(f"[{p.name}]({p.name})" for p in figures) + "\n")
    if left_out := stale(folder):
        md.append(_stale_note(left_out, folder))
    checkpoint.atomic_write_bytes(folder / "report.md", "\n".join(md).encode())
    checkpoint.atomic_write_bytes(folder / "report.tex", "\n".join(_latex_table(rows, text) for rows, text in parts).encode())
    return final


def write(root: str | Path) -> dict[Path, list[dict]]:
    """Every suite's report below the ledger `root`; suite folder -> its final-score rows."""
    found = suites(root)
    if not found:
        raise UserError(f"{root}: no ledger cells (request.json and summary.json) below it")
    return {folder: write_suite(folder, cells) for folder, cells in sorted(found.items())}


def _named(root: str | Path) -> dict[str, tuple[Path, list[Cell]]]:
    """`suites(root)` keyed by each suite folder's path below `root` (`cpu/table1`)."""
    return {Path(os.path.relpath(folder, root)).as_posix(): (folder, cells) for folder, cells in sorted(suites(root).items())}


def development(root: str | Path) -> tuple[list[Cell], list[dict]]:
    """The development tasks' cells of every suite below `root`, and their table: a row per suite
    (`TIER/SUITE`) and run, a column per task, `mean ± std (n)` of the final score. A copied cell
    (`bosa.ledger.copy_cell`) counts once, in the suite that trained it."""
    found = {name: (folder, [c for c in cells if "copy_of" not in c.summary]) for name, (folder, cells) in _named(root).items()}
    dev = [c for _, cells in found.values() for c in cells if c.task in DEVELOPMENT]
    rows = [
        {"run": f"{name}: {label}", **{t: mean_std_n(values(cells).get((t, run))) for t in DEVELOPMENT}}
        for name, (folder, cells) in found.items() for run, label in columns(folder.name, cells).items()
        if any(c.run == run and c.task in DEVELOPMENT for c in cells)
    ]  # fmt: skip
    return dev, rows


def readme(root: str | Path, base: str | Path = ".") -> str:
    """The README's results block: the development tasks over every suite's runs, Table 1's
    tasks, and links to each suite's report (paths relative to `base`, the README's folder)."""
    found = _named(root)
    if not found:
        return (
            f"The results ledger (`{Path(os.path.relpath(root, base)).as_posix()}/`) holds no cells yet: `bosa sweep "
            "sweeps/table1.toml --tier cpu --ledger results --next 1` trains Table 1's next task at one seed into it.\n"
        )
    parts = []
    dev, rows = development(root)
    if rows:
        parts.append(f"{caption(dev, 'The development tasks: final score')}\n\n{report.markdown(rows)}")
    for name, (folder, cells) in found.items():
        if folder.name == "table1":
            parts.append(f"{caption(cells, f'Table 1 ({name}): final score')}\n\n{report.markdown(table(cells, 'table1'))}")
    links = ", ".join(f"[{s}]({Path(os.path.relpath(folder, base), 'report.md').as_posix()})" for s, (folder, _) in found.items())
    parts.append(f"Each suite's tables, aggregates (IQM, optimality gap, probability of improvement) and figures: {links}.\n")
    if left_out := stale(root):
        parts.append(_stale_note(left_out, Path(root)))
    return "\n".join(parts)


def update_readme(path: str | Path, root: str | Path) -> bool:
    """Rewrite the block between the results markers of the README at `path`; True if it changed."""
    path = Path(path)
    text = path.read_text()
    start, end = text.find(README_START), text.find(README_END)
    if start < 0 or end < start:
        raise UserError(f"{path}: no {README_START} ... {README_END} block")
    new = text[: start + len(README_START)] + "\n" + readme(root, path.parent) + text[end:]
    if new != text:
        checkpoint.atomic_write_bytes(path, new.encode())
    return new != text


def readme_block(path: str | Path) -> str:
    """The text between the README's results markers, as `update_readme` writes it."""
    text = Path(path).read_text()
    return text[text.index(README_START) + len(README_START) + 1 : text.index(README_END)]
