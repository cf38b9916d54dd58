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
sources, env, steps, set, seeds. Rerunning a sweep skips finished runs (their result.json) and
resumes interrupted ones from their checkpoints, so a sweep survives a kill or a session's end.
The local backend runs `workers` runs at once, each in its own process.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from bosa.errors import UserError

RUN_KEYS = {"algo", "target", "target_fraction", "sources", "env", "steps", "set", "seeds"}
BACKENDS = ("local",)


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

    def command(self) -> list[str]:
        """The `bosa train` command line of this run (what a worker executes)."""
        cmd = ["--algo", self.algo, "--target", self.target, "--target-fraction", str(self.target_fraction)]
        for s in self.sources:
            cmd += ["--source", s]
        if self.env:
            cmd += ["--env", self.env]
        if self.steps is not None:
            cmd += ["--steps", str(self.steps)]
        for s in self.sets:
            cmd += ["--set", s]
        return [*cmd, "--seed", str(self.seed), "--out", str(self.out), "--resume", "--no-progress"]

    def status(self) -> str:
        """done (finished with this run's steps), partial (started or shorter), or new."""
        result = self.out / "result.json"
        if result.exists() and (self.steps is None or json.loads(result.read_text())["steps"] == self.steps):
            return "done"
        return "partial" if (self.out / "config.json").exists() else "new"


def load(path: str | Path) -> tuple[Path, list[Run]]:
    """(output folder, runs) of a spec file; every problem is a one-line UserError."""
    path = Path(path)
    if not path.exists():
        raise UserError(f"sweep spec {path}: no such file")
    try:
        spec = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as err:
        raise UserError(f"sweep spec {path}: not valid TOML ({err})") from None
    unknown = set(spec) - {"out", "seeds", "defaults", "runs"}
    if unknown:
        raise UserError(f"sweep spec {path}: unknown top-level key(s) {', '.join(sorted(unknown))}")
    out = Path(spec.get("out", Path("runs") / path.stem))
    defaults = spec.get("defaults", {})
    runs = []
    if not spec.get("runs"):
        raise UserError(f"sweep spec {path}: no [runs.NAME] tables")
    for name, table in spec["runs"].items():
        where = f"sweep spec {path}, run '{name}'"
        for part in (defaults, table):
            bad = set(part) - RUN_KEYS
            if bad:
                raise UserError(f"{where}: unknown key(s) {', '.join(sorted(bad))}; allowed: {', '.join(sorted(RUN_KEYS))}")
        merged = {**defaults, **table, "set": [*defaults.get("set", []), *table.get("set", [])]}
        if "algo" not in merged or "target" not in merged:
            raise UserError(f"{where}: needs algo and target")
        seeds = merged.get("seeds", spec.get("seeds", [0]))
        if not isinstance(seeds, list) or not all(isinstance(s, int) for s in seeds):
            raise UserError(f"{where}: seeds must be a list of integers")
        for seed in seeds:
            runs.append(
                Run(
                    name, seed, merged["algo"], merged["target"], out / name / f"seed{seed}",
                    float(merged.get("target_fraction", 1.0)), tuple(merged.get("sources", ())),
                    merged.get("env"), merged.get("steps"), tuple(merged["set"]),
                )  # fmt: skip
            )
    return out, runs


def _log_path(run: Run) -> Path:
    return run.out.parent / f"seed{run.seed}.log"


def _start(run: Run, env: dict) -> subprocess.Popen:
    _log_path(run).parent.mkdir(parents=True, exist_ok=True)
    log = _log_path(run).open("a")
    cmd = [sys.executable, "-m", "bosa.cli", "train", *run.command()]
    return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env)


def run(spec_path: str | Path, backend: str = "local", workers: int = 1, only: tuple[str, ...] = (), log=print) -> Path:
    """Train every unfinished run of the spec; return the sweep's output folder."""
    if backend not in BACKENDS:
        raise UserError(f"unknown backend '{backend}'; available: {', '.join(BACKENDS)}")
    if workers < 1:
        raise UserError(f"--workers must be >= 1, got {workers}")
    out, runs = load(spec_path)
    if only:
        missing = set(only) - {r.name for r in runs}
        if missing:
            raise UserError(f"--only: no run named {', '.join(sorted(missing))} in {spec_path}")
        runs = [r for r in runs if r.name in only]
    todo = [r for r in runs if r.status() != "done"]
    log(f"sweep {spec_path}: {len(runs)} runs, {len(runs) - len(todo)} done, {len(todo)} to train, {workers} at a time -> {out}")
    env = dict(os.environ)
    if workers > 1:  # processes sharing one accelerator must not each grab most of its memory
        env.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    pending, active, failed = list(todo), {}, []
    while pending or active:
        while pending and len(active) < workers:
            r = pending.pop(0)
            log(f"start {r.name} seed {r.seed} ({r.status()}); log: {_log_path(r)}")
            active[r] = (_start(r, env), time.perf_counter())
        time.sleep(1.0)
        for r, (proc, t0) in list(active.items()):
            if proc.poll() is None:
                continue
            del active[r]
            took = f"{time.perf_counter() - t0:.0f} s"
            if proc.returncode == 0 and r.status() == "done":
                log(f"done  {r.name} seed {r.seed} in {took}")
            else:
                failed.append(r)
                log(f"FAILED {r.name} seed {r.seed} (exit {proc.returncode}) after {took}; see {_log_path(r)}")
    if failed:
        raise UserError(f"{len(failed)} of {len(todo)} runs failed: {', '.join(f'{r.name}/seed{r.seed}' for r in failed)}")
    return out
