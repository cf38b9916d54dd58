"""A run's plan, printed before any work starts: the datasets it builds first, its phases with
their steps and where each count comes from, and the wall time this machine's rates predict
(`bosa.rates`). A run at the paper's budget costs hours; the plan says so up front.

A phase's count comes from the last layer that changed it: the algorithm's default (or the
stored run being resumed), the budget tier (`--tier`), `--quick`, then each `--set` in order. A
pre-training phase the reuse store holds for the same rows, seed, settings and code (`bosa.engine.reuse`)
is copied, and costs nothing.
"""

from __future__ import annotations

import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from bosa import checkpoint, data, rates
from bosa.algos import api
from bosa.engine import reuse
from bosa.engine.config import TrainConfig, resolve
from bosa.engine.loop import phases_from_run, run_phases

# `--quick`: every phase capped at a few thousand steps and the CVAEs at 256 units: a look at
# the whole pipeline in minutes, not its results. Only the keys an algorithm has apply.
QUICK = {
    "steps": 2000, "vae_steps": 2000, "transition_steps": 2000, "model_steps": 2000, "prior_steps": 2000,
    "classifier_steps": 2000, "bc_steps": 500, "vae_hidden": 256, "eval_every": 500, "eval_episodes": 5,
}  # fmt: skip
EPISODE_STEPS = 1000  # an evaluation episode's most steps (Gymnasium's time limit)


def quick_sets(algo: api.Algorithm) -> list[str]:
    """`--quick` as `--set key=value` items (`QUICK`), for the keys `algo` and `TrainConfig` have."""
    keys = {*typing.get_type_hints(algo.Config), *typing.get_type_hints(TrainConfig)}
    return [f"{k}={v}" for k, v in QUICK.items() if k in keys]


def sources(algo, env, quality, base, tier: str, quick: Sequence[str], sets: Sequence[str]) -> dict[str, str]:
    """Phase name -> where its steps come from: the last layer (module doc) that changed them."""
    layers = [("stored run" if base is not None else "default", "paper", ())]
    if tier != "paper":
        layers.append((f"--tier {tier}", tier, ()))
    if quick:
        layers.append(("--quick", tier, tuple(quick)))
    layers += [(f"--set {item}", tier, (*quick, *sets[: i + 1])) for i, item in enumerate(sets)]
    found, before = {}, {}
    for label, layer_tier, layer_sets in layers:
        steps = {p.name: p.steps for p in run_phases(algo, *resolve(algo, layer_sets, env, quality, base, layer_tier))}
        found.update({name: label for name, n in steps.items() if before.get(name) != n})
        before = steps
    return found


@dataclass(frozen=True)
class Item:
    """One line of the plan: `count` `unit` of work at `rate` per second (None: no rate known)."""

    kind: str  # build | phase | columns | evaluate
    name: str
    count: int
    unit: str
    source: str
    rate: float | None
    measured: bool
    copied: bool = False  # published by an earlier run: copied, not computed

    @property
    def seconds(self) -> float | None:
        return 0.0 if self.copied else self.count / self.rate if self.rate else None


def _item(kind, name, count, unit, source, key) -> Item:
    return Item(kind, name, count, unit, source, *rates.lookup(key))


def _fingerprint(rows: data.Dataset) -> str:
    """The sha256 the engine records for `rows` (mixed first when they carry no domains)."""
    return data.fingerprint(rows if rows.domain is not None else data.mix(rows))


def published(algo, config, train_cfg, rows: data.Dataset, seed: int) -> frozenset[str]:
    """The pre-training phases of a run on `rows` that the reuse store holds: the keys
    `bosa.engine.loop.train` chains, looked up as `reuse.fetch` does."""
    key, found = reuse.first_key(_fingerprint(rows), seed, train_cfg.chunk), set()
    for index, phase in enumerate(run_phases(algo, config, train_cfg)[:-1]):  # the last is "main"
        key = reuse.next_key(key, index, phase)
        if key is None or not reuse.published(key):
            break  # a phase after a computed one has other inputs
        found.add(phase.name)
    return frozenset(found)


def from_run(src: Path, algo, config, train_cfg, rows: data.Dataset, seed: int) -> frozenset[str]:
    """The pre-training phases `--phases-from src` supplies, as `bosa.engine.loop.train` finds
    them (a run that does not match is refused here, before any work)."""
    record = {"data": {"sha256": _fingerprint(rows)}}
    return frozenset(phases_from_run(Path(src), algo, config, train_cfg, seed, record, run_phases(algo, config, train_cfg)))


def make(algo, config, train_cfg, env, builds: Sequence[tuple[str, int]], rows: int, source: dict[str, str], out: Path | None = None, copied: frozenset[str] = frozenset(), copied_from: str = "published") -> list[Item]:
    """The work of a run: `builds` (dataset name, transitions), then each phase's remaining steps
    (those a checkpoint in `out` holds are done; the `copied` phases, published or from
    `--phases-from`, cost nothing), its one-time
    columns over `rows`, and the main phase's evaluations."""
    items = [_item("build", name, n, "transitions", "", rates.COLLECT) for name, n in builds]
    for phase in run_phases(algo, config, train_cfg):
        ckpt = out / "checkpoints" / f"{phase.name}.ckpt" if out else None
        meta = checkpoint.load_meta(ckpt) if ckpt and ckpt.exists() else {}
        done = min(meta.get("step", 0), phase.steps)
        if phase.name in copied:
            items.append(Item("phase", phase.name, phase.steps - done, "updates", f"copied ({copied_from})", None, False, copied=True))
        elif phase.steps > 0:  # an early-stopped phase's steps are its cap
            unit = "updates max" if phase.early_stop else "updates"
            items.append(_item("phase", phase.name, phase.steps - done, unit, source.get(phase.name, ""), rates.phase_key(algo.name, phase, config)))
        columns = _item("columns", phase.name, rows, "rows", "one pass", rates.finish_key(algo.name, phase, config))
        if phase.finish is not None and phase.name not in copied and not meta.get("finished") and columns.rate:  # most take seconds
            items.append(columns)
    every, steps = train_cfg.eval_every, train_cfg.steps
    left = next((i.count for i in items if i.kind == "phase" and i.name == "main"), 0)
    evals = 0 if env is None or left == 0 else 1 if every <= 0 else steps // every - (steps - left) // every + (steps % every > 0)
    if evals:
        episodes = f"{evals} × {train_cfg.eval_episodes} episodes"
        items.append(_item("evaluate", "main", evals * train_cfg.eval_episodes * EPISODE_STEPS, "env steps", episodes, rates.EVALUATE))
    return items


def _duration(seconds: float | None) -> str:
    if seconds is None:
        return "no rate yet"
    if seconds < 90:
        return f"~{seconds:.0f} s"
    return f"~{seconds / 60:.0f} min" if seconds < 5400 else f"~{seconds / 3600:.1f} h"


def text(title: str, items: list[Item]) -> str:
    """The plan as lines for stderr, at most 80 columns wide for usual names."""
    lines = [f"plan: {title}"]
    for i in items:
        lines.append(f"  {i.kind:<8} {i.name:<20} {i.count:>11,} {i.unit:<11} {i.source:<18} {_duration(i.seconds)}".rstrip())
    known = [i for i in items if i.seconds is not None]
    total = _duration(sum(i.seconds for i in known))
    known = [i for i in known if not i.copied]
    defaults = sum(not i.measured for i in known)
    if defaults == len(known):
        basis = "estimated from defaults measured on a 2-core CPU (docs/validation.md)"
    else:
        basis = "from this machine's measured rates" + (f", {defaults} of {len(known)} from defaults" if defaults else "")
    unknown = sorted({f"{i.kind} {i.name}" for i in items if i.seconds is None})
    lines.append(f"  wall time {total}, {basis}" + (f"; not counted: {', '.join(unknown)}" if unknown else ""))
    return "\n".join(lines)
