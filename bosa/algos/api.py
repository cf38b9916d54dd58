"""The contract between the training engine (`bosa.train`) and an algorithm.

An algorithm is a module (or an `Algorithm` record built from one) with:

* ``Config`` -- a frozen dataclass holding the paper's defaults; ``bosa train --set k=v``
  overrides any field.
* ``init(key, spec, config) -> state`` -- a pytree; ``config`` may live in it as a static field.
* ``update(state, batch, key) -> (state, metrics)`` -- pure and jittable; ``batch`` is a dict
  of the dataset columns (``observations``, ``actions``, ``rewards``, ``next_observations``,
  ``terminals`` as float32, ``domain`` 0 = target / 1 = source, plus precomputed columns);
  ``metrics`` is a dict of scalars (NaN = "not computed at this step", e.g. a delayed actor).
* ``act(state, obs) -> action`` -- deterministic, on raw observations.

and optionally:

* ``pretrain(config) -> tuple[Phase, ...]`` -- stages the engine runs first, with the same
  jitted scan loop, logging, checkpoints and resume (e.g. fitting a behavior CVAE). The
  final state of each is passed to later inits as ``spec.pretrained[phase.name]``. A phase's
  ``finish`` may add per-transition columns to the dataset (e.g. BOSA's filter mask): they
  are stored with the run and appear in every later batch.
* ``task_defaults(env, quality) -> dict`` -- per-task overrides of ``Config`` (e.g. SPOT's
  λ), applied before ``--set``.
* ``TRAIN_DEFAULTS`` -- a dict of engine settings (``TrainConfig`` fields) where the
  algorithm's paper differs from the engine's defaults (e.g. BCQ's batch of 100), applied
  before ``--set``.
* ``schedule(config, main) -> tuple[Phase, ...]`` -- every phase of a run, given the engine's
  main phase (its steps are ``--steps``); for algorithms that rearrange the main phase itself
  (e.g. Finetune: part of the steps on source rows, the rest, as "main", on target rows).
  Without it a run is ``(*pretrain(config), main)``.
* ``main_columns(config, rows, data, env, seed) -> dict`` -- per-transition columns computed on
  the host right before the main phase, from the rows with the pre-training phases' columns
  (``rows``), the `Dataset` and the target env (e.g. BOSA's filter controls, which read the
  simulator's true next states). Deterministic in its inputs: a resumed run computes them again.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from types import ModuleType
from typing import Any, Callable, Mapping

import numpy as np


@dataclass(frozen=True)
class Spec:
    """What `init` may know about the problem: dims, state statistics, sizes, pre-trained states."""

    obs_dim: int
    act_dim: int
    obs_mean: np.ndarray  # statistics of all training rows (D_mix when there is a source)
    obs_std: np.ndarray
    n_target: int
    n_source: int
    pretrained: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class EarlyStop:
    """End a phase once the logged `metric` (a held-out loss, one value per logged chunk) has not
    fallen `min_delta` below its best for `patience` steps, as MBPO stops its models (5 epochs
    without a 1% gain). The phase's `steps` stays its cap."""

    metric: str
    patience: int
    min_delta: float

    def stop_step(self, history: list[tuple[int, float]]) -> int | None:
        """The step at which `history` ((step, value) per logged chunk, in order) says to stop."""
        best, best_step = float("inf"), 0
        for step, value in history:
            if value < best - self.min_delta:  # NaN never improves
                best, best_step = value, step
            elif step - best_step >= self.patience:
                return step
        return None


@dataclass(frozen=True)
class Phase:
    """One training stage: `steps` calls of `update` on batches drawn from `rows`.

    `members` draws an independent batch per ensemble member (batch arrays get shape
    [members, batch_size, ...]). `target_ratio` fixes the fraction of each batch drawn from
    target rows (None: uniform over `rows`). `finish(state, data, key) -> (state, columns)`
    runs once when the phase ends; `columns` maps names to arrays with one row per transition.
    `identity` names what the phase computes beyond its data, seed and the fields above (e.g. a
    model's settings): equal identities give equal results, so a finished phase may be reused
    by another run (`bosa.engine.reuse`). None: never reused. `early_stop` may end it before `steps`.
    """

    name: str
    steps: int
    init: Callable[..., Any]
    update: Callable[..., tuple[Any, dict]]
    batch_size: int = 256
    rows: str = "all"  # "all" | "target" | "source"
    members: int | None = None
    target_ratio: float | None = None
    finish: Callable[..., tuple[Any, dict]] | None = None
    identity: str | None = None
    early_stop: EarlyStop | None = None


def no_pretrain(config) -> tuple[Phase, ...]:
    return ()


def no_task_defaults(env: str, quality: str | None) -> dict:
    return {}


@dataclass(frozen=True)
class Algorithm:
    """An algorithm's functions gathered in one record (so wrappers can replace a piece)."""

    name: str
    Config: type
    init: Callable[..., Any]
    update: Callable[..., tuple[Any, dict]]
    act: Callable[..., Any]
    pretrain: Callable[..., tuple[Phase, ...]] = no_pretrain
    task_defaults: Callable[[str, str | None], dict] = no_task_defaults
    schedule: Callable[[Any, Phase], tuple[Phase, ...]] | None = None
    main_columns: Callable[..., dict] | None = None
    train_defaults: Mapping[str, Any] = field(default_factory=dict)

    @classmethod
    def from_module(cls, name: str, module: ModuleType) -> Algorithm:
        optional = {k: getattr(module, k) for k in ("pretrain", "task_defaults", "schedule", "main_columns") if hasattr(module, k)}
        optional["train_defaults"] = dict(getattr(module, "TRAIN_DEFAULTS", {}))
        return cls(name, module.Config, module.init, module.update, module.act, **optional)

    def phases(self, config, main: Phase) -> tuple[Phase, ...]:
        """Every phase of a run, the last one named "main" (evaluated, saved as main.ckpt)."""
        return self.schedule(config, main) if self.schedule is not None else (*self.pretrain(config), main)

    def replace(self, **changes) -> Algorithm:
        return dataclasses.replace(self, **changes)
