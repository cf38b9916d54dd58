"""Run folders as results: every run below one or more folders, grouped over seeds.

A group is a run folder's path with its seed removed (``NAME/seed3`` and ``NAME-seed3`` both
belong to ``NAME``), so `bosa sweep` output and `bosa train`'s default folders both group.
Given several folders (sweeps that share runs rather than train them twice), each group is
prefixed with its folder's name. Scores are D4RL-normalized in the target env: the last
evaluation of each seed and the mean of each seed's final `last` evaluations, then mean ± std
over seeds (population std). Once a group has finished seeds, its scores and curve use those
alone (a seed still at 20k updates would drag a mean and cut a curve short); until then, the
partial seeds at their latest evaluation. The `data` column names the rows each group trained
on (their sha256), so a reader sees which groups and seeds share one build of a dataset.
"""

from __future__ import annotations

import csv
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bosa import schema
from bosa.errors import UserError
from bosa.results.stats import mean_curve
from bosa.results.tables import mean_std, step_label

_SEED = re.compile(r"(?:^|/|-)seed(\d+)$")


@dataclass
class RunResult:
    group: str
    seed: int
    algo: str
    planned: int
    evals: list[dict]
    finished: bool
    wall_s: float | None
    last_metrics: dict
    reused: tuple[str, ...] = ()  # pre-training phases copied from an earlier run (bosa.engine.reuse)
    data: str = ""  # sha256 of the training rows (config.json): seeds pair only on the same rows


def read_rows(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with path.open() as f:
        return [{k: float(v) for k, v in row.items() if v != ""} for row in csv.DictReader(f)]


def collect(root: str | Path, prefix: str = "") -> list[RunResult]:
    """Every run below `root`; `prefix` goes in front of each group name."""
    root = Path(root)
    if not root.is_dir():
        raise UserError(f"{root}: no such folder")
    results = []
    for cfg in sorted(root.rglob("config.json")):
        run_dir = cfg.parent
        record = schema.run_config(cfg)
        rel = run_dir.relative_to(root).as_posix() if run_dir != root else run_dir.name
        group = prefix + (_SEED.sub("", rel) or root.name)
        result = schema.read_json(run_dir / "result.json") if (run_dir / "result.json").exists() else None
        metrics = read_rows(run_dir / "metrics.csv")
        results.append(
            RunResult(
                group, record["seed"], record["algo"], record["train"]["steps"], read_rows(run_dir / "evals.csv"),
                result is not None, result["wall_s"] if result else None, metrics[-1] if metrics else {},
                tuple(result.get("reused_phases", ())) if result else (), record["data"].get("sha256", ""),
            )  # fmt: skip
        )
    if not results:
        raise UserError(f"{root}: no runs (no config.json below it)")
    return results


def _groups(results: list[RunResult]) -> dict[str, list[RunResult]]:
    groups: dict[str, list[RunResult]] = {}
    for r in results:
        groups.setdefault(r.group, []).append(r)
    return groups


def _scored(runs: list[RunResult]) -> list[RunResult]:
    """The seeds a group's scores come from: the finished ones if any, else every evaluated one."""
    evaluated = [r for r in runs if r.evals]
    return [r for r in evaluated if r.finished] or evaluated


def data_builds(runs: list[RunResult]) -> str:
    """The training rows' sha256 (first 8 hex digits), and which seeds used which where they differ:
    the same dataset name built on another machine can hold other rows (docs/zoo.md), so two
    groups pair at a seed only where these match."""
    seeds: dict[str, list[int]] = {}
    for r in sorted(runs, key=lambda r: r.seed):
        seeds.setdefault(r.data[:8] or "?", []).append(r.seed)
    if len(seeds) == 1:
        return "-" if "?" in seeds else next(iter(seeds))
    return ", ".join(f"{h} (seed {', '.join(map(str, s))})" for h, s in seeds.items())


def summarize(results: list[RunResult], last: int = 3) -> list[dict]:
    """One row per group (in order of appearance), every value a display string."""
    rows = []
    for name, runs in _groups(results).items():
        scored = _scored(runs)
        steps = sorted({int(r.evals[-1]["step"]) for r in scored})
        pass_rate = lambda k: mean_std([100 * r.last_metrics[k] for r in runs if k in r.last_metrics])
        last_q = lambda k: mean_std([r.last_metrics[k] for r in runs if k in r.last_metrics])  # BOSA's critic where the filter keeps / cuts TD
        walls = [r.wall_s / 60 for r in runs if r.wall_s is not None]
        reused = sorted({p for r in runs for p in r.reused})  # their wall time is not in wall min / run
        rows.append({
            "run": name,
            "algo": ", ".join(sorted({r.algo for r in runs})),
            "seeds": f"{sum(r.finished for r in runs)}/{len(runs)} done",
            "data": data_builds(runs),
            "steps": "/".join(map(step_label, steps)) + f" of {step_label(max(r.planned for r in runs))}" if steps else "-",
            "last eval": mean_std([r.evals[-1]["normalized_mean"] for r in scored]),
            f"last-{last} mean": mean_std([np.mean([e["normalized_mean"] for e in r.evals[-last:]]) for r in scored]),
            "filter pass % src / tgt": f"{pass_rate('pass_source')} / {pass_rate('pass_target')}" if any("pass_source" in r.last_metrics for r in runs) else "-",
            "Q src passed / cut": f"{last_q('q_passed')} / {last_q('q_cut')}" if any("q_cut" in r.last_metrics for r in runs) else "-",
            "wall min / run": (f"{np.mean(walls):.1f}" + (f" (reused {', '.join(reused)})" if reused else "")) if walls else "-",
        })  # fmt: skip
    return rows


def mean_curves(results: list[RunResult]) -> dict[str, list[dict]]:
    """Per group: normalized score mean and std over its scored seeds (`_scored`), at the steps
    every one of them has reached."""
    curves = {name: mean_curve([r.evals for r in _scored(runs)]) for name, runs in _groups(results).items()}
    return {name: curve for name, curve in curves.items() if curve}
