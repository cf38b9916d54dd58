"""The one training loop: every algorithm's phases, each as a sequence of jitted chunks.

A run is a sequence of phases: the algorithm's pre-training stages (`pretrain`), then "main"
(`init`/`update`, evaluated in the target env). The key of chunk c of phase p is
fold_in(fold_in(seed, crc32(p's name)), c), so a run resumed from a checkpoint repeats exactly
the computation of an uninterrupted run (an evaluation inside a chunk splits it; each part keeps
its updates' keys), and the "main" phases of two algorithms at one seed start from the same
networks and draw the same batches whatever pre-training precedes them (paired comparisons). A
finished pre-training phase another run computed on the same rows, seed, settings and code is
copied instead (`bosa.engine.reuse`).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import jax
import numpy as np

from bosa import atomic, checkpoint, envs, evaluate, rates, runlock
from bosa.algos import api
from bosa.data import Dataset, mix
from bosa.engine import reuse, rundir
from bosa.engine.chunk import chunk_fn, device_data, init_state, make_spec, phase_key, sampler
from bosa.engine.config import TrainConfig, check_seed, from_dict, validate
from bosa.errors import UserError
from bosa.progress import Progress


class TrainingDiverged(UserError):
    """A NaN/inf loss or parameter: the run stops, keeping its last good checkpoint."""


@dataclass
class Run:
    """What every phase of one run shares."""

    algo: api.Algorithm
    config: object
    cfg: TrainConfig
    seed: int
    env: str | None
    out: Path
    domain: np.ndarray  # each training row's domain (target 0, source 1)
    data: dict  # the training rows on the device, with the columns phases added
    spec: api.Spec
    bar: Progress
    wall: Callable[[], float]  # seconds spent on this run, across resumes


def train(
    algo: api.Algorithm,
    data: Dataset,
    env: str | None,
    out: str | Path,
    config=None,
    train_cfg: TrainConfig | None = None,
    seed: int = 0,
    resume: bool = False,
    progress: bool = False,
    data_info: dict | None = None,
    reuse_phases: bool = True,
    phases_from: str | Path | None = None,
):
    """Run every phase of `algo` on `data` (target rows first, see `bosa.data.mix`); return the
    final state.

    With `reuse_phases`, a pre-training phase another run already finished on the same rows, seed,
    settings and code is copied, not recomputed (`bosa.engine.reuse`; bit-identical). `phases_from`, a
    run directory, supplies the pre-training phases it finished with the same rows, seed and
    settings whatever bosa code computed them: `phases_from_run`."""
    out = Path(out)
    config = config or algo.Config()
    train_cfg = train_cfg or TrainConfig()
    for settings in (config, train_cfg):
        validate(settings)
    check_seed(seed)
    if data.domain is None:
        data = mix(data)
    if env is not None:  # None: a problem without a simulator (no evaluation), e.g. a toy MDP
        envs.parse_variant(env)
    check_batches(run_phases(algo, config, train_cfg), data)
    record = rundir.run_record(algo, config, train_cfg, seed, env, data, data_info)
    with runlock.hold(out):
        before, kept = set(out.iterdir()), rundir.snapshot(out)
        try:
            return _train(algo, data, env, out, config, train_cfg, seed, resume, progress, record, reuse_phases, phases_from)
        except BaseException:
            rundir.remove_unsaved(out, before)
            rundir.restore_unchanged(out, kept)
            raise


def _train(algo, data, env, out, config, train_cfg, seed, resume, progress, record, reuse_phases, phases_from):
    """`train`'s body, run while this process holds the run folder's lock."""
    for note in rundir.recover_checkpoints(out) if resume else ():
        print(f"note: {note}", file=sys.stderr)
    resuming = rundir.prepare_dir(out, record, resume, {"config": asdict(type(config)()), "train": asdict(TrainConfig())})
    (out / "result.json").unlink(missing_ok=True)  # a resumed run may be extended
    t0, wall_before = time.perf_counter(), rundir.stored_wall_time(out) if resuming else 0.0
    spec = make_spec(data)
    rows = device_data(data)
    phases = run_phases(algo, config, train_cfg)
    copyable = phases_from_run(Path(phases_from), algo, config, train_cfg, seed, record, phases) if phases_from else ()
    pretrained, column_stats, reused = {}, {}, []
    reuse_key = reuse.first_key(record["data"]["sha256"], seed, train_cfg.chunk) if reuse_phases else None
    with Progress(progress) as bar:
        run = Run(algo, config, train_cfg, seed, env, out, data.domain, rows, spec, bar, lambda: wall_before + time.perf_counter() - t0)
        for index, phase in enumerate(phases):
            reuse_key = reuse.next_key(reuse_key, index, phase) if phase.name != "main" else None
            run.spec = dataclasses.replace(spec, pretrained=dict(pretrained))
            if phase.name == "main" and algo.main_columns is not None:
                _add_main_columns(run, data, column_stats)
            state = _phase(run, phase, resuming, reuse_key, reused, copyable, phases_from, column_stats)
            pretrained[phase.name] = state
    evals = rundir.CsvLog.read(out / "evals.csv")
    last = {k: float(v) for k, v in evals[-1].items()} if evals else None
    trained = {p.name: _last_step(out / ("metrics.csv" if p.name == "main" else f"metrics-{p.name}.csv")) for p in phases}
    result = {"steps": train_cfg.steps, "wall_s": run.wall(), "reused_phases": reused, "phase_steps": trained, "last_eval": last}
    atomic.write_json(out / "result.json", result)
    return state


def check_batches(phases, data: Dataset) -> None:
    """Refuse a phase whose batch is larger than the rows it samples from (a setting mistaken by
    orders of magnitude: the device would run out of memory, or train on repeats of a few rows)."""
    n_source = int((data.domain != 0).sum())
    rows = {"all": len(data), "target": len(data) - n_source, "source": n_source}
    for phase in phases:
        if phase.steps and rows[phase.rows] and phase.batch_size > rows[phase.rows]:
            raise UserError(f"phase '{phase.name}': a batch of {phase.batch_size:,} rows is larger than the {rows[phase.rows]:,} {phase.rows} rows it samples from; lower its batch size")


def _last_step(metrics_csv: Path) -> int:
    """The last step a phase logged (fewer than its steps when it stopped early); 0 if none."""
    rows = rundir.CsvLog.read(metrics_csv)
    return int(rows[-1]["step"]) if rows else 0


def run_phases(algo: api.Algorithm, config, train_cfg: TrainConfig) -> tuple[api.Phase, ...]:
    """Every phase of a run, the engine's "main" (`--steps` updates) last."""
    main = api.Phase("main", train_cfg.steps, algo.init, algo.update, train_cfg.batch_size, target_ratio=train_cfg.target_ratio)
    return algo.phases(config, main)


def _phase(run: Run, phase: api.Phase, resuming: bool, reuse_key, reused: list, copyable, phases_from, column_stats: dict):
    """One phase: restore it (own checkpoint, a published or copied phase), train what is left,
    add its columns, publish it."""
    key = phase_key(run.seed, phase.name)
    state = init_state(phase.init, jax.random.fold_in(key, 0), run.spec, run.config)
    ckpt = run.out / "checkpoints" / f"{phase.name}.ckpt"
    step, finished, same_code = 0, False, True
    if resuming and ckpt.exists():
        state, meta = checkpoint.load(ckpt, state)
        step, finished = meta["step"], meta.get("finished", False)
        same_code = meta.get("reuse_key") == reuse_key  # only what this code computed is published
        if meta.get("reused"):
            reused.append(phase.name)
    published, origin = None, reuse.root()
    if step < phase.steps and phase.name in copyable:
        published, origin = reuse.copy_phase(Path(phases_from), run.out, phase.name), phases_from
    elif step < phase.steps and reuse_key is not None:
        published = reuse.fetch(reuse_key, run.out, phase.name)
    if published is not None:
        state, meta = checkpoint.load(published, state)
        step, finished = meta["step"], meta.get("finished", False)
        checkpoint.save(ckpt, state, **{**meta, "wall_s": run.wall(), "reused": True})
        reused.append(phase.name)
        run.bar.log(f"{phase.name}: reused a finished phase of an earlier run ({origin})")
    continuing = resuming or phase.name in reused
    from tensorboardX import SummaryWriter

    tb = SummaryWriter(str(run.out / "tb" / phase.name), purge_step=step if continuing else None)
    try:
        state = _run_phase(run, phase, state, step, key, ckpt, continuing, tb, reuse_key)
    finally:
        tb.close()
    if phase.finish is not None:
        state = _add_columns(run, phase, state, key, ckpt, finished, reuse_key, column_stats)
    if reuse_key is not None and same_code and phase.name not in reused:
        reuse.publish(reuse_key, run.out, phase.name)
    return state


def _add_columns(run: Run, phase: api.Phase, state, key, ckpt: Path, finished: bool, reuse_key, column_stats: dict):
    """A phase's per-transition columns (`phase.finish`), computed once and stored beside the run."""
    path = run.out / f"columns-{phase.name}.npz"
    if finished and path.exists():
        with np.load(path, allow_pickle=False) as f:
            columns = dict(f)
    else:
        t0 = time.perf_counter()
        state, columns = jax.jit(phase.finish)(state, run.data, jax.random.fold_in(key, 2))
        columns = jax.device_get(columns)
        rates.record(rates.finish_key(run.algo.name, phase, run.config), len(run.domain), time.perf_counter() - t0, cold=True)
        buf = io.BytesIO()
        np.savez(buf, **columns)
        atomic.write_bytes(path, buf.getvalue())
        checkpoint.save(ckpt, state, phase=phase.name, step=phase.steps, finished=True, wall_s=run.wall(), reuse_key=reuse_key)
    column_stats.update(rundir.column_summary(phase.name, columns, run.domain))
    atomic.write_json(run.out / "columns.json", column_stats)
    run.bar.log(f"{phase.name}: columns {json.dumps(column_stats[phase.name])}")
    run.data = {**run.data, **jax.device_put(columns)}
    return state


def _add_main_columns(run: Run, data: Dataset, column_stats: dict):
    """The algorithm's host-side columns for the main phase (`api`'s ``main_columns``)."""
    columns = run.algo.main_columns(run.config, run.data, data, run.env, run.seed)
    if columns:
        column_stats.update(rundir.column_summary("main", columns, run.domain))
        atomic.write_json(run.out / "columns.json", column_stats)
        run.bar.log(f"main: columns {json.dumps(column_stats['main'])}")
        run.data = {**run.data, **jax.device_put(columns)}


def _due(start: int, step: int, every: int) -> bool:
    """Whether steps (start, step] cross a multiple of `every` (0: never; the phase's end is handled apart)."""
    return every > 0 and step // every > start // every


def _next_stop(step: int, chunk: int, eval_every: int, steps: int) -> int:
    """Where the chunk run from `step` ends: the end of chunk `step // chunk`, the next evaluation
    (`eval_every`; 0: none) or the phase's end. A chunk an evaluation splits keeps its keys."""
    stops = [(step // chunk + 1) * chunk, steps] + ([(step // eval_every + 1) * eval_every] if eval_every > 0 else [])
    return min(stops)


def _run_phase(run: Run, phase: api.Phase, state, step: int, key, ckpt: Path, resuming: bool, tb, reuse_key=None):
    cfg, is_main = run.cfg, phase.name == "main"
    evaluates = is_main and run.env is not None
    run_chunk = chunk_fn(phase.update, sampler(phase, run.spec))
    metrics_log = rundir.CsvLog(run.out / ("metrics.csv" if is_main else f"metrics-{phase.name}.csv"), step if resuming else None)
    if is_main:
        evals_log = rundir.CsvLog(run.out / "evals.csv", step if resuming else None)
        policy = jax.jit(run.algo.act)
    run.bar.phase(phase.name, phase.steps, step)
    stop = phase.early_stop
    watched = [(int(r["step"]), float(r[stop.metric])) for r in rundir.CsvLog.read(metrics_log.path)] if stop and resuming else []
    chunk_keys = jax.random.fold_in(key, 1)
    timed, evaluated = [], 0  # (updates, seconds) of each chunk, for this machine's rates (`bosa.rates`)
    while step < phase.steps:
        length = _next_stop(step, cfg.chunk, cfg.eval_every if evaluates else 0, phase.steps) - step
        t0 = time.perf_counter()
        state, metrics, ok = run_chunk(state, run.data, jax.random.fold_in(chunk_keys, step // cfg.chunk), length, step % cfg.chunk)
        metrics = jax.device_get(metrics)
        timed.append((length, time.perf_counter() - t0))
        start, step = step, step + length
        if not bool(ok):
            bad = sorted(k for k, v in metrics.items() if not np.isfinite(np.asarray(v)[-1]) or np.isinf(v).any())
            kept = checkpoint.load_meta(ckpt)["step"] if ckpt.exists() else None
            where = f"the last good checkpoint (step {kept}) is kept at {ckpt}" if kept is not None else "no checkpoint was written yet"
            raise TrainingDiverged(
                f"phase '{phase.name}' diverged: NaN/inf in {', '.join(bad) or 'the parameters'} "
                f"during steps {start + 1}-{step}; {where}"
            )
        row = {"step": step, **rundir.chunk_means(metrics), "updates_per_s": length / (time.perf_counter() - t0)}
        metrics_log.write(row)
        for k, v in row.items():
            if k != "step":
                tb.add_scalar(f"{phase.name}/{k}", v, step)
        info = " ".join(f"{k} {v:.3g}" for k, v in list(row.items())[1:-1][:3])
        if evaluates and (_due(start, step, cfg.eval_every) or step == phase.steps):
            t0 = time.perf_counter()
            result = evaluate.evaluate(lambda obs: np.asarray(policy(state, obs)), run.env, cfg.eval_episodes, run.seed)
            summary = {"step": step, **result.summary()}
            evaluated += 1
            if evaluated > 1:  # the first compiles the policy
                rates.record(rates.EVALUATE, cfg.eval_episodes * summary["length_mean"], time.perf_counter() - t0)
            evals_log.write(summary)
            tb.add_scalar("eval/normalized_score", summary["normalized_mean"], step)
            tb.add_scalar("eval/return", summary["return_mean"], step)
            run.bar.log(f"step {step}: normalized score {summary['normalized_mean']:.1f} ± {summary['normalized_std']:.1f}")
            info = f"score {summary['normalized_mean']:.1f} " + info
        run.bar.advance(step, info)
        if stop is not None:
            watched.append((step, row[stop.metric]))
            if stop.stop_step(watched) is not None:  # saved as finished: a resumed run trains it no further
                checkpoint.save(ckpt, state, phase=phase.name, step=phase.steps, wall_s=run.wall(), reuse_key=reuse_key)
                run.bar.log(f"{phase.name}: stopped at step {step}: {stop.metric} {min(v for _, v in watched):.4g} was not bettered by {stop.min_delta:g} in {stop.patience} steps")
                break
        if _due(start, step, cfg.checkpoint_every) or step == phase.steps:
            checkpoint.save(ckpt, state, phase=phase.name, step=step, wall_s=run.wall(), reuse_key=reuse_key)
    if len(timed) > 1:  # the median chunk after the first: a chunk of a new length compiles
        rates.record(rates.phase_key(run.algo.name, phase, run.config), float(np.median([n / s for n, s in timed[1:]])), 1.0)
    return state


def phases_from_run(src: Path, algo, config, train_cfg, seed, record, phases) -> tuple[str, ...]:
    """The leading pre-training phases run `src` finished with this run's algorithm, rows, seed,
    chunk and phase settings (`reuse.settings`), which it may have computed with other bosa code:
    the user's word replaces the code hash that guards `bosa.engine.reuse` (e.g. after an edit to the
    engine, a BOSA variant on the ensemble a run fitted for hours)."""
    if not (src / "config.json").exists():
        raise UserError(f"--phases-from {src}: not a run directory (no config.json)")
    theirs = rundir.read_record(src / "config.json")
    pairs = {"algo": (theirs["algo"], algo.name), "seed": (theirs["seed"], seed), "data sha256": (theirs["data"]["sha256"], record["data"]["sha256"]), "chunk": (theirs["train"]["chunk"], train_cfg.chunk)}  # fmt: skip
    differ = [f"{k} {a!r} there, {b!r} here" for k, (a, b) in pairs.items() if a != b]
    if differ:
        raise UserError(f"--phases-from {src}: another problem ({'; '.join(differ)})")
    main = phases[-1]
    their_config = from_dict(type(config), theirs["config"])  # fields it predates take their defaults
    shared = []
    for mine, their in zip(phases[:-1], algo.phases(their_config, main)[:-1]):
        ckpt = src / "checkpoints" / f"{mine.name}.ckpt"
        meta = checkpoint.load_meta(ckpt) if ckpt.exists() else {}
        done = meta.get("step", -1) >= mine.steps and (mine.finish is None or meta.get("finished", False))
        if mine.identity is None or reuse.settings(mine) != reuse.settings(their) or not done:
            break
        shared.append(mine.name)
    if not shared:
        raise UserError(f"--phases-from {src}: it finished no pre-training phase with this run's settings")
    return tuple(shared)
