"""Tables as text: markdown and LaTeX, and the suites' tables a report holds.

A suite's tables have rows = tasks and columns = runs, each cell `mean ± std (n)` over the seeds
(population std): its final scores and the mean of its last K evaluations; then aggregates over
tasks of each run's final scores (IQM, optimality gap, P(BOSA > SPOT on the mix)); per task each
BOSA run's paired difference to SPOT (`paired_differences`); and the critics' last mean Q.
"""

from __future__ import annotations

import numpy as np

from bosa.results.stats import bootstrap, improvement, iqm, optimality_gap, t_interval
from bosa.results.suites import Cell, columns, pairing, tasks, values


def step_label(n: int) -> str:
    """200000 -> "200k", so step counts fit a terminal's table; other counts stay exact."""
    return f"{n // 1000}k" if n and n % 1000 == 0 else str(n)


def mean_std(xs) -> str:
    """`mean ± std` of the finite values among `xs`, "-" where there are none."""
    xs = np.asarray([x for x in xs if x is not None and np.isfinite(x)], np.float64)
    if len(xs) == 0:
        return "-"
    return f"{xs.mean():.1f} ± {xs.std():.1f}"


def _number(v: float) -> str:
    """One decimal; three significant digits past 10⁵ (a diverged critic's Q)."""
    return f"{v:.3g}" if abs(v) >= 1e5 else f"{v:.1f}"


def mean_std_n(x: np.ndarray | None) -> str:
    """`mean ± std (n)` of the seeds' values, "-" where there are none."""
    return "-" if x is None or len(x) == 0 else f"{_number(x.mean())} ± {_number(x.std())} ({len(x)})"


def estimate(point: float, lo: float, hi: float, digits: int = 1) -> str:
    return f"{point:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def markdown(rows: list[dict]) -> str:
    cols = list(rows[0])
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(r[c] for c in cols) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def latex(rows: list[dict]) -> str:
    cols = list(rows[0])
    esc = lambda s: s.replace("\\", "\\textbackslash{}").replace("_", "\\_").replace("%", "\\%").replace("&", "\\&").replace("±", "$\\pm$")
    lines = ["\\begin{tabular}{l" + "r" * (len(cols) - 1) + "}", "\\toprule", " & ".join(esc(c) for c in cols) + " \\\\", "\\midrule"]
    lines += [" & ".join(esc(r[c]) for c in cols) + " \\\\" for r in rows]
    return "\n".join([*lines, "\\bottomrule", "\\end{tabular}"]) + "\n"


def latex_table(rows: list[dict], text: str) -> str:
    body = latex(rows)
    text = text.replace("%", "\\%").replace("±", "$\\pm$").replace("_", "\\_")
    return f"\\begin{{table}}[t]\n\\centering\n\\caption{{{text}}}\n{body}\\end{{table}}\n"


def table(cells: list[Cell], suite: str, key: str = "final_score") -> list[dict]:
    """Rows = tasks, columns = runs, each cell `mean ± std (n)` of `key` over the seeds."""
    scores, cols = values(cells, key), columns(suite, cells)
    return [{"task": t, **{label: mean_std_n(scores.get((t, r))) for r, label in cols.items()}} for t in tasks(cells)]


def caption(cells: list[Cell], what: str) -> str:
    """What a table holds and the budget its cells ran at (tier, updates)."""
    tiers = ", ".join(sorted({c.summary["tier"] for c in cells}))
    steps = ", ".join(step_label(s) for s in sorted({int(c.summary["steps"]) for c in cells}))
    return f"{what}, D4RL-normalized in the target env: mean ± std (number of seeds); tier {tiers}, {steps} updates."


def aggregates(cells: list[Cell], suite: str) -> tuple[list[dict], list[dict]]:
    """(IQM and optimality gap per run over its tasks, P(BOSA > SPOT mix) where both ran)."""
    scores, rows = values(cells), []
    pooled = lambda f: lambda groups: f(np.concatenate([a for (a,) in groups]))
    for run, label in columns(suite, cells).items():
        groups = [(a,) for (_, r), a in scores.items() if r == run]
        rows.append({
            "run": label, "tasks": str(len(groups)),
            "IQM [95% CI]": estimate(*bootstrap(pooled(iqm), groups)),
            "optimality gap [95% CI]": estimate(*bootstrap(pooled(optimality_gap), groups)),
        })  # fmt: skip
    pairs = [(scores[t, "bosa"], scores[t, "spot-mix"]) for t in tasks(cells) if (t, "bosa") in scores and (t, "spot-mix") in scores]
    mean_improvement = lambda groups: float(np.mean([improvement(x, y) for x, y in groups]))
    poi = [{"comparison": "P(BOSA > SPOT mix)", "tasks": str(len(pairs)), "estimate [95% CI]": estimate(*bootstrap(mean_improvement, pairs), 2)}] if pairs else []
    return rows, poi


def paired_differences(cells: list[Cell], suite: str, key: str = "final_score") -> list[dict]:
    """Per task and BOSA run (a variant's too), its `key` (the final score, or `last_k_mean`: one
    evaluation's noise can move the final score by tens of points) minus SPOT's on the mix and on
    the target alone at the seeds where both trained on the same rows (`suites.pairing`: a seed
    shares the phases' keys), with a 95% Student-t CI over those n seeds. A variant V is also set
    beside `spot-mix-V` and `spot-target-V`, SPOT with V's change (e.g. the same λ), where the suite
    has them, and beside the BOSA run it varies: the longest run P whose name V extends as `P-...`
    (`lam0.5` for `lam0.5-cons-0.1`, whose SPOT runs `spot-mix-lam0.5` are then its own too), else
    the defaults' `bosa`. That last difference is the one a default's choice rests on. Seeds on
    other rows are counted as unpaired; seeds paired by machine, not by the rows' sha256 (cells
    that predate it), are marked."""
    by_seed: dict[tuple[str, str], dict[int, Cell]] = {}
    for c in cells:
        by_seed.setdefault((c.task, c.run), {})[c.seed] = c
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
                how = {k: pairing(mine[k], theirs[k]) for k in both}
                seeds = [k for k in both if how[k] is not None]
                row = {"task": task, "difference": f"{labels[run]} − {labels[other]}"}
                if seeds:
                    d = np.array([float(mine[k].summary[key]) - float(theirs[k].summary[key]) for k in seeds])
                    by_machine = sum(how[k] == "machine" for k in seeds)
                    n = f"{len(seeds)}" + (f" ({by_machine} by machine)" if by_machine else "")
                    ci = t_interval(d)
                    rows.append({**row, "seeds": n, "mean [95% CI]": estimate(*ci) if ci else f"{d.mean():.1f} (n = 1, no interval)"})
                if len(seeds) < len(both):
                    rows.append({**row, "seeds": f"{len(both) - len(seeds)} unpaired", "mean [95% CI]": "trained on other rows"})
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


FILTER_AUDIT_CAPTION = (
    "BOSA's learned filter against the simulator (`bosa.filter_audit`), mean over the seeds (n): the share of rows it "
    "passes among the target rows its ensemble was fitted on, target rows held out (its early-stopping holdout; the "
    "target dataset's rows outside the run's subset) and source rows; for cutting as a detector of a true one-step "
    "mismatch above τ = the tolerance of an exact decoder and τ/100, the AUROC of −log T̂ (restorable source rows; "
    "- where no row is past τ); the pass rate of the nearest and the farthest fifth of the source rows by distance "
    "to the nearest fitted target state, beside the median distance of held-out target rows."
)


def filter_audits(cells: list[Cell]) -> list[dict]:
    """Per task and BOSA run with a filter audit in its cells, the audit's figures over seeds."""
    rows, groups = [], {}
    for c in cells:
        if "filter" in c.summary:
            groups.setdefault((c.task, c.run), []).append(c.summary["filter"])
    pct = lambda xs: f"{100 * np.mean(xs):.1f}" if xs else "-"
    mean = lambda xs, f="{:.2f}": f.format(np.mean(xs)) if xs else "-"
    for (task, run), audits in sorted(groups.items()):
        got = lambda f: [v for a in audits if (v := f(a)) is not None]
        detect = lambda i: got(lambda a: a["oracle"]["detection"][i]["auroc"] if a["oracle"] else None)
        rows.append({
            "task": task, "run": run, "n": str(len(audits)),
            "pass: fitted / held-out / outside / source, %": " / ".join(pct(got(lambda a, k=k: a["pass"].get(k))) for k in ("target_fitted", "target_holdout", "target_outside", "source")),
            "AUROC at τ, τ/100": f"{mean(detect(0))}, {mean(detect(-1))}",
            "source past τ, %": pct(got(lambda a: a["oracle"].get("above") if a["oracle"] else None)),
            "pass near / far, %": f"{pct(got(lambda a: a['novelty']['bins'][0]['pass']))} / {pct(got(lambda a: a['novelty']['bins'][-1]['pass']))}",
            "distance: source / held-out target": f"{mean(got(lambda a: a['novelty']['source_median']))} / {mean(got(lambda a: a['novelty']['target_outside_median']))}",
        })  # fmt: skip
    return rows
