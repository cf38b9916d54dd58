"""Figures as PNGs: learning curves, and the paper's figures of the ablations, the sensitivity
study and the quadruped, each drawn from a suite's cells."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from bosa import plotting
from bosa.results.runs import read_rows
from bosa.results.stats import mean_curve
from bosa.results.suites import Cell, columns, natural, tasks, values


def curve_label(name: str, evals: list[dict]) -> str:
    """A curve's legend entry; one that is a single point says so."""
    return f"{name} (1 evaluation)" if len(evals) == 1 else name


def learning_curves(curves: dict[str, list[dict]], path: Path, title: str) -> Path:
    """Normalized score against updates, a line per curve with a band of ± one std."""

    def draw(ax):
        for name, evals in curves.items():
            steps = [e["step"] for e in evals]
            mean = np.array([e["normalized_mean"] for e in evals])
            std = np.array([e["normalized_std"] for e in evals])
            if len(evals) == 1:  # a line needs two points: a marker with its ± std bar
                ax.errorbar(steps, mean, yerr=std, marker="o", markersize=6, capsize=4, label=curve_label(name, evals))
                continue
            ax.plot(steps, mean, marker="o", markersize=3, label=curve_label(name, evals))
            ax.fill_between(steps, mean - std, mean + std, alpha=0.2)

    return _figure(path, draw, "updates", "D4RL normalized score (target env)", title)


def task_curves(cells: list[Cell], folder: Path, suite: str) -> list[Path]:
    """One PNG per task: normalized score vs updates, mean ± std over seeds, a line per run."""
    written = []
    for task in tasks(cells):
        curves = {}
        for run, label in columns(suite, cells).items():
            seeds = [read_rows(c.folder / "evals.csv") for c in cells if c.task == task and c.run == run]
            if curve := mean_curve([evals for evals in seeds if evals]):
                curves[label] = curve
        written.append(learning_curves(curves, folder / f"curves-{task}.png", f"{suite}: {task}, mean ± std over seeds"))
    return written


def _figure(path: Path, draw, xlabel: str, ylabel: str, title: str) -> Path:
    fig, ax = plotting.axes()
    draw(ax)
    ax.set(xlabel=xlabel, ylabel=ylabel, title=title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    return plotting.save(fig, path)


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
    for (task, run), x in sorted(scores.items(), key=lambda kv: natural(kv[0][0] + " " + kv[0][1])):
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
