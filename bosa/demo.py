"""`bosa demo`: the paper's core experiment on a budget a laptop CPU finishes in minutes.

Target: 10% of a hopper-medium dataset; source: a hopper-mass-medium dataset (the foot's mass
halved), both materialized from the shipped behavior-policy zoo. BOSA and SPOT train on the
naive mix, SPOT also on the target data alone; all are evaluated in the target env. Finished
runs are reused, so a second `bosa demo` only prints the table again. Ten minutes are too few to
show the paper's effect, so the demo says so and prints the results ledger's numbers beside its own.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bosa import algos, engine
from bosa.data import mix
from bosa.results import figures, readme, tables
from bosa.zoo import collect


@dataclass(frozen=True)
class DemoConfig:
    """Sizes chosen to finish in about 10 minutes on 2 CPU cores (the paper: 10⁶ updates, 10⁵ CVAE steps)."""

    target: str = "hopper-medium"
    source: str = "hopper-mass-medium"
    env: str = "hopper"
    target_size: int = 100_000  # before the 10% subset: 10k target transitions
    target_fraction: float = 0.1
    source_size: int = 100_000
    steps: int = 10_000
    cvae_steps: int = 2_000
    cvae_hidden: int = 256
    eval_every: int = 2_500
    seed: int = 0


LEDGER = Path(__file__).parent.parent / "results"  # the repository's results ledger (an editable install has it)
FULL_RUN = (
    "bosa train --algo bosa --target hopper-medium --target-fraction 0.1 "
    "--source hopper-mass-medium --steps 1000000 --seed 0"
)


def _runs(cfg: DemoConfig):
    short = [f"steps={cfg.steps}", f"eval_every={cfg.eval_every}", f"checkpoint_every={cfg.steps}", f"vae_steps={cfg.cvae_steps}", f"vae_hidden={cfg.cvae_hidden}"]  # fmt: skip
    return {
        "BOSA (mix)": ("bosa", True, [*short, f"transition_steps={cfg.cvae_steps}"]),
        "SPOT (mix)": ("spot", True, short),
        "SPOT (target only)": ("spot", False, short),
    }


def _evals(run_dir: Path) -> list[dict]:
    with open(run_dir / "evals.csv") as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def run(out: Path = Path("runs/demo"), cfg: DemoConfig = DemoConfig(), console=None) -> dict:
    from rich.console import Console
    from rich.table import Table

    console = console or Console()
    console.print(
        f"[bold]bosa demo[/bold]: {cfg.steps:,} updates per run and {cfg.cvae_steps:,}-step CVAEs of width "
        f"{cfg.cvae_hidden}: a short budget, NOT the paper's 10⁶ updates and 10⁵-step, 750-wide CVAEs.\n"
        f"Full run: [cyan]{FULL_RUN}[/cyan]"
    )
    target = collect.load_named(cfg.target, cfg.target_size, cfg.seed)
    target = target.subset(cfg.target_fraction, seed=cfg.seed)
    source = collect.load_named(cfg.source, cfg.source_size, cfg.seed)
    console.print(f"target: {len(target):,} transitions of {cfg.target}; source: {len(source):,} of {cfg.source}")
    results, extra = {}, {}
    for name, (algo_name, with_source, sets) in _runs(cfg).items():
        algo = algos.get(algo_name)
        config, train_cfg = engine.resolve(algo, sets, cfg.env, "medium")
        run_dir = out / name.lower().replace(" ", "-").replace("(", "").replace(")", "")
        data = mix(target, [source] if with_source else [])
        console.print(f"[bold]{name}[/bold] -> {run_dir}")
        engine.train(algo, data, cfg.env, run_dir, config, train_cfg, cfg.seed, resume=True, progress=True)
        results[name] = _evals(run_dir)
        if algo_name == "bosa":
            with np.load(run_dir / "columns-transition.npz") as f:
                passed = f["transition_logp"] > config.filter_threshold
            extra[name] = {"pass_source": passed[data.domain == 1].mean(), "pass_target": passed[data.domain == 0].mean()}
    table = Table(title=f"{cfg.env}: 10% target + source, {cfg.steps:,} updates, seed {cfg.seed}")
    for col in ("method", "final score", "mean of last 2 evals", "filter pass (source / target)"):
        table.add_column(col)
    for name, evals in results.items():
        final = evals[-1]
        last2 = np.mean([e["normalized_mean"] for e in evals[-2:]])
        passes = extra.get(name)
        table.add_row(
            name,
            f"{final['normalized_mean']:.1f} ± {final['normalized_std']:.1f}",
            f"{last2:.1f}",
            f"{passes['pass_source']:.2f} / {passes['pass_target']:.2f}" if passes else "-",
        )
    console.print(table)
    path = out / "learning_curves.png"
    figures.learning_curves(results, path, f"{cfg.env}: 10% target + {cfg.source} source (short budget)")
    console.print(f"learning curves: {path}")
    console.print(
        "This budget shows the pipeline, not the paper's effect: BOSA's transition ensemble and critics need far more "
        "steps than 10 minutes give (docs/validation.md), so its score here says little about BOSA."
    )
    _print_ledger(console)
    return results


def _print_ledger(console, root: Path = LEDGER):
    """The results ledger's development-task numbers (bosa's own, at a full tier), beside the demo's."""
    dev, rows = readme.development(root) if root.is_dir() else ([], [])
    if not rows:
        console.print(f"The results ledger ({root}) holds no development-task runs here; `bosa report results` shows it where it does.")
        return
    console.print(f"The results ledger ({root}), {tables.caption(dev, 'final score on the development tasks')}", soft_wrap=True)
    console.print(tables.markdown(rows), markup=False)
