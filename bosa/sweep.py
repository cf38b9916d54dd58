"""`bosa sweep SPEC`: many `bosa train` runs from one TOML file, resumable, then one report.

A spec names runs; each run is trained once per seed into OUT/NAME/seedS::

    out = "runs/validate-spot"          # default: runs/<spec file name>
    seeds = [0, 1, 2]

    [defaults]                          # applies to every run below
    steps = 200000
    set = ["eval_every=10000"]          # --set overrides; a run's own `set` is added to these

    [runs.spot-target-100pct]
    algo = "spot"
    target = "hopper-medium"

    [runs.spot-target-10pct]
    algo = "spot"
    target = "hopper-medium"
    target_fraction = 0.1
    seeds = [0, 1, 2, 3, 4]             # per-run override

Keys of a run (and of `defaults`): the `bosa train` options algo, target, target_fraction,
sources, env, steps, set, seeds. Runs are trained seed by seed (every run's first seed, then
every run's second, ...), so a sweep stopped part-way still compares all of its runs. Rerunning
a sweep skips finished runs (their result.json) and resumes interrupted ones from their
checkpoints, so a sweep survives a kill or a reboot. A stopped sweep (Ctrl-C, `kill`) stops
the local runs it started, which a rerun resumes.
A run another process is training (`bosa.runlock`) is skipped, so two sweeps of one spec
split its runs between them (across nodes, where the shared filesystem supports flock).

Backends: "local" runs `workers` runs at once, each in its own process; "ray" submits one Ray
task per run (each running the same `bosa train` process on whichever node Ray picks, with
`cpus`/`gpus` reserved per run) to the cluster at `address` (or $RAY_ADDRESS), or to a local
Ray instance started for the sweep. On a cluster, the output folder must be on a filesystem
every node sees and bosa must be installed on every node.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from bosa import runlock, schema
from bosa.results import ledger
from bosa.errors import UserError
from bosa.results import ledger
from bosa.results.tables import step_label

# The spec's schema: every key with its type, checked before any run is listed (`--dry-run` too)
RUN_TYPES = {
    "algo": str, "target": str, "target_fraction": float, "sources": list[str], "env": str, "steps": int,
    "set": list[str], "seeds": list[int], "data": str, "tasks": list[str],
}  # fmt: skip
TASK_TYPES = {k: RUN_TYPES[k] for k in ("target", "target_fraction", "sources", "env")}
GRID_TYPES = {"envs": list[str], "shifts": list[str], "qualities": list[str], "target_fraction": float}
TOP_TYPES = {
    "out": str, "seeds": list[int], "defaults": dict, "runs": dict[str, dict], "suite": str, "tier": str,
    "tasks": dict[str, dict], "task_grid": dict,
}  # fmt: skip
RUN_KEYS, TASK_KEYS = set(RUN_TYPES), set(TASK_TYPES)
DATA = ("mix", "target", "full-target")  # a run's rows in a task: D_mix, the target subset alone, the whole target
BACKENDS = ("local", "ray")


@dataclass(frozen=True)
class Run:
    name: str
    seed: int
    algo: str
    target: str
    out: Path
    target_fraction: float = 1.0
    sources: tuple[str, ...] = ()
    env: str | None = None
    steps: int | None = None
    sets: tuple[str, ...] = field(default=())
    task: str | None = None  # the suite's task this run belongs to; a cell is one task at one seed
    tier: str = "paper"
    ledger: Path | None = None  # this run's folder in the results ledger (results/TIER/SUITE/TASK/RUN)

    def command(self) -> list[str]:
        """The `bosa train` command line of this run (what a worker executes)."""
        cmd = ["--algo", self.algo, "--target", self.target, "--target-fraction", str(self.target_fraction), "--tier", self.tier]
        if self.ledger is not None:
            cmd += ["--ledger", str(self.ledger)]
        for s in self.sources:
            cmd += ["--source", s]
        if self.env:
            cmd += ["--env", self.env]
        if self.steps is not None:
            cmd += ["--steps", str(self.steps)]
        for s in self.sets:
            cmd += ["--set", s]
        return [*cmd, "--seed", str(self.seed), "--out", str(self.out), "--resume"]  # its log gets plain progress lines

    def status(self) -> str:
        """running (another process trains it now), done (finished with this run's steps, or in
        the ledger with this run), copy (another suite's cell of the ledger holds this run),
        partial (started or shorter), or new."""
        if runlock.holder(self.out) is not None:
            return "running"
        if self.ledger is not None:
            if ledger.holds(ledger.cell_dir(self.ledger, self.seed), self.request()):
                return "done"
            if ledger.same_elsewhere(self.ledger, self.request()) is not None:
                return "copy"
            return "partial" if (self.out / "config.json").exists() else "new"
        result = self.out / "result.json"
        if result.exists() and (self.steps is None or schema.read_json(result).get("steps") == self.steps):
            return "done"
        return "partial" if (self.out / "config.json").exists() else "new"

    def progress(self) -> str:
        """How far a started run got: the last logged step of each phase (in the order they ran)
        and the last evaluation, e.g. "behavior 100k, transition 3k; eval 52.1 at 40k"."""
        phases = sorted(self.out.glob("metrics-*.csv"), key=lambda p: p.stat().st_mtime)
        parts = []
        for path in [*phases, self.out / "metrics.csv"]:
            last = _last_row(path)
            if last:
                name = path.stem.removeprefix("metrics-") if path.stem != "metrics" else "main"
                parts.append(f"{name} {step_label(int(last['step']))}")
        last_eval = _last_row(self.out / "evals.csv")
        evaluated = f"; eval {float(last_eval['normalized_mean']):.1f} at {step_label(int(last_eval['step']))}" if last_eval else ""
        return ", ".join(parts) + evaluated

    def request(self) -> dict:
        """What the ledger compares (`bosa.results.ledger.request`), as `bosa train` builds it."""
        sets = [*self.sets, f"steps={self.steps}"] if self.steps is not None else list(self.sets)
        return ledger.request(self.algo, self.target, self.target_fraction, self.sources, sets, self.tier, self.seed, self.env)


def _last_row(path: Path) -> dict | None:
    """The last complete data row of a CSV file with a header, or None (no file, or no such row:
    the trainer may be writing the last line right now)."""
    lines = path.read_text().splitlines() if path.exists() else []
    header = lines[0].split(",") if lines else []
    complete = [row for row in (line.split(",") for line in lines[1:]) if len(row) == len(header) and row[-1]]
    return dict(zip(header, complete[-1])) if complete else None


def load(path: str | Path, tier: str | None = None, ledger_root: str | Path | None = None) -> tuple[Path, list[Run]]:
    """(output folder, runs) of a spec file, seed-major: every task's runs at the first seed,
    then at the second, ... `tier` overrides the spec's (and the output folder gets the tier's
    name, `runs/SUITE-TIER`, so both tiers' runs coexist); with `ledger_root`, each run records
    into TIER/SUITE/TASK/RUN below it, so both tiers' cells do. Every problem is a one-line UserError."""
    path = Path(path)
    if not path.exists():
        raise UserError(f"sweep spec {path}: no such file")
    try:
        spec = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise UserError(f"sweep spec {path}: not valid UTF-8 TOML ({err})") from None
    unknown = set(spec) - set(TOP_TYPES)
    if unknown:
        raise UserError(f"sweep spec {path}: unknown top-level key(s) {', '.join(sorted(unknown))}")
    check_types(spec, f"sweep spec {path}")
    suite = spec.get("suite", path.stem)
    out = Path(spec.get("out", Path("runs") / suite))
    if tier and tier != spec.get("tier", "paper"):
        out = out.with_name(f"{out.name}-{tier}")
    tier = tier or spec.get("tier", "paper")
    defaults = spec.get("defaults", {})
    tasks = _tasks(spec, f"sweep spec {path}")
    if not spec.get("runs"):
        raise UserError(f"sweep spec {path}: no [runs.NAME] tables")
    runs = []  # (seed position, task position, file order, run)
    for name, table in spec["runs"].items():
        where = f"sweep spec {path}, run '{name}'"
        for part in (defaults, table):
            bad = set(part) - RUN_KEYS
            if bad:
                raise UserError(f"{where}: unknown key(s) {', '.join(sorted(bad))}; allowed: {', '.join(sorted(RUN_KEYS))}")
        mine = table.get("tasks", list(tasks))
        if not set(mine) <= set(tasks):
            raise UserError(f"{where}: tasks {', '.join(sorted(set(mine) - set(tasks)))} are not in the spec's tasks")
        for task in mine or [None]:
            t = list(tasks).index(task) if task else 0
            merged = {**defaults, **_task_rows(tasks.get(task, {}), table.get("data", "mix"), where), **table}
            merged["set"] = [*defaults.get("set", []), *table.get("set", [])]
            if "algo" not in merged or "target" not in merged:
                raise UserError(f"{where}: needs algo and target (its own or its task's)")
            seeds = merged.get("seeds", spec.get("seeds", [0]))
            if not isinstance(seeds, list) or not all(isinstance(s, int) for s in seeds):
                raise UserError(f"{where}: seeds must be a list of integers")
            folder = Path(task, name) if task else Path(name)
            for i, seed in enumerate(seeds):
                run = Run(
                    name, seed, merged["algo"], merged["target"], out / folder / f"seed{seed}",
                    float(merged.get("target_fraction", 1.0)), tuple(merged.get("sources", ())),
                    merged.get("env"), merged.get("steps"), tuple(merged["set"]), task, tier,
                    Path(ledger_root, tier, suite, folder) if ledger_root is not None else None,
                )  # fmt: skip
                runs.append((i, t, len(runs), run))
    return out, [run for *_, run in sorted(runs, key=lambda x: x[:3])]


def check_types(spec: dict, where: str) -> None:
    """Every value of a spec with its type: a wrong one is one line naming the table and key."""
    schema.typed(spec, TOP_TYPES, where)
    for section, types in (("defaults", RUN_TYPES), ("task_grid", GRID_TYPES)):
        _known(spec.get(section, {}), types, f"{where}, {section}")
    for section, types in (("runs", RUN_TYPES), ("tasks", TASK_TYPES)):
        for name, table in spec.get(section, {}).items():
            _known(table, types, f"{where}, {section[:-1]} '{name}'")
    grid = spec.get("task_grid")
    missing = [k for k in ("envs", "shifts", "qualities") if grid is not None and k not in grid]
    if missing:
        raise UserError(f"{where}, task_grid: needs {', '.join(missing)} (lists of names)")


def _known(table: dict, types: dict, where: str) -> None:
    """The types of a table's known keys (unknown ones are refused where the table is read, with the allowed keys)."""
    schema.typed({k: v for k, v in table.items() if k in types}, types, where)


def _tasks(spec: dict, where: str) -> dict[str, dict]:
    """The spec's tasks by name: `[tasks.NAME]` tables, then the `[task_grid]` product of envs,
    shifts and qualities (target ENV-QUALITY, source ENV-SHIFT-QUALITY), in file order."""
    tasks = {}
    for name, table in spec.get("tasks", {}).items():
        bad = set(table) - TASK_KEYS
        if bad:
            raise UserError(f"{where}, task '{name}': unknown key(s) {', '.join(sorted(bad))}; allowed: {', '.join(sorted(TASK_KEYS))}")
        tasks[name] = table
    grid = spec.get("task_grid")
    if grid:
        bad = set(grid) - {"envs", "shifts", "qualities", "target_fraction"}
        if bad:
            raise UserError(f"{where}, task_grid: unknown key(s) {', '.join(sorted(bad))}")
        for env in grid["envs"]:
            for shift in grid["shifts"]:
                for quality in grid["qualities"]:
                    tasks[f"{env}-{shift}-{quality}"] = {
                        "target": f"{env}-{quality}", "sources": [f"{env}-{shift}-{quality}"],
                        "target_fraction": grid.get("target_fraction", 0.1),
                    }  # fmt: skip
    return tasks


def _task_rows(task: dict, data: str, where: str) -> dict:
    """A task's data keys for a run that trains on `data`: D_mix, the target subset, or all of the target."""
    if data not in DATA:
        raise UserError(f"{where}: data = '{data}'; choose from {', '.join(DATA)}")
    if data == "mix":
        return task
    rows = {**task, "sources": []}
    return {**rows, "target_fraction": 1.0} if data == "full-target" else rows


def cells(runs: list[Run]) -> list[list[Run]]:
    """The runs grouped into cells (one task at one seed), in the order they are trained."""
    groups: dict[tuple, list[Run]] = {}
    for r in runs:
        groups.setdefault((r.task, r.seed), []).append(r)
    return list(groups.values())


def next_cells(runs: list[Run], n: int) -> list[Run]:
    """The runs of the first `n` cells that hold a run to train (not done, not a copy)."""
    todo = [cell for cell in cells(runs) if any(r.status() not in ("done", "copy") for r in cell)]
    return [r for cell in todo[:n] for r in cell]


def _log_path(run: Run) -> Path:
    return run.out.parent / f"seed{run.seed}.log"


def _start(run: Run, env: dict) -> subprocess.Popen:
    """`bosa train` for `run` as a child process of this Python, output appended to its log."""
    _log_path(run).parent.mkdir(parents=True, exist_ok=True)
    log = _log_path(run).open("a")
    cmd = [sys.executable, "-m", "bosa.cli", "train", *run.command()]
    return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env)


def _run_local(todo: list[Run], workers: int, log) -> list[Run]:
    env = dict(os.environ)
    if workers > 1:  # processes sharing one accelerator must not each grab most of its memory
        env.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    pending, active, failed = list(todo), {}, []
    try:
        while pending or active:
            while pending and len(active) < workers:
                r = pending.pop(0)
                if _trained_elsewhere(r, log):
                    continue
                log(f"start {r.name} seed {r.seed} ({r.status()}); log: {_log_path(r)}")
                active[r] = (_start(r, env), time.perf_counter())
            time.sleep(1.0)
            for r, (proc, t0) in list(active.items()):
                if proc.poll() is None:
                    continue
                del active[r]
                if not _finished(r, proc.returncode, time.perf_counter() - t0, log):
                    failed.append(r)
    finally:  # a stopped sweep (Ctrl-C, SIGTERM) stops its runs; they resume from their checkpoints
        for r, (proc, _) in active.items():
            if proc.poll() is None:
                log(f"stop  {r.name} seed {r.seed} ({r.progress() or r.status()}); a rerun resumes it")
                proc.terminate()
        for proc, _ in active.values():
            proc.wait()
    return failed


def _trained_elsewhere(r: Run, log) -> bool:
    """True (and say so) if another process, e.g. a second sweep of this spec, trains `r` now or
    finished it since this sweep listed its runs."""
    who = runlock.holder(r.out)
    finished = who is None and r.status() == "done"
    if who is not None:
        log(f"skip  {r.name} seed {r.seed}: being trained by {who}")
    elif finished:
        log(f"skip  {r.name} seed {r.seed}: finished by another process")
    return who is not None or finished


def _finished(r: Run, returncode: int, seconds: float, log) -> bool:
    if returncode == 0 and r.status() == "done":
        log(f"done  {r.name} seed {r.seed} in {seconds:.0f} s")
        return True
    if returncode == runlock.BUSY_EXIT:  # another process took the run between our look and its start
        log(f"skip  {r.name} seed {r.seed}: being trained by another process")
        return True
    log(f"FAILED {r.name} seed {r.seed} (exit {returncode}) after {seconds:.0f} s; see {_log_path(r)}")
    return False


def _train_in_ray_task(run: Run, share_gpu: bool) -> tuple[int, float]:
    """The body of a Ray task: one `bosa train` process on the task's node."""
    env = dict(os.environ)
    if share_gpu:
        env.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    t0 = time.perf_counter()
    return _start(run, env).wait(), time.perf_counter() - t0


def _run_ray(todo: list[Run], address: str | None, cpus: float, gpus: float, log) -> list[Run]:
    try:
        import ray
    except ImportError:
        raise UserError("--backend ray needs Ray: pip install 'bosa[ray]'") from None
    started_here = not ray.is_initialized()
    if started_here:
        ray.init(address=address or os.environ.get("RAY_ADDRESS"), include_dashboard=False, log_to_driver=False)
    try:
        task = ray.remote(num_cpus=cpus, num_gpus=gpus)(_train_in_ray_task)
        refs = {}
        for r in todo:
            if _trained_elsewhere(r, log):
                continue
            log(f"submit {r.name} seed {r.seed} ({r.status()}); log: {_log_path(r)}")
            refs[task.remote(r, 0 < gpus < 1)] = r
        failed = []
        while refs:
            done, _ = ray.wait(list(refs), num_returns=1)
            r = refs.pop(done[0])
            returncode, seconds = ray.get(done[0])
            if not _finished(r, returncode, seconds, log):
                failed.append(r)
        return failed
    finally:
        if started_here:
            ray.shutdown()


def select(runs: list[Run], only: tuple[str, ...] = (), seeds: tuple[int, ...] = (), tasks: tuple[str, ...] = ()) -> list[Run]:
    """The runs named in `only`, of the seeds in `seeds` and of the tasks in `tasks` (each filter
    off when empty)."""
    filters = (("--only", only, lambda r: r.name), ("--seed", seeds, lambda r: r.seed), ("--task", tasks, lambda r: r.task))
    for flag, wanted, key in filters:
        have = {key(r) for r in runs} - {None}
        missing = set(wanted) - have
        if missing:
            raise UserError(f"{flag}: not in the spec: {', '.join(map(str, sorted(missing)))} (it has {', '.join(map(str, sorted(have))) or 'none'})")
    return [r for r in runs if all(not wanted or key(r) in wanted for _, wanted, key in filters)]


def run(
    spec_path: str | Path, backend: str = "local", workers: int = 1, only: tuple[str, ...] = (), log=print,
    address: str | None = None, cpus: float = 1.0, gpus: float = 0.0, seeds: tuple[int, ...] = (),
    tier: str | None = None, ledger_root: str | Path | None = None, next_cells_n: int | None = None,
    tasks: tuple[str, ...] = (),
) -> Path:  # fmt: skip
    """Train every unfinished run of the spec (or of its next `next_cells_n` unfinished cells);
    return the sweep's output folder."""
    if backend not in BACKENDS:
        raise UserError(f"unknown backend '{backend}'; available: {', '.join(BACKENDS)}")
    if workers < 1:
        raise UserError(f"--workers must be >= 1, got {workers}")
    out, runs = load(spec_path, tier, ledger_root)
    runs = select(runs, only, seeds, tasks)
    for r in runs:
        same = ledger.adopt(r.ledger, r.seed, r.request()) if r.status() == "copy" else None
        if same is not None:
            log(f"copy  {r.name} seed {r.seed}: the same run is in the ledger at {same}")
    if next_cells_n is not None:
        runs = next_cells(runs, next_cells_n)
    todo = [r for r in runs if r.status() != "done"]
    where = f"{workers} at a time" if backend == "local" else f"on Ray, {cpus:g} CPU / {gpus:g} GPU per run"
    log(f"sweep {spec_path}: {len(runs)} runs, {len(runs) - len(todo)} done, {len(todo)} to train, {where} -> {out}")
    if backend == "local":
        failed = _run_local(todo, workers, log)
    else:
        failed = _run_ray(todo, address, cpus, gpus, log)
    if failed:
        raise UserError(f"{len(failed)} of {len(todo)} runs failed: {', '.join(f'{r.name}/seed{r.seed}' for r in failed)}")
    return out
