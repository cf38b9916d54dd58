"""The one training loop: every algorithm and phase as jitted `lax.scan` chunks.

A run is a sequence of phases: the algorithm's pre-training stages (`pretrain`), then "main"
(`init`/`update`, evaluated in the target env). Each phase calls its `update` `steps` times in
chunks of `chunk` updates, one host call per chunk: the dataset lives on the device, batch
indices are drawn with `jax.random` inside the jitted step, metrics are stacked out of the scan
and logged once per chunk. The key of chunk c of phase p is fold_in(fold_in(seed, crc32(p's
name)), c), so a run resumed from a checkpoint repeats exactly the computation of an
uninterrupted run, and the "main" phases of two algorithms at one seed start from the same
networks and draw the same batches whatever pre-training precedes them (paired comparisons).

Run directory:

    config.json              algorithm, resolved configs, data, env, seed: enough to resume
    metrics.csv              main phase, one row per chunk (mean over the chunk's updates)
    metrics-NAME.csv         pre-training phase NAME
    evals.csv                target-env evaluations with the D4RL normalized score
    columns-NAME.npz         per-transition columns a phase added (columns.json: their means)
    checkpoints/NAME.ckpt    latest state of each phase (atomic msgpack, no pickle)
    tb/NAME/                 TensorBoard events of phase NAME (eval/* under main)
    result.json              written when the run finishes: steps, wall time, last evaluation
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import json
import sys
import time
import types
import typing
import zlib
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

import bosa
from bosa import checkpoint, envs, evaluate, reuse, runlock
from bosa.algos import api
from bosa.data.dataset import FIELDS, SOURCE, TARGET, Dataset, concat
from bosa.errors import UserError


@dataclass(frozen=True)
class TrainConfig:
    """Engine settings; `--set` reaches these as well as the algorithm's `Config`."""

    steps: int = 1_000_000  # main-phase updates (the paper's 10⁶ iterations)
    batch_size: int = 256
    target_ratio: float | None = None  # fraction of each batch from D_target; None: uniform over D_mix
    chunk: int = 1000  # updates per host call (one lax.scan)
    eval_every: int = 10_000  # 0: evaluate only at the end
    eval_episodes: int = 10
    checkpoint_every: int = 10_000  # 0: checkpoint only at each phase's end


class TrainingDiverged(UserError):
    """A NaN/inf loss or parameter: the run stops, keeping its last good checkpoint."""


# --- configuration ---------------------------------------------------------------------------


def _parse_value(text: str, hint, key: str):
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if text.lower() == "none" and type(None) in args:
            return None
        (hint,) = [a for a in args if a is not type(None)]
        return _parse_value(text, hint, key)
    if origin is tuple:
        return tuple(_parse_value(t, args[0], key) for t in text.strip("[]()").split(",") if t.strip())
    if hint is bool:
        if text.lower() in ("true", "1", "yes", "false", "0", "no"):
            return text.lower() in ("true", "1", "yes")
        raise UserError(f"--set {key}={text}: expected true or false")
    try:
        return hint(text)
    except ValueError:
        raise UserError(f"--set {key}={text}: expected {hint.__name__}") from None


def _fields(cls) -> dict[str, type]:
    return typing.get_type_hints(cls)


def resolve(algo: api.Algorithm, sets: Sequence[str] = (), env: str | None = None, quality: str | None = None, base: dict | None = None):
    """(algorithm config, train config): paper defaults (the algorithm's and its engine
    settings), then the task's defaults (or `base`, the resolved configs of an existing run),
    then `--set key=value` overrides."""
    algo_fields, train_fields = _fields(algo.Config), _fields(TrainConfig)
    overrides: dict[str, dict] = {"algo": {}, "train": dict(algo.train_defaults)}
    if base is not None:
        overrides = {"algo": dict(base["config"]), "train": dict(base["train"])}
    elif env is not None:
        overrides["algo"].update(algo.task_defaults(envs.parse_variant(env)[0], quality))
    for item in sets:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep:
            raise UserError(f"--set expects key=value, got '{item}'")
        if key in algo_fields:
            overrides["algo"][key] = _parse_value(text.strip(), algo_fields[key], key)
        elif key in train_fields:
            overrides["train"][key] = _parse_value(text.strip(), train_fields[key], key)
        else:
            known = ", ".join(sorted({*algo_fields, *train_fields}))
            raise UserError(f"unknown --set key '{key}' for {algo.name}; known keys: {known}")
    return _from_dict(algo.Config, overrides["algo"]), _from_dict(TrainConfig, overrides["train"])


# --- data ------------------------------------------------------------------------------------


def load_dataset(name_or_path: str) -> Dataset:
    """A dataset file (.npz, .hdf5, Minari dir or id) or a zoo name such as `hopper-medium`."""
    from bosa import data

    return data.load(name_or_path)


def load_source(spec: str, target: Dataset, seed: int = 0) -> Dataset:
    """A source dataset: a file or zoo name, or one generated from the target data —
    `noise:AMPLITUDE` (the paper's noising augmentation) or `pseudo-model` (its model-based
    augmentation with a deliberately under-trained model), each as large as the target."""
    from bosa.data import augment

    kind, _, arg = spec.partition(":")
    if kind == "noise":
        try:
            return augment.noise_source(target, float(arg), seed=seed)
        except ValueError:
            raise UserError(f"--source noise:AMPLITUDE needs a number, got '{spec}'") from None
    if kind == "pseudo-model" and not arg:
        return augment.pseudo_model_source(target, seed=seed)
    return load_dataset(spec)


def _join(parts: Sequence[Dataset]) -> Dataset:
    if len(parts) == 1:
        return parts[0]
    arrays = {k: np.concatenate([getattr(p, k) for p in parts]) for k in FIELDS}
    return Dataset(**arrays, metadata={"parts": [p.metadata for p in parts]})


def mix(target: Dataset, sources: Sequence[Dataset] = ()) -> Dataset:
    """Target rows first (domain 0), then every source (domain 1): the layout the sampler expects."""
    if sources:
        return concat(target, _join(sources))
    return target.replace(domain=np.full(len(target), TARGET, np.int8))


def fingerprint(data: Dataset) -> str:
    h = hashlib.sha256()
    for v in data.arrays().values():
        h.update(np.ascontiguousarray(v).tobytes())
    return h.hexdigest()


def make_spec(data: Dataset) -> api.Spec:
    mean, std = data.normalization()
    n_source = int((data.domain == SOURCE).sum())
    return api.Spec(data.obs_dim, data.act_dim, mean, std, len(data) - n_source, n_source)


def _device_data(data: Dataset) -> dict:
    cols = {k: getattr(data, k) for k in ("observations", "actions", "rewards", "next_observations")}
    cols["terminals"] = data.terminals.astype(np.float32)
    cols["domain"] = data.domain.astype(np.int32)
    return jax.device_put(cols)


@dataclass(frozen=True)
class Sampler:
    """batch(data, key): `batch_size` row indices drawn on the device, uniformly from rows
    [lo, hi), or `ratio` of them from the target rows [0, n_target) and the rest from the
    source rows [n_target, n). `lead` prepends axes (one batch per ensemble member)."""

    lo: int
    hi: int
    n_target: int
    n: int
    batch_size: int
    lead: tuple[int, ...] = ()
    ratio: float | None = None

    def __call__(self, data, key):
        shape = (*self.lead, self.batch_size)
        if self.ratio is None:
            idx = jax.random.randint(key, shape, self.lo, self.hi)
        else:
            k_t, k_s = jax.random.split(key)
            n_tb = round(self.ratio * self.batch_size)
            from_target = jax.random.randint(k_t, (*self.lead, n_tb), 0, self.n_target)
            from_source = jax.random.randint(k_s, (*self.lead, self.batch_size - n_tb), self.n_target, self.n)
            idx = jnp.concatenate([from_target, from_source], -1)
        return {k: v[idx] for k, v in data.items()}


def sampler(phase: api.Phase, spec: api.Spec) -> Sampler:
    n_t, n = spec.n_target, spec.n_target + spec.n_source
    lo, hi = {"all": (0, n), "target": (0, n_t), "source": (n_t, n)}[phase.rows]
    if hi <= lo:
        raise UserError(f"phase '{phase.name}' samples {phase.rows} rows but there are none")
    ratio = phase.target_ratio
    if ratio is not None and not (0 <= ratio <= 1 and n_t > 0 and (spec.n_source > 0 or ratio == 1)):
        raise UserError(f"target_ratio={ratio} needs a value in [0, 1] and target and source rows")
    lead = () if phase.members is None else (phase.members,)
    return Sampler(lo, hi, n_t, n, phase.batch_size, lead, ratio)


# --- the jitted pieces ------------------------------------------------------------------------
# Functions, configs and samplers are static arguments, so a second run in the same process
# (a resume, a test, a sweep) reuses the compiled programs.


@partial(jax.jit, static_argnames=("init", "config", "dims"))
def _init(key, obs_mean, obs_std, pretrained, *, init, config, dims):
    return init(key, api.Spec(dims[0], dims[1], obs_mean, obs_std, dims[2], dims[3], pretrained), config)


def init_state(init, key, spec: api.Spec, config):
    """`init(key, spec, config)` as one compiled call (eager flax init compiles op by op); the
    statistics and pre-trained states are arguments, not constants baked into the program."""
    dims = (spec.obs_dim, spec.act_dim, spec.n_target, spec.n_source)
    mean, std = np.asarray(spec.obs_mean, np.float32), np.asarray(spec.obs_std, np.float32)
    return _init(key, mean, std, dict(spec.pretrained), init=init, config=config, dims=dims)


def _finite(tree):
    leaves = [jnp.isfinite(x).all() for x in jax.tree.leaves(tree) if jnp.issubdtype(x.dtype, jnp.inexact)]
    return jnp.stack(leaves).all() if leaves else jnp.bool_(True)


@partial(jax.jit, static_argnames=("update", "sample", "length"))
def _chunk(state, data, key, *, update, sample, length):
    def body(state, key):
        k_batch, k_update = jax.random.split(key)
        return update(state, sample(data, k_batch), k_update)

    state, metrics = jax.lax.scan(body, state, jax.random.split(key, length))
    no_inf = ~jnp.stack([jnp.isinf(m).any() for m in jax.tree.leaves(metrics)] or [jnp.bool_(False)]).any()
    return state, metrics, _finite(state) & no_inf


def chunk_fn(update, sample: Sampler):
    """(state, data, key, length) -> (state, metrics stacked over `length` updates, finite?)."""
    return lambda state, data, key, length: _chunk(state, data, key, update=update, sample=sample, length=length)


# --- logging ---------------------------------------------------------------------------------


class CsvLog:
    """Append-only CSV, one row per call; on resume, rows past the checkpoint are dropped first."""

    def __init__(self, path: Path, keep_until: int | None):
        self.path, self.fields = path, None
        if keep_until is not None and path.exists():
            rows = list(csv.DictReader(path.open()))
            kept = [r for r in rows if int(r["step"]) <= keep_until]
            if kept:
                self.fields = list(rows[0].keys())
                self._rewrite(kept)
            else:
                path.unlink()
        elif path.exists():
            path.unlink()

    def _rewrite(self, rows: list[dict]):
        """Replace the file (atomically) by `rows` under the header `self.fields`."""
        buf = io.StringIO()
        writer = csv.DictWriter(buf, self.fields)
        writer.writeheader()
        writer.writerows(rows)
        checkpoint.atomic_write_bytes(self.path, buf.getvalue().encode())

    def write(self, row: dict):
        new = self.fields is None
        if new:
            self.fields = list(row)
        elif not row.keys() <= set(self.fields):  # a metric added since the run started: widen the header
            rows = list(csv.DictReader(self.path.open()))
            self.fields += [k for k in row if k not in self.fields]
            self._rewrite(rows)
        with self.path.open("a", newline="") as f:
            writer = csv.DictWriter(f, self.fields)
            if new:
                writer.writeheader()
            writer.writerow(row)


def _chunk_means(metrics: dict) -> dict:
    """Mean of each metric over the steps where it was computed (NaN marks skipped steps)."""
    out = {}
    for k, v in metrics.items():
        v = np.asarray(v, np.float64)
        out[k] = float(np.nanmean(v)) if np.isfinite(v).any() else float("nan")
    return out


class Progress:
    """A rich progress bar per phase, or plain lines when not interactive (or disabled)."""

    def __init__(self, enabled: bool):
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress as Bar, TextColumn, TimeRemainingColumn

        self.console = Console(stderr=True)
        self.bar = None
        if enabled:
            columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(), TextColumn("{task.fields[info]}"))
            self.bar = Bar(*columns, console=self.console)

    def __enter__(self):
        if self.bar:
            self.bar.start()
        return self

    def __exit__(self, *exc):
        if self.bar:
            self.bar.stop()

    def phase(self, name: str, total: int, done: int):
        if self.bar:
            self.task = self.bar.add_task(name, total=total, completed=done, info="")

    def advance(self, step: int, info: str):
        if self.bar:
            self.bar.update(self.task, completed=step, info=info)

    def log(self, text: str):
        if self.bar:
            self.bar.console.print(text)


# --- the run ---------------------------------------------------------------------------------


def _record(algo, config, train_cfg, seed, env, data, data_info) -> dict:
    return {
        "algo": algo.name,
        "seed": seed,
        "env": env,
        "config": asdict(config),
        "train": asdict(train_cfg),
        "data": {
            **(data_info or {}),
            "n_target": int((data.domain == TARGET).sum()),
            "n_source": int((data.domain == SOURCE).sum()),
            "obs_dim": data.obs_dim,
            "act_dim": data.act_dim,
            "sha256": fingerprint(data),
        },
    }


def _differences(a: dict, b: dict, prefix: str = "") -> dict:
    """{dotted key: (a value, b value)} where the record sections `b` defines differ."""
    out = {}
    for k, v in b.items():
        if isinstance(v, dict) and isinstance(a.get(k), dict):
            out.update(_differences(a[k], v, f"{prefix}{k}."))
        elif a.get(k) != v:
            out[f"{prefix}{k}"] = (a.get(k), v)
    return out


def _prepare_dir(out: Path, record: dict, resume: bool, defaults: dict) -> bool:
    """Write config.json for a new run, or check it matches when resuming. True if resuming.
    `defaults` ({section: {field: default}}) stand in for fields a run's bosa did not have yet: a
    setting added later defaults to what the code did before it existed."""
    path = out / "config.json"
    if path.exists():
        if not resume:
            raise UserError(f"{out} already holds a run; pass --resume to continue it or choose another --out")
        stored = json.loads(path.read_text())
        new, defaults = json.loads(json.dumps([record, defaults], default=checkpoint._jsonable))
        stored |= {section: {**fields, **stored.get(section, {})} for section, fields in defaults.items()}
        new["train"]["steps"] = stored["train"]["steps"]  # extending a run with more steps is allowed
        changed = [f"{k} was {a!r}, now {b!r}" for k, (a, b) in _differences(stored, new).items()]
        if changed:
            raise UserError(f"{out} was started differently ({'; '.join(changed[:3])}); use another --out")
        checkpoint.atomic_write_json(path, {**stored, "train": record["train"]})
        return True
    out.mkdir(parents=True, exist_ok=True)
    checkpoint.atomic_write_json(
        path, {**record, "bosa_version": bosa.__version__, "command": " ".join(sys.argv)}
    )
    return False


def _column_summary(name: str, columns: dict, domain: np.ndarray) -> dict:
    out = {}
    for k, v in columns.items():
        v = np.asarray(v, np.float64).reshape(len(domain), -1).mean(-1)
        out[k] = {d: float(v[domain == i].mean()) for d, i in (("target", TARGET), ("source", SOURCE)) if (domain == i).any()}
    return {name: out}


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
    """Run every phase of `algo` on `data` (target rows first, see `mix`); return the final state.

    With `reuse_phases`, a pre-training phase another run already finished on the same rows, seed,
    settings and code is copied, not recomputed (`bosa.reuse`; bit-identical). `phases_from`, a
    run directory, supplies the pre-training phases it finished with the same rows, seed and
    settings whatever bosa code computed them: `_phases_from`."""
    out = Path(out)
    config = config or algo.Config()
    train_cfg = train_cfg or TrainConfig()
    if data.domain is None:
        data = mix(data)
    if env is not None:  # None: a problem without a simulator (no evaluation), e.g. a toy MDP
        envs.parse_variant(env)
    record = _record(algo, config, train_cfg, seed, env, data, data_info)
    with runlock.hold(out):
        return _train(algo, data, env, out, config, train_cfg, seed, resume, progress, record, reuse_phases, phases_from)


def _phases_from(src: Path, algo, config, train_cfg, seed, record, phases) -> tuple[str, ...]:
    """The leading pre-training phases run `src` finished with this run's algorithm, rows, seed,
    chunk and phase settings (`reuse.settings`), which it may have computed with other bosa code:
    the user's word replaces the code hash that guards `bosa.reuse` (e.g. after an edit to the
    engine, a BOSA variant on the ensemble a run fitted for hours)."""
    if not (src / "config.json").exists():
        raise UserError(f"--phases-from {src}: not a run directory (no config.json)")
    theirs = json.loads((src / "config.json").read_text())
    pairs = {"algo": (theirs["algo"], algo.name), "seed": (theirs["seed"], seed), "data sha256": (theirs["data"]["sha256"], record["data"]["sha256"]), "chunk": (theirs["train"]["chunk"], train_cfg.chunk)}  # fmt: skip
    differ = [f"{k} {a!r} there, {b!r} here" for k, (a, b) in pairs.items() if a != b]
    if differ:
        raise UserError(f"--phases-from {src}: another problem ({'; '.join(differ)})")
    main = phases[-1]
    their_config = _from_dict(type(config), theirs["config"])  # fields it predates take their defaults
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


def _train(algo, data, env, out, config, train_cfg, seed, resume, progress, record, reuse_phases, phases_from):
    """`train`'s body, run while this process holds the run folder's lock."""
    resuming = _prepare_dir(out, record, resume, {"config": asdict(type(config)()), "train": asdict(TrainConfig())})
    (out / "result.json").unlink(missing_ok=True)  # a resumed run may be extended
    t0, wall_before = time.perf_counter(), _stored_wall_time(out) if resuming else 0.0
    wall = lambda: wall_before + time.perf_counter() - t0
    spec = make_spec(data)
    device_data = {**_device_data(data), **jax.device_put(algo.columns(config, data))}
    main = api.Phase("main", train_cfg.steps, algo.init, algo.update, train_cfg.batch_size, target_ratio=train_cfg.target_ratio)
    phases = algo.phases(config, main)
    copyable = _phases_from(Path(phases_from), algo, config, train_cfg, seed, record, phases) if phases_from else ()
    from tensorboardX import SummaryWriter

    pretrained, column_stats, reused = {}, {}, []
    reuse_key = reuse.first_key(record["data"]["sha256"], seed, train_cfg.chunk) if reuse_phases else None
    with Progress(progress) as bar:
        for index, phase in enumerate(phases):
            key = phase_key(seed, phase.name)
            reuse_key = reuse.next_key(reuse_key, index, phase) if phase.name != "main" else None
            phase_spec = dataclasses.replace(spec, pretrained=dict(pretrained))
            state = init_state(phase.init, jax.random.fold_in(key, 0), phase_spec, config)
            ckpt = out / "checkpoints" / f"{phase.name}.ckpt"
            step, finished, same_code = 0, False, True
            if resuming and ckpt.exists():
                state, meta = checkpoint.load(ckpt, state)
                step, finished = meta["step"], meta.get("finished", False)
                same_code = meta.get("reuse_key") == reuse_key  # only what this code computed is published
                if meta.get("reused"):
                    reused.append(phase.name)
            published, origin = None, reuse.root()
            if step < phase.steps and phase.name in copyable:
                published, origin = reuse.copy_phase(Path(phases_from), out, phase.name), phases_from
            elif step < phase.steps and reuse_key is not None:
                published = reuse.fetch(reuse_key, out, phase.name)
            if published is not None:
                state, meta = checkpoint.load(published, state)
                step, finished = meta["step"], meta.get("finished", False)
                checkpoint.save(ckpt, state, **{**meta, "wall_s": wall(), "reused": True})
                reused.append(phase.name)
                bar.log(f"{phase.name}: reused a finished phase of an earlier run ({origin})")
            continuing = resuming or phase.name in reused
            tb = SummaryWriter(str(out / "tb" / phase.name), purge_step=step if continuing else None)
            try:
                state = _run_phase(phase, state, step, key, device_data, phase_spec, algo, env, train_cfg, seed, out, ckpt, continuing, bar, tb, wall, reuse_key)
            finally:
                tb.close()
            if phase.finish is not None:
                path = out / f"columns-{phase.name}.npz"
                if finished and path.exists():
                    with np.load(path, allow_pickle=False) as f:
                        columns = dict(f)
                else:
                    state, columns = jax.jit(phase.finish)(state, device_data, jax.random.fold_in(key, 2))
                    columns = jax.device_get(columns)
                    buf = io.BytesIO()
                    np.savez(buf, **columns)
                    checkpoint.atomic_write_bytes(path, buf.getvalue())
                    checkpoint.save(ckpt, state, phase=phase.name, step=phase.steps, finished=True, wall_s=wall(), reuse_key=reuse_key)
                column_stats.update(_column_summary(phase.name, columns, data.domain))
                checkpoint.atomic_write_json(out / "columns.json", column_stats)
                bar.log(f"{phase.name}: columns {json.dumps(column_stats[phase.name])}")
                device_data = {**device_data, **jax.device_put(columns)}
            if reuse_key is not None and same_code and phase.name not in reused:
                reuse.publish(reuse_key, out, phase.name)
            pretrained[phase.name] = state
    evals = list(csv.DictReader((out / "evals.csv").open())) if (out / "evals.csv").exists() else []
    last = {k: float(v) for k, v in evals[-1].items()} if evals else None
    checkpoint.atomic_write_json(out / "result.json", {"steps": train_cfg.steps, "wall_s": wall(), "reused_phases": reused, "last_eval": last})
    return state


def phase_key(seed: int, name: str) -> jax.Array:
    """A phase's random key, from its name rather than its position among the run's phases."""
    return jax.random.fold_in(jax.random.PRNGKey(seed), zlib.crc32(name.encode()) & 0x7FFFFFFF)


def _due(start: int, step: int, every: int) -> bool:
    """Whether steps (start, step] cross a multiple of `every` (0: never; the phase's end is handled apart)."""
    return every > 0 and step // every > start // every


def _stored_wall_time(out: Path) -> float:
    """Seconds the run had spent up to its latest checkpoint (the time since then was lost)."""
    metas = [checkpoint.load_meta(p) for p in (out / "checkpoints").glob("*.ckpt")]
    return max((m.get("wall_s", 0.0) for m in metas), default=0.0)


def _run_phase(phase, state, step, key, data, spec, algo, env, cfg: TrainConfig, seed, out, ckpt, resuming, bar, tb, wall, reuse_key=None):
    is_main = phase.name == "main"
    run_chunk = chunk_fn(phase.update, sampler(phase, spec))
    metrics_log = CsvLog(out / ("metrics.csv" if is_main else f"metrics-{phase.name}.csv"), step if resuming else None)
    if is_main:
        evals_log = CsvLog(out / "evals.csv", step if resuming else None)
        policy = jax.jit(algo.act)
    bar.phase(phase.name, phase.steps, step)
    chunk_keys = jax.random.fold_in(key, 1)
    while step < phase.steps:
        length = min(cfg.chunk, phase.steps - step)
        t0 = time.perf_counter()
        state, metrics, ok = run_chunk(state, data, jax.random.fold_in(chunk_keys, step // cfg.chunk), length)
        metrics = jax.device_get(metrics)
        start, step = step, step + length
        if not bool(ok):
            bad = sorted(k for k, v in metrics.items() if not np.isfinite(np.asarray(v)[-1]) or np.isinf(v).any())
            kept = checkpoint.load_meta(ckpt)["step"] if ckpt.exists() else None
            where = f"the last good checkpoint (step {kept}) is kept at {ckpt}" if kept is not None else "no checkpoint was written yet"
            raise TrainingDiverged(
                f"phase '{phase.name}' diverged: NaN/inf in {', '.join(bad) or 'the parameters'} "
                f"during steps {start + 1}-{step}; {where}"
            )
        row = {"step": step, **_chunk_means(metrics), "updates_per_s": length / (time.perf_counter() - t0)}
        metrics_log.write(row)
        for k, v in row.items():
            if k != "step":
                tb.add_scalar(f"{phase.name}/{k}", v, step)
        info = " ".join(f"{k} {v:.3g}" for k, v in list(row.items())[1:4])
        if is_main and env is not None and (_due(start, step, cfg.eval_every) or step == phase.steps):
            result = evaluate.evaluate(lambda obs: np.asarray(policy(state, obs)), env, cfg.eval_episodes, seed)
            summary = {"step": step, **result.summary()}
            evals_log.write(summary)
            tb.add_scalar("eval/normalized_score", summary["normalized_mean"], step)
            tb.add_scalar("eval/return", summary["return_mean"], step)
            bar.log(f"step {step}: normalized score {summary['normalized_mean']:.1f} ± {summary['normalized_std']:.1f}")
            info = f"score {summary['normalized_mean']:.1f} " + info
        bar.advance(step, info)
        if _due(start, step, cfg.checkpoint_every) or step == phase.steps:
            checkpoint.save(ckpt, state, phase=phase.name, step=step, wall_s=wall(), reuse_key=reuse_key)
    return state


# --- the command line -----------------------------------------------------------------------


def training_mix(target: Dataset, target_fraction: float, sources: Sequence[str], seed: int) -> Dataset:
    """D_mix as `bosa train` builds it: the target's subset (subset seed 0), then each source."""
    if target_fraction < 1:
        target = target.subset(target_fraction, seed=0)
    return mix(target, [load_source(s, target, seed) for s in sources])


def run_cli(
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
):
    """`bosa train`: resolve the datasets and configs, then `train`. `--out DIR --resume` alone
    continues the run stored in DIR."""
    from bosa import algos

    stored, base = out / "config.json" if out else None, None
    if resume and algo is None and target is None and stored and stored.exists():
        base = json.loads(stored.read_text())
        d = base["data"]
        algo, target, target_fraction, sources, seed, env = base["algo"], d["target"], d["target_fraction"], d["sources"], base["seed"], base["env"]
    if algo is None or target is None:
        raise UserError("--algo and --target are required (or --out DIR --resume to continue a run)")
    algorithm = algos.get(algo, sets)
    resolve(algorithm, sets)  # reject bad --set before loading any data
    if not 0 < target_fraction <= 1:
        raise UserError(f"--target-fraction must be in (0, 1], got {target_fraction}")
    tgt = load_dataset(target)
    env = env or tgt.metadata.get("env")
    if env is None:
        raise UserError(f"target dataset '{target}' does not name its env (metadata 'env'); pass --env VARIANT")
    if envs.spaces(env) != (tgt.obs_dim, tgt.act_dim):
        raise UserError(f"target dataset dims {tgt.obs_dim}/{tgt.act_dim} do not match env '{env}' {envs.spaces(env)}")
    data = training_mix(tgt, target_fraction, sources, seed)
    quality = tgt.metadata.get("quality")
    config, train_cfg = resolve(algorithm, sets, env, quality, base)
    task = envs.parse_variant(env)[0]
    if base is None and algorithm.task_defaults is not api.no_task_defaults and not algorithm.task_defaults(task, quality):
        print(f"note: {algo} has no per-task settings for {task}/{quality or 'unknown quality'}; its Config defaults apply (--set overrides them)", file=sys.stderr)
    name = Path(target).stem if Path(target).suffix else target
    out = out or Path("runs") / f"{algo}-{name}{'-x' + '-'.join(Path(s).stem for s in sources) if sources else ''}-seed{seed}"
    info = {"target": target, "target_fraction": target_fraction, "subset_seed": 0, "sources": list(sources)}
    train(algorithm, data, env, out, config, train_cfg, seed, resume, progress, info, reuse_phases, phases_from)
    return out


# --- loading a finished run ------------------------------------------------------------------


def _from_dict(cls, values: dict):
    hints = _fields(cls)
    fix = lambda k, v: tuple(v) if typing.get_origin(hints[k]) is tuple else v
    return cls(**{k: fix(k, v) for k, v in values.items()})


def templates(algo: api.Algorithm, config, spec: api.Spec) -> dict:
    """Freshly initialized states of every phase, by name: the tree shapes checkpoints load into."""
    states, key = {}, jax.random.PRNGKey(0)
    for phase in algo.phases(config, api.Phase("main", 1, algo.init, algo.update)):
        states[phase.name] = init_state(phase.init, key, dataclasses.replace(spec, pretrained=dict(states)), config)
    return states


def load_run(run_dir: str | Path):
    """(algorithm, main-phase state, config.json record) from a run directory's latest checkpoint."""
    from bosa import algos

    run_dir = Path(run_dir)
    if not (run_dir / "config.json").exists():
        raise UserError(f"{run_dir} is not a run directory (no config.json)")
    record = json.loads((run_dir / "config.json").read_text())
    ckpt = run_dir / "checkpoints" / "main.ckpt"
    if not ckpt.exists():
        raise UserError(f"{run_dir} has no main-phase checkpoint yet")
    algo = algos.get(record["algo"])
    config = _from_dict(algo.Config, record["config"])
    d = record["data"]
    spec = api.Spec(d["obs_dim"], d["act_dim"], np.zeros(d["obs_dim"], np.float32), np.ones(d["obs_dim"], np.float32), d["n_target"], d["n_source"])
    state, meta = checkpoint.load(ckpt, templates(algo, config, spec)["main"])
    return algo, state, {**record, "step": meta["step"]}


def evaluate_run(run_dir: str | Path, episodes: int = 10) -> tuple[dict, dict]:
    """Evaluate a run's latest main-phase policy in its target env: (summary, config.json record)."""
    algo, state, record = load_run(run_dir)
    policy = jax.jit(algo.act)
    result = evaluate.evaluate(lambda obs: np.asarray(policy(state, obs)), record["env"], episodes, record["seed"])
    return {"step": record["step"], **result.summary()}, record
