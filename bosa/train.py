"""`bosa train` as a function: names in, a run directory out.

Resolves the configs (`bosa.engine.resolve`), prints the run's plan (`bosa.engine.plan`) before
any dataset is built, assembles D_mix from zoo names or files (`bosa.data.training_mix`) and
trains (`bosa.engine.train`). Library users who hold `Dataset`s call the engine directly.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Sequence

import numpy as np

from bosa import algos, data, engine, envs, filter_audit, zoo
from bosa.algos import api
from bosa.data.mix import noise_amplitude
from bosa.engine import plan, rundir
from bosa.errors import UserError
from bosa.results import ledger as bosa_ledger
from bosa.zoo import collect


def run(
    algo: str | None,
    target: str | None,
    target_fraction: float = 1.0,
    sources: Sequence[str] = (),
    seed: int = 0,
    out: Path | None = None,
    resume: bool = False,
    env: str | None = None,
    sets: Sequence[str] = (),
    progress: bool = True,
    reuse_phases: bool = True,
    phases_from: Path | None = None,
    tier: str = "paper",
    ledger: Path | None = None,
    quick: bool = False,
    show_plan: bool = False,
) -> Path:
    """Train `algo` on the target (a `target_fraction` subset) plus `sources`; `out` with
    `resume` and nothing else continues the run stored there. Returns the run directory.

    The run's plan (`bosa.engine.plan`) goes to stderr before any work; `show_plan` stops there.
    `quick` caps every phase (`bosa.engine.plan.QUICK`) before `sets` apply.

    `tier` names the phases' budgets (`bosa.engine.tiers`). With `ledger` (a run's folder in the
    results ledger, `results/<tier>/<suite>/<task>/<run>`), a run whose cell already holds it
    is skipped, one that another cell of the tier holds is copied from it, and a finished run is
    recorded there (`bosa.results.ledger`)."""
    stored, base = out / "config.json" if out else None, None
    for note in rundir.recover_checkpoints(out) if resume and out else ():  # before the plan reads them
        print(f"note: {note}", file=sys.stderr)
    if resume and algo is None and target is None and stored and stored.exists():
        base = rundir.read_record(stored)
        d = base["data"]
        missing = [k for k in ("target", "target_fraction", "sources") if k not in d]
        if missing:  # a run the engine was handed data for, not `bosa train`
            raise UserError(f"{stored}: missing key 'data.{missing[0]}'; give the run's whole command (--algo, --target, ...)")
        algo, target, target_fraction, sources, seed, env = base["algo"], d["target"], d["target_fraction"], d["sources"], base["seed"], base["env"]
    if algo is None or target is None:
        raise UserError("--algo and --target are required (or --out DIR --resume to continue a run)")
    if ledger is not None and base is not None:
        raise UserError("--ledger needs the run's whole command (--algo, --target, ...), not --resume alone")
    quick_sets = plan.quick_sets(algos.get(algo, sets)) if quick else []
    user_sets, sets = list(sets), [*quick_sets, *sets]
    wanted = bosa_ledger.request(algo, target, target_fraction, sources, sets, tier, seed, env)
    commit = bosa_ledger.code_commit() if ledger is not None else None  # the code this run trains with
    if ledger is not None and bosa_ledger.holds(bosa_ledger.cell_dir(ledger, seed), wanted):
        print(f"in the ledger already: {bosa_ledger.cell_dir(ledger, seed)}", file=sys.stderr)
        return bosa_ledger.cell_dir(ledger, seed)
    same = bosa_ledger.adopt(ledger, seed, wanted) if ledger is not None else None
    if same is not None:
        print(f"ledger: {bosa_ledger.cell_dir(ledger, seed)} copies {same} (the same run)", file=sys.stderr)
        return bosa_ledger.cell_dir(ledger, seed)
    algorithm = algos.get(algo, sets)
    engine.resolve(algorithm, sets)  # reject bad --set before loading any data
    engine.check_seed(seed)
    for s in sources:
        if data.is_augmentation(s) and s.startswith("noise"):
            noise_amplitude(s)
    if not 0 < target_fraction <= 1:
        raise UserError(f"--target-fraction must be in (0, 1], got {target_fraction}")
    tgt = None if zoo.is_name(target) else zoo.load(target)  # a zoo name is built after the plan
    named_env, quality = collect.parse_name(target) if tgt is None else (tgt.metadata.get("env"), tgt.metadata.get("quality"))
    env = env or named_env
    if env is None:
        raise UserError(f"target dataset '{target}' does not name its env (metadata 'env'); pass --env VARIANT")
    files = {s: zoo.load(s) for s in sources if not data.is_augmentation(s) and not zoo.is_name(s)}
    builds, rows = _data_work(target, target_fraction, sources, tgt, files)  # refuses a zoo name without data at once
    config, train_cfg = engine.resolve(algorithm, sets, env, quality, base, tier)
    task = envs.parse_variant(env)[0]
    if base is None and algorithm.task_defaults is not api.no_task_defaults and not algorithm.task_defaults(task, quality):
        print(f"note: {algo} has no per-task settings for {task}/{quality or 'unknown quality'}; its Config defaults apply (--set overrides them)", file=sys.stderr)
    name = Path(target).stem if Path(target).suffix else target
    out = out or Path("runs") / f"{algo}-{name}{'-x' + '-'.join(Path(s).stem for s in sources) if sources else ''}-seed{seed}"
    where = plan.sources(algorithm, env, quality, base, tier, quick_sets, user_sets)
    title = f"{algo} on {target}" + (f" ({target_fraction:.0%})" if target_fraction < 1 else "") + "".join(f" + {s}" for s in sources) + f", seed {seed}"
    load_mixed = lambda: zoo.load_mix(tgt, target_fraction, [files.get(s, s) for s in sources], seed)
    mixed, copied = None, frozenset()
    if not builds and (phases_from is not None or reuse_phases):  # the rows are at hand: find the phases to copy
        tgt = tgt or zoo.load(target)
        mixed = load_mixed()
        copied = plan.from_run(phases_from, algorithm, config, train_cfg, mixed, seed) if phases_from else plan.published(algorithm, config, train_cfg, mixed, seed)
    print(plan.text(title, plan.make(algorithm, config, train_cfg, env, builds, rows, where, out if resume else None, copied, "--phases-from" if phases_from else "published")), file=sys.stderr, flush=True)
    if show_plan:
        return out
    tgt = tgt or zoo.load(target)
    if envs.spaces(env) != (tgt.obs_dim, tgt.act_dim):
        raise UserError(f"target dataset dims {tgt.obs_dim}/{tgt.act_dim} do not match env '{env}' {envs.spaces(env)}")
    mixed = load_mixed() if mixed is None else mixed
    info = {"target": target, "target_fraction": target_fraction, "subset_seed": 0, "sources": list(sources)}
    engine.train(algorithm, mixed, env, out, config, train_cfg, seed, resume, progress, info, reuse_phases, phases_from)
    if filter_audit.write_for_run(out, mixed, env, seed, _outside(tgt, target_fraction)) is not None:
        print(f"filter audit: {out / 'filter.json'}, {out / 'filter.png'}", file=sys.stderr)
    if ledger is not None:
        target_rows = data.fingerprint(mixed.take(mixed.domain == data.TARGET))  # pairs it with a run on the target alone
        summary = bosa_ledger.write(out, bosa_ledger.cell_dir(ledger, seed), wanted, commit, target_rows)
        print(f"ledger: {bosa_ledger.cell_dir(ledger, seed)} (final score {summary['final_score']:.1f})", file=sys.stderr)
    return out


def _outside(tgt, target_fraction: float):
    """The target rows outside the run's subset (None when it trains on all of them)."""
    if target_fraction >= 1:
        return None
    return tgt.take(np.setdiff1d(np.arange(len(tgt)), tgt.subset_index(target_fraction, 0)))


def _data_work(target: str, target_fraction: float, sources: Sequence[str], tgt, files: dict) -> tuple[list[tuple[str, int]], int]:
    """(the zoo datasets to build first, with their transitions; about how many rows D_mix holds)."""
    named = [s for s in (target, *sources) if not data.is_augmentation(s) and zoo.is_name(s)]
    builds = [(s, n) for s in dict.fromkeys(named) if (n := collect.to_build(s))]
    size = collect.size_of
    target_rows = round(target_fraction * (len(tgt) if tgt is not None else size(target)))
    rows = [target_rows if data.is_augmentation(s) else len(files[s]) if s in files else size(s) for s in sources]
    return builds, target_rows + sum(rows)
