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
from bosa.algos import NAMES as ALGORITHMS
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
console = Console(width=None if sys.stdout.isatty() else 160)  # a log file gets whole table rows, not 80 columns


@app.command("envs")
def envs_cmd():
    """List base envs, the shift kinds and what each paper preset changes."""
    from bosa import envs

    table = Table(title="environments and presets")
    for col in ("variant", "gymnasium id", "obs/act dims", "changes"):
        table.add_column(col)
    for base, gym_id in envs.BASE_ENVS.items():
        obs_dim, act_dim = envs.spaces(base)
        table.add_row(base, gym_id, f"{obs_dim}/{act_dim}", escape(f"(target) reward: {envs.REWARDS[base]}"))
        for preset in envs.presets(base):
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
    target_entropy: float = typer.Option(None, help="the temperature's target entropy (default -dim(A))"),
    out: str = typer.Option(None, help="run folder (default $BOSA_DATA/zoo-runs/VARIANT)"),
):
    """Train SAC in VARIANT; checkpoints, snapshots with eval returns, curve.png."""
    from bosa import envs
    from bosa.zoo import sac

    envs.parse_variant(variant)
    summary = sac.train(
        variant,
        steps,
        sac.Config(seed=seed, target_entropy=target_entropy),
        out=out,
        resume=resume,
        progress=True,  # a bar in a terminal, plain lines in a log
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


@data_app.command("info")
def data_info_cmd(
    path: str = typer.Argument(..., help=DATASET_HELP),
    target_env: str = typer.Option(None, "--target-env", help="env whose dynamics the mismatch row measures against (default: the dataset's base env)"),
):
    """Size, dims, episodes, return statistics, mismatch to the target env's dynamics and metadata of a dataset."""
    import json

    from bosa import zoo
    from bosa.data import detect

    ds = zoo.load(path)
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
    rows += _beside_d4rl(ds, returns)
    rows += _mismatch(ds, target_env)
    rows += [(f"metadata.{k}", v if isinstance(v, str) else json.dumps(v)) for k, v in ds.metadata.items()]
    table = Table(title=path, show_header=False)
    table.add_column(style="bold")
    table.add_column(overflow="fold")
    for row in rows:
        table.add_row(*row)
    console.print(table)


def _beside_d4rl(ds, returns) -> list[tuple[str, str]]:
    """Rows setting a zoo dataset's episodes, mean length and normalized return beside D4RL v2's."""
    import numpy as np

    from bosa.evaluate import normalized_score
    from bosa.zoo.reference import d4rl_reference

    name, env = ds.metadata.get("name"), ds.metadata.get("env")
    ref = d4rl_reference(name) if isinstance(name, str) else None
    if ref is None or not isinstance(env, str):
        return []
    normalized = np.array([normalized_score(env, r) for r in returns])
    show = lambda v, fmt: "not published" if v is None else format(v, fmt)
    return [
        ("episodes: bosa / D4RL", f"{len(returns):,} / {show(ref['episodes'], ',')}  ({ref['d4rl_name']})"),
        ("mean length: bosa / D4RL", f"{len(ds) / len(returns):.1f} / {show(ref['mean_length'], '.1f')}"),
        ("normalized return: bosa / D4RL", f"{normalized.mean():.1f} ± {normalized.std():.1f} / {show(ref['normalized_return_mean'], '.1f')}"),
    ]


def _mismatch(ds, target_env: str | None) -> list[tuple[str, str]]:
    """The oracle's row: how far the dataset's next states are from the target env's, in the
    dataset's std units, and the share past BOSA's filter tolerance (`bosa.data.oracle`)."""
    from bosa import envs
    from bosa.algos.bosa import Config
    from bosa.data import fingerprint, oracle
    from bosa.progress import Progress

    env = ds.metadata.get("env")
    target_env = target_env or (envs.parse_variant(env)[0] if isinstance(env, str) else None)
    if target_env is None or envs.parse_variant(target_env)[0] not in oracle.RESTORABLE:
        return []
    with Progress(True) as bar:
        truth = oracle.cached(ds, target_env, fingerprint(ds), bar)
    tolerance = oracle.filter_tolerance(ds.obs_dim, Config.kl_weight, Config.filter_threshold)
    s = oracle.summary(oracle.squared_mismatch(ds, truth, ds.normalization()[1]), truth.restorable, tolerance)
    if "mean" not in s:
        return [(f"mismatch vs {target_env}", f"no row restorable ({s['unrestorable']:,} rows)")]
    text = (
        f"Σ((s' − s'*)/std)²: mean {s['mean']:.3g}, median {s['median']:.3g}, p99 {s['p99']:.3g}; "
        f"{s['above']:.2%} above BOSA's filter tolerance {tolerance:.2f}; {s['unrestorable']:,} rows not restorable (a clipped velocity)"
    )
    return [(f"mismatch vs {target_env}", text)]


@data_app.command("validate")
def data_validate_cmd(
    path: str = typer.Argument(..., help=DATASET_HELP),
    env: str = typer.Option(None, "--env", help="env variant whose dims and action bounds to check against"),
):
    """Check a dataset; lists every problem, one line each, and exits 2 if there is any."""
    from bosa import zoo

    ds = zoo.load(path, env)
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
    from bosa import zoo
    from bosa.data import detect, save

    ds = zoo.load(src, env, max_episode_steps)
    save(ds, dst)
    console.print(f"wrote {dst} ({detect(dst)}, {len(ds):,} transitions)")


@app.command("train")
def train_cmd(
    algo: str = typer.Option(None, help=f"algorithm: {', '.join(ALGORITHMS)}; a wrapper names its base, e.g. dara-bcq, finetune-td3bc"),
    target: str = typer.Option(None, help="target dataset: a zoo name (hopper-medium) or a file (.npz/.hdf5/Minari)"),
    target_fraction: float = typer.Option(1.0, help="seeded subset of whole target trajectories, e.g. 0.1"),
    source: list[str] = typer.Option([], help="source dataset (repeatable); D_mix = target + sources"),
    steps: int = typer.Option(None, help="updates of the main phase only (default: the paper's 10^6); pre-training phases keep theirs (see the plan, --quick, --set)"),
    seed: int = typer.Option(0, help="training seed"),
    out: Path = typer.Option(None, help="run directory (default runs/ALGO-TARGET-seedS)"),
    resume: bool = typer.Option(False, help="continue the run in --out from its checkpoints"),
    env: str = typer.Option(None, help="evaluation env variant (default: the target dataset's metadata)"),
    set_: list[str] = typer.Option([], "--set", help="override a config field: key=value (repeatable); --show-config lists the keys"),
    quick: bool = typer.Option(False, "--quick", help="a quick look at the whole pipeline: every phase at most 2000 steps (CQL's bc_steps 500), CVAEs 256 wide, 5-episode evaluations every 500 updates; --set and --steps override it"),
    show_plan: bool = typer.Option(False, "--show-plan", help="print the run's plan (datasets to build, phases, estimated wall time) and exit"),
    show_config: bool = typer.Option(False, "--show-config", help="list every --set key of --algo with its type, default and meaning, and exit"),
    progress: bool = typer.Option(True, help="show a progress bar"),
    reuse: bool = typer.Option(True, help="copy pre-training phases an earlier run finished on the same data, seed, settings and code (bit-identical) instead of recomputing them"),
    phases_from: Path = typer.Option(None, help="a run directory whose finished pre-training phases (same data, seed and settings; any bosa version) this run copies"),
    tier: str = typer.Option("paper", help="budget tier: paper (the appendix: 10^6 updates, 10^5-step CVAEs) or cpu (one Table-1 cell in <= 2 h on 2 cores); --set overrides it"),
    ledger: Path = typer.Option(None, help="results-ledger folder of this run (results/TIER/SUITE/TASK/RUN): skip if its seed's cell holds this run, else record the finished run there"),
):
    """Train an algorithm offline; evaluates in the target env and checkpoints as it goes."""
    sets = [*set_, f"steps={steps}"] if steps is not None else list(set_)
    if show_config:
        return _show_config(algo, sets, tier)
    # locked before importing JAX (seconds) and loading data (minutes): a second sweep sees it taken
    with runlock.hold(out, reentrant=True) if out else contextlib.nullcontext():
        from bosa import train

        run_dir = train.run(algo, target, target_fraction, source, seed, out, resume, env, sets, progress, reuse, phases_from, tier, ledger, quick, show_plan)
    if not show_plan:
        console.print(f"run directory: {run_dir}")


def _show_config(algo: str | None, sets: list[str], tier: str):
    """`bosa train --algo A --show-config`: the algorithm's Config, then the engine's TrainConfig."""
    from bosa import algos, engine
    from bosa.engine import fields

    if algo is None:
        raise UserError(f"--show-config needs --algo ({', '.join(ALGORITHMS)})")
    algorithm = algos.get(algo, sets)
    for title, config in zip((f"{algo}: Config", "engine: TrainConfig"), engine.resolve(algorithm, sets, tier=tier)):
        table = Table(title=f"{title} (--set KEY=VALUE; per-task defaults replace some)")
        for col in ("key", "type", "default", "meaning"):
            table.add_column(col, overflow="fold")
        for row in fields.describe(config):
            table.add_row(*map(escape, row))
        console.print(table)


@app.command("eval")
def eval_cmd(
    run_dir: Path = typer.Argument(..., help="a run directory written by bosa train"),
    episodes: int = typer.Option(10, help="evaluation episodes"),
):
    """Evaluate a run's latest policy in its target env (D4RL normalized score)."""
    from bosa.engine import evaluate_run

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
    task: list[str] = typer.Option([], help="train only these tasks of the spec (repeatable), e.g. walker2d-joint-medium"),
    dry_run: bool = typer.Option(False, "--dry-run", help="list the runs and their status, train nothing"),
    tier: str = typer.Option(None, help="budget tier of every run: paper or cpu (default: the spec's `tier`, else paper)"),
    ledger: Path = typer.Option(None, help="results ledger root (e.g. results): runs record into LEDGER/TIER/SUITE/TASK/RUN/seedK, and cells already there are skipped"),
    next_: int = typer.Option(None, "--next", help="train only the next N cells (a task at a seed) not yet done, seed-major"),
):
    """Train every run of a spec (skipping finished ones, resuming partial ones), then report."""
    from bosa import sweep
    from bosa.results import reports

    if dry_run:
        out, runs = sweep.load(spec, tier, ledger)
        runs = sweep.select(runs, tuple(only), tuple(seed), tuple(task))
        upcoming = set(map(id, sweep.next_cells(runs, next_))) if next_ is not None else set()
        for r in runs:
            status, progress = r.status(), r.progress()
            mark = "next " if id(r) in upcoming and status not in ("done", "copy") else ""
            console.print(f"{mark}{status:8} {r.out}{f' ({progress})' if progress else ''}: bosa train {' '.join(r.command())}", soft_wrap=True)
        return
    # SIGTERM (kill, pkill) unwinds like Ctrl-C, so the sweep stops the runs it started
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(128 + signal.SIGTERM))
    out = sweep.run(spec, backend, workers, tuple(only), console.print, address, cpus, gpus, tuple(seed), tier, ledger, next_, tuple(task))
    if any(out.rglob("config.json")):  # a sweep whose runs were all in the ledger trained nothing here
        _print_report(*reports.write_runs(out))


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
    runs_dirs: list[Path] = typer.Argument(..., help="folders of run directories (a sweep's output, runs/; the report goes into the first), or of the results ledger (results/: a report per suite)"),
    last: int = typer.Option(3, help="also average each seed's final LAST evaluations (run directories; a ledger cell keeps its own)"),
    readme: Path = typer.Option(None, help="rewrite this README's results block from the ledger in the first folder"),
):
    """Tables (markdown, LaTeX) and learning curves of every run below RUNS_DIRS, grouped over seeds.
    A ledger folder gets a report per suite: the paper's tables, bootstrap aggregates and figures."""
    from bosa.results import ledger, reports
    from bosa.results import readme as results_readme

    if readme is not None:
        changed = results_readme.update(readme, runs_dirs[0])
        console.print(f"{readme}: results block {'rewritten' if changed else 'up to date'}")
    ledgers = [d for d in runs_dirs if ledger.cells(d)]
    for folder, rows in (item for d in ledgers for item in reports.write_ledger(d).items()):
        table = Table(title=f"{folder}: final D4RL-normalized score, mean ± std (number of seeds)")
        for col in rows[0]:
            table.add_column(col, no_wrap=col == "task", overflow="fold")
        for r in rows:
            table.add_row(*map(escape, r.values()))
        console.print(table)
        console.print(f"written: {folder / 'report.md'}, {folder / 'report.tex'} and its PNGs")
    others = [d for d in runs_dirs if d not in ledgers and (readme is None or d != runs_dirs[0])]
    if others:
        _print_report(*reports.write_runs(*others, last=last))


@app.command("bench")
def bench_cmd(
    only: list[str] = typer.Option([], help="benchmark only these (repeatable): cvae-behavior, cvae-transition-x5, or an algorithm"),
    seconds: float = typer.Option(3.0, help="timing budget per case"),
    json_out: Path = typer.Option(None, "--json", help="also write the results as JSON"),
    phases: bool = typer.Option(False, "--phases", help="also every algorithm's pre-training phases, named by their bosa.rates key"),
):
    """Updates/s and matmul FLOP/s (vs a 256² and 1024² matmul peak) at the paper's sizes."""
    from bosa import bench
    from bosa.atomic import write_json

    result = bench.run(only or None, seconds=seconds, log=console.print, phases=phases)
    table = Table(title=f"bosa bench on {result['device']} ({result['machine']['cpu']}), batch {result['batch_size']} (GFLOP: matmul FLOPs)")
    table.add_column("case", overflow="fold")  # a phase's rates key is long; keep it whole
    for col in ("updates/s", "GFLOP/update", "GFLOP/s", "256² peak", "of it", "1024² peak", "of it"):
        table.add_column(col, justify="right")
    for name, r in result["results"].items():
        table.add_row(
            name, f"{r['updates_per_s']:.1f}", f"{r['matmul_flops_per_update'] / 1e9:.3f}", f"{r['flop_per_s'] / 1e9:.1f}",
            f"{r['peak_256'] / 1e9:.0f}", f"{r['fraction_of_peak_256']:.0%}", f"{r['peak_1024'] / 1e9:.0f}", f"{r['fraction_of_peak_1024']:.0%}",
        )  # fmt: skip
    console.print(table)
    console.print("peaks: GFLOP/s of an n×n f32 matmul, measured right before each timed chunk (same load)")
    if json_out:
        write_json(json_out, result)


@app.command("demo")
def demo_cmd(
    out: Path = typer.Option(Path("runs/demo"), help="where the three runs and the plot go"),
    steps: int = typer.Option(10_000, help="updates per run (the paper: 1,000,000)"),
):
    """The main job: BOSA vs SPOT on 10% hopper-medium + a hopper-mass source, in minutes on a CPU."""
    from bosa import demo

    demo.run(out, demo.DemoConfig(steps=steps, eval_every=max(steps // 4, 1)))


@app.command("render")
def render_cmd(
    run_dirs: list[Path] = typer.Argument(None, help="run directories written by bosa train"),
    zoo: list[str] = typer.Option([], help="a shipped zoo policy VARIANT:QUALITY, e.g. hopper:expert (repeatable)"),
    filmstrip: bool = typer.Option(False, "--filmstrip", help="also write a PNG of 15 frames at evenly spaced steps"),
    gif: bool = typer.Option(True, help="write the episode as a GIF"),
    env: str = typer.Option(None, help="env variant to render in (default: the run's target env, the zoo policy's own)"),
    seed: int = typer.Option(0, help="episode seed (reset seed 10000 + SEED, as evaluation)"),
    out: Path = typer.Option(None, help="output folder (default: each run directory; renders/ for zoo policies)"),
):
    """Render one deterministic episode per policy, offscreen: a GIF and, with --filmstrip, a PNG."""
    from bosa import render

    policies = [render.run_policy(d) for d in run_dirs or []] + [render.zoo_policy(z) for z in zoo]
    if not policies:
        raise UserError("give a RUN_DIR or --zoo VARIANT:QUALITY")
    for policy in policies:
        r = render.write(policy, out, env, seed, filmstrip, gif)
        console.print(f"{policy.label} in {r['variant']}: return {r['return']:.1f}, {r['length']} steps: {', '.join(r['files'])}")


def main():
    """Entry point, and the one error path: a usage error, a `UserError` (bad settings, a malformed
    dataset: one line per problem) or an `OSError` (a full disk, a read-only or missing folder) ends
    in `error:` lines on stderr and exit code 2 (a run folder another process trains: BUSY_EXIT,
    which a sweep counts as skipped), never a traceback."""
    try:
        sys.exit(app(standalone_mode=False))
    except typer.TyperException as err:  # a usage error, e.g. --steps abc
        if type(err).__name__ == "NoArgsIsHelpError":  # `bosa data` alone: typer printed its help (as typer tells it apart)
            sys.exit(2)
        where = f"{err.ctx.command_path}: " if getattr(err, "ctx", None) else ""
        _fail(where + " ".join(err.format_message().split()))
    except runlock.Busy as err:
        _fail(str(err), runlock.BUSY_EXIT)
    except UserError as err:
        _fail(str(err))
    except OSError as err:
        where = " -> ".join(str(f) for f in (err.filename, err.filename2) if f is not None)
        _fail(f"{where}: {err.strerror}" if where and err.strerror else str(err))


def _fail(message: str, code: int = 2):
    for line in message.splitlines() or [""]:
        print(f"error: {line}", file=sys.stderr)
    sys.exit(code)


if __name__ == "__main__":
    main()
