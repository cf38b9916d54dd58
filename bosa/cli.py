"""The `bosa` command line. Each command is a thin shell over the library."""

from __future__ import annotations

import contextlib
import signal
import sys
from pathlib import Path

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from bosa import runlock
from bosa.errors import UserError

app = typer.Typer(
    help="bosa: cross-domain offline RL (BOSA and baselines) on shifted MuJoCo envs.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
data_app = typer.Typer(help="Datasets: list, make, info, validate, convert.", no_args_is_help=True)
app.add_typer(data_app, name="data")
zoo_app = typer.Typer(help="Behavior-policy zoo: train SAC per variant, export snapshots.", no_args_is_help=True)
app.add_typer(zoo_app, name="zoo")
console = Console()


@app.command("envs")
def envs_cmd():
    """List base envs, the shift kinds and what each paper preset changes."""
    from bosa import envs

    table = Table(title="environments and presets")
    for col in ("variant", "gymnasium id", "obs/act dims", "changes"):
        table.add_column(col)
    for base, gym_id in envs.BASE_ENVS.items():
        obs_dim, act_dim = envs.spaces(base)
        table.add_row(base, gym_id, f"{obs_dim}/{act_dim}", "(target)")
        for preset in envs.PRESETS:
            variant = f"{base}-{preset}"
            table.add_row(variant, f"bosa/{variant}-v0", "", escape("; ".join(envs.describe(variant))))
    console.print(table)
    kinds = Table(title="shift kinds (compose with '-', e.g. hopper-mass-friction=0.5)")
    kinds.add_column("shift")
    kinds.add_column("meaning")
    for kind, meaning in envs.SHIFT_KINDS.items():
        kinds.add_row(kind, meaning)
    console.print(kinds)


@zoo_app.command("train")
def zoo_train_cmd(
    variant: str,
    steps: int = typer.Option(1_000_000, help="env steps (= SAC updates)"),
    resume: bool = typer.Option(False, help="continue the run in the output folder"),
    seed: int = typer.Option(0),
    out: str = typer.Option(None, help="run folder (default $BOSA_DATA/zoo-runs/VARIANT)"),
):
    """Train SAC in VARIANT; checkpoints, snapshots with eval returns, curve.png."""
    from bosa import envs
    from bosa.zoo import sac

    envs.parse_variant(variant)
    summary = sac.train(
        variant,
        steps,
        sac.Config(seed=seed),
        out=out,
        resume=resume,
        progress=console.is_terminal,
        log=console.log if console.is_terminal else (lambda msg: print(msg, flush=True)),
    )
    console.print(summary)


@zoo_app.command("export")
def zoo_export_cmd(
    variant: str,
    run: str = typer.Option(None, help="run folder (default $BOSA_DATA/zoo-runs/VARIANT)"),
    out: str = typer.Option(None, help="policies folder (default: the package's bosa/zoo/policies)"),
    replay_snapshots: int = typer.Option(8, help="K snapshots that regenerate medium-replay"),
):
    """Export medium, expert and K replay snapshots (float16) with a sha256 manifest."""
    from bosa.zoo import collect

    manifest = collect.export(variant, run_dir=run, out_dir=out, k=replay_snapshots, log=console.log)
    console.print({k: manifest[k] for k in ("variant", "steps", "medium", "expert")})


@zoo_app.command("status")
def zoo_status_cmd():
    """Training runs under $BOSA_DATA/zoo-runs and shipped policies."""
    from bosa.zoo import collect

    collect.print_status(console)


@data_app.command("list")
def data_list_cmd():
    """Every dataset name the zoo can make, and whether it is cached."""
    from bosa.zoo import collect

    table = Table(title="zoo datasets")
    for col in ("name", "available", "cached (size/seed)"):
        table.add_column(col)
    for row in collect.list_names():
        table.add_row(row["name"], row["available"], row["cached"])
    console.print(table)


@data_app.command("make")
def data_make_cmd(
    name: str,
    size: int = typer.Option(None, help="transitions (default: D4RL's size)"),
    seed: int = typer.Option(0),
):
    """Materialize a zoo dataset deterministically into $BOSA_DATA/datasets."""
    from bosa.zoo import collect

    path = collect.make(name, size=size, seed=seed, log=console.log)
    console.print(f"{path}")


DATASET_HELP = "dataset: FILE.hdf5 / FILE.h5 (D4RL), FILE.npz, or a Minari id (ns/name-v0) or path"


def _load_dataset(path: str, env: str | None = None, max_episode_steps: int | None = None):
    """Load and validate; a malformed dataset ends in one `error:` line per problem and exit 2."""
    from bosa.data import ValidationError, load

    try:
        return load(path, env, max_episode_steps=max_episode_steps)
    except ValidationError as err:
        for line in err.problems:
            print(f"error: {line}", file=sys.stderr)
        raise typer.Exit(2) from None


@data_app.command("info")
def data_info_cmd(path: str = typer.Argument(..., help=DATASET_HELP)):
    """Size, dims, episodes, return statistics and metadata of a dataset."""
    import json

    from bosa.data import detect

    ds = _load_dataset(path)
    returns = ds.episode_returns()
    nbytes = sum(v.nbytes for v in ds.arrays().values())
    rows = [
        ("format", detect(path)),
        ("transitions", f"{len(ds):,} ({nbytes / 1e6:.1f} MB in memory)"),
        ("obs / act dims", f"{ds.obs_dim} / {ds.act_dim}"),
        ("episodes", f"{len(returns):,} ({int(ds.terminals.sum()):,} terminals, {int(ds.timeouts.sum()):,} timeouts)"),
        ("episode return", f"mean {returns.mean():.2f}, std {returns.std():.2f}, min {returns.min():.2f}, max {returns.max():.2f}"),
        ("reward per step", f"mean {ds.rewards.mean():.4f}, std {ds.rewards.std():.4f}"),
    ]
    if ds.domain is not None:
        rows.append(("domain", f"{int((ds.domain == 0).sum()):,} target / {int((ds.domain == 1).sum()):,} source"))
    rows += [(f"metadata.{k}", v if isinstance(v, str) else json.dumps(v)) for k, v in ds.metadata.items()]
    table = Table(title=path, show_header=False)
    table.add_column(style="bold")
    table.add_column(overflow="fold")
    for row in rows:
        table.add_row(*row)
    console.print(table)


@data_app.command("validate")
def data_validate_cmd(
    path: str = typer.Argument(..., help=DATASET_HELP),
    env: str = typer.Option(None, "--env", help="env variant whose dims and action bounds to check against"),
):
    """Check a dataset; lists every problem, one line each, and exits 2 if there is any."""
    ds = _load_dataset(path, env)
    against = f"env {env}" if env else "action bounds [-1, 1]"
    console.print(f"ok: {path}: {len(ds):,} transitions, obs/act dims {ds.obs_dim}/{ds.act_dim}, checked against {against}")


@data_app.command("convert")
def data_convert_cmd(
    src: str = typer.Argument(..., metavar="IN", help=DATASET_HELP),
    dst: str = typer.Argument(..., metavar="OUT", help=DATASET_HELP),
    env: str = typer.Option(None, "--env", help="also validate against this env variant"),
    max_episode_steps: int = typer.Option(None, help="episode length limit, to infer missing timeouts"),
):
    """Convert between D4RL HDF5, Minari and .npz; validates first, writes atomically."""
    from bosa.data import detect, save

    ds = _load_dataset(src, env, max_episode_steps)
    save(ds, dst)
    console.print(f"wrote {dst} ({detect(dst)}, {len(ds):,} transitions)")


@app.command("train")
def train_cmd(
    algo: str = typer.Option(None, help="algorithm (bosa.algos.NAMES), e.g. spot"),
    target: str = typer.Option(None, help="target dataset: a zoo name (hopper-medium) or a file (.npz/.hdf5/Minari)"),
    target_fraction: float = typer.Option(1.0, help="seeded subset of whole target trajectories, e.g. 0.1"),
    source: list[str] = typer.Option([], help="source dataset (repeatable); D_mix = target + sources"),
    steps: int = typer.Option(None, help="main-phase updates (default: the paper's 10^6)"),
    seed: int = typer.Option(0, help="training seed"),
    out: Path = typer.Option(None, help="run directory (default runs/ALGO-TARGET-seedS)"),
    resume: bool = typer.Option(False, help="continue the run in --out from its checkpoints"),
    env: str = typer.Option(None, help="evaluation env variant (default: the target dataset's metadata)"),
    set_: list[str] = typer.Option([], "--set", help="override a config field: key=value (repeatable)"),
    progress: bool = typer.Option(True, help="show a progress bar"),
    reuse: bool = typer.Option(True, help="copy pre-training phases an earlier run finished on the same data, seed, settings and code (bit-identical) instead of recomputing them"),
    phases_from: Path = typer.Option(None, help="a run directory whose finished pre-training phases (same data, seed and settings; any bosa version) this run copies"),
    no_policy_reg: bool = typer.Option(False, "--no-policy-reg", help="BOSA ablation: no supported policy constraint"),
    no_filter: bool = typer.Option(False, "--no-filter", help="BOSA ablation: TD on every D_mix row"),
    no_conservation: bool = typer.Option(False, "--no-conservation", help="BOSA ablation: no w_cons·E_source[Q] term"),
    value_on_target: bool = typer.Option(False, "--value-on-target", help="BOSA ablation: TD on D_target only"),
):
    """Train an algorithm offline; evaluates in the target env and checkpoints as it goes."""
    from bosa.train import run_cli

    sets = [*set_, f"steps={steps}"] if steps is not None else list(set_)
    ablations = {"policy_reg=false": no_policy_reg, "filter=false": no_filter, "conservation=false": no_conservation, "value_on_target=true": value_on_target}  # fmt: skip
    sets += [flag for flag, on in ablations.items() if on]
    with runlock.hold(out, reentrant=True) if out else contextlib.nullcontext():  # before minutes of loading data
        run_dir = run_cli(algo, target, target_fraction, source, seed, out, resume, env, sets, progress, reuse, phases_from)
    console.print(f"run directory: {run_dir}")


@app.command("eval")
def eval_cmd(
    run_dir: Path = typer.Argument(..., help="a run directory written by bosa train"),
    episodes: int = typer.Option(10, help="evaluation episodes"),
):
    """Evaluate a run's latest policy in its target env (D4RL normalized score)."""
    from bosa.train import evaluate_run

    summary, record = evaluate_run(run_dir, episodes)
    console.print(
        f"{record['algo']} on {record['env']} at step {summary['step']}: normalized score "
        f"{summary['normalized_mean']:.1f} ± {summary['normalized_std']:.1f} "
        f"(return {summary['return_mean']:.1f} ± {summary['return_std']:.1f}, {episodes} episodes)"
    )


@app.command("sweep")
def sweep_cmd(
    spec: Path = typer.Argument(..., help="a sweep spec (TOML), e.g. sweeps/validate-spot.toml"),
    backend: str = typer.Option("local", help="where runs execute: local (this machine) or ray"),
    workers: int = typer.Option(1, help="local: runs trained at once, each in its own process"),
    address: str = typer.Option(None, help="ray: the cluster to join (default $RAY_ADDRESS, else a local Ray)"),
    cpus: float = typer.Option(1.0, help="ray: CPUs reserved per run"),
    gpus: float = typer.Option(0.0, help="ray: GPUs reserved per run (a fraction shares one GPU)"),
    only: list[str] = typer.Option([], help="train only these runs of the spec (repeatable)"),
    seed: list[int] = typer.Option([], help="train only these seeds of the spec's runs (repeatable)"),
    dry_run: bool = typer.Option(False, "--dry-run", help="list the runs and their status, train nothing"),
):
    """Train every run of a spec (skipping finished ones, resuming partial ones), then report."""
    from bosa import report, sweep

    if dry_run:
        out, runs = sweep.load(spec)
        for r in sweep.select(runs, tuple(only), tuple(seed)):
            status, progress = r.status(), r.progress()
            console.print(f"{status:8} {r.out}{f' ({progress})' if progress else ''}: bosa train {' '.join(r.command())}")
        return
    # SIGTERM (kill, pkill) unwinds like Ctrl-C, so the sweep stops the runs it started
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(128 + signal.SIGTERM))
    out = sweep.run(spec, backend, workers, tuple(only), console.print, address, cpus, gpus, tuple(seed))
    _print_report(*report.write(out))


def _print_report(rows: list[dict], root: Path):
    table = Table(title=f"{root}: D4RL normalized score in the target env, mean ± std over seeds")
    shown = [col for col in rows[0] if any(r[col] != "-" for r in rows)]  # e.g. no filter column without BOSA
    for col in shown:
        # a narrow terminal keeps run names and scores on one line and folds the other columns
        # (a terminal too narrow for them squeezes them out; report.md always has every column)
        table.add_column(col, no_wrap=col == "run" or col.startswith("last"), overflow="fold")
    for r in rows:
        table.add_row(*(escape(r[col]) for col in shown))
    console.print(table)
    console.print(f"written: {root / 'report.md'}, {root / 'report.tex'}, {root / 'report.png'}")


@app.command("report")
def report_cmd(
    runs_dirs: list[Path] = typer.Argument(..., help="folders of run directories (a sweep's output, runs/); the report goes into the first"),
    last: int = typer.Option(3, help="also average each seed's final LAST evaluations"),
):
    """Tables (markdown, LaTeX) and learning curves of every run below RUNS_DIRS, grouped over seeds."""
    from bosa import report

    _print_report(*report.write(*runs_dirs, last=last))


@app.command("bench")
def bench_cmd(
    only: list[str] = typer.Option([], help="benchmark only these (repeatable): cvae-behavior, cvae-transition-x5, or an algorithm"),
    seconds: float = typer.Option(3.0, help="timing budget per case"),
    json_out: Path = typer.Option(None, "--json", help="also write the results as JSON"),
):
    """Updates/s and matmul FLOP/s (vs a 256² and 1024² matmul peak) at the paper's sizes."""
    from bosa import bench
    from bosa.checkpoint import atomic_write_json

    result = bench.run(only or None, seconds=seconds, log=console.print)
    table = Table(title=f"bosa bench on {result['device']} ({result['machine']['cpu']}), batch {result['batch_size']} (GFLOP: matmul FLOPs)")
    for col in ("case", "updates/s", "GFLOP/update", "GFLOP/s", "256² peak", "of it", "1024² peak", "of it"):
        table.add_column(col, justify="right")
    for name, r in result["results"].items():
        table.add_row(
            name, f"{r['updates_per_s']:.1f}", f"{r['matmul_flops_per_update'] / 1e9:.3f}", f"{r['flop_per_s'] / 1e9:.1f}",
            f"{r['peak_256'] / 1e9:.0f}", f"{r['fraction_of_peak_256']:.0%}", f"{r['peak_1024'] / 1e9:.0f}", f"{r['fraction_of_peak_1024']:.0%}",
        )  # fmt: skip
    console.print(table)
    console.print("peaks: GFLOP/s of an n×n f32 matmul, measured right before each timed chunk (same load)")
    if json_out:
        atomic_write_json(json_out, result)


@app.command("demo")
def demo_cmd(
    out: Path = typer.Option(Path("runs/demo"), help="where the three runs and the plot go"),
    steps: int = typer.Option(10_000, help="updates per run (the paper: 1,000,000)"),
):
    """The main job: BOSA vs SPOT on 10% hopper-medium + a hopper-mass source, in minutes on a CPU."""
    from bosa import demo

    demo.run(out, demo.DemoConfig(steps=steps, eval_every=max(steps // 4, 1)))


def main():
    """Entry point: bad input ends in one line on stderr and exit code 2, never a traceback."""
    try:
        app()
    except UserError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    except FileNotFoundError as err:
        print(f"error: {err.filename or err}: no such file", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
