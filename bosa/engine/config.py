"""Run settings: the engine's `TrainConfig` and `--set key=value` resolution over an algorithm's `Config`.

Precedence: the algorithm's paper defaults and its engine settings (`train_defaults`), then its
per-task defaults (or the stored configs of a run being resumed), then the budget tier's
(`bosa.engine.tiers`), then `--set`.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass
from typing import Sequence

from bosa import envs
from bosa.algos import api
from bosa.engine.tiers import tier_overrides
from bosa.errors import UserError


@dataclass(frozen=True)
class TrainConfig:
    """Engine settings; `--set` reaches these as well as the algorithm's `Config`."""

    steps: int = 1_000_000  # main-phase updates (the paper's 10⁶ iterations)
    batch_size: int = 256  # rows per RL update (pre-training phases set their own)
    target_ratio: float | None = None  # fraction of each batch from D_target; None: uniform over D_mix
    chunk: int = 1000  # updates per host call (one lax.scan)
    eval_every: int = 10_000  # 0: evaluate only at the end
    eval_episodes: int = 10  # episodes per evaluation
    checkpoint_every: int = 10_000  # 0: checkpoint only at each phase's end
    tier: str = "paper"  # the budget tier the run's phase steps come from (bosa.engine.tiers); set by --tier


# The obvious ranges of settings, by field name (or by ending, those starting with "_"): every
# algorithm's Config names its counts, sizes, rates and fractions alike. The first match rules. A
# pre-training stage's steps may be 0 (the stage is skipped); a learning rate may be 0 (lam_lr=0
# fixes BOSA's λ).
RANGES = (
    (("lr_decay_steps",), "at least 1", lambda v: v >= 1),
    (("_steps", "_patience", "eval_every", "checkpoint_every", "filter_chunk", "lr", "_lr"), "at least 0", lambda v: v >= 0),
    (
        ("steps", "chunk", "_chunk", "eval_episodes", "batch_size", "_batch_size", "rollout_batch", "hidden", "_hidden",
         "_samples", "ensemble", "elites", "n_actions", "horizon", "policy_delay", "retain_updates"),
        "at least 1", lambda v: v >= 1,
    ),  # fmt: skip
    (("discount", "tau", "expectile", "lmbda", "_ratio", "_fraction"), "in [0, 1]", lambda v: 0 <= v <= 1),
    (("dropout", "_dropout", "_holdout"), "in [0, 1)", lambda v: 0 <= v < 1),
    (
        ("lam", "lam_init", "policy_slack", "policy_noise", "noise_clip", "alpha", "phi", "penalty", "eta", "temperature",
         "awr_beta", "delta_clip", "classifier_noise", "_weight"),
        "at least 0", lambda v: v >= 0,
    ),  # fmt: skip
)
BATCHES, MAX_BATCH = ("batch_size", "_batch_size", "rollout_batch"), 10**7  # rows per update: beyond any memory
ROWS = ("all", "target", "source")
SEEDS = 2**32  # jax.random.PRNGKey keeps a seed's low 32 bits: a larger seed would repeat a smaller one's run


def choices() -> dict[str, tuple[str, ...]]:
    """The allowed values of every text setting, by field name."""
    from bosa.algos import NAMES, bosa, dynamics

    return {
        "density": ("elbo", "iwae"), "policy_term": bosa.POLICY_TERMS, "policy_constraint": bosa.CONSTRAINTS,
        "value_bound": bosa.VALUE_BOUNDS, "termination": tuple(dynamics.TERMINATIONS), "model_rows": ROWS,
        "prior_rows": ROWS, "pretrain_rows": ROWS, "base": NAMES,
    }  # fmt: skip


def validate(config) -> None:
    """Reject a setting outside its obvious range (`RANGES`; any float: NaN; a text setting: its
    `choices`; a list of widths: empty), naming it: here, before a run folder exists or any phase
    trains, rather than when a chunk divides by it or an init reads it."""
    allowed = choices()
    for field in dataclasses.fields(config):
        value = getattr(config, field.name)
        if isinstance(value, str) and field.name in allowed and value not in allowed[field.name]:
            raise UserError(f"{field.name} must be one of {', '.join(allowed[field.name])}, got {value!r}")
        if isinstance(value, tuple) and not value:
            raise UserError(f"{field.name} must list at least one value, got none")
        for v in value if isinstance(value, tuple) else (value,):
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                continue
            rule = next((r for r in RANGES if _named(field.name, r[0])), None)
            if rule is not None and not rule[2](v):
                raise UserError(f"{field.name} must be {rule[1]}, got {v}")
            if _named(field.name, BATCHES) and v > MAX_BATCH:
                raise UserError(f"{field.name} must be at most {MAX_BATCH:,}, got {v:,}")
            if math.isnan(v):
                raise UserError(f"{field.name} must be a number, got {v}")


def _named(name: str, names) -> bool:
    """Whether field `name` is one of `names` (or ends in one of those starting with "_")."""
    return any(name == n or n[0] == "_" and name.endswith(n) for n in names)


def check_seed(seed: int) -> None:
    if not 0 <= seed < SEEDS:
        raise UserError(f"--seed must be in [0, 2^32), got {seed}")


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


def resolve(algo: api.Algorithm, sets: Sequence[str] = (), env: str | None = None, quality: str | None = None, base: dict | None = None, tier: str = "paper"):
    """(algorithm config, train config): paper defaults (the algorithm's and its engine
    settings), then the task's defaults (or `base`, the resolved configs of an existing run),
    then the budget `tier`'s (`bosa.engine.tiers`), then `--set key=value` overrides."""
    algo_fields, train_fields = _fields(algo.Config), _fields(TrainConfig)
    overrides: dict[str, dict] = {"algo": {}, "train": dict(algo.train_defaults)}
    if base is not None:
        overrides = {"algo": dict(base["config"]), "train": dict(base["train"])}
    else:
        if env is not None:
            overrides["algo"].update(algo.task_defaults(envs.parse_variant(env)[0], quality))
        budget = tier_overrides(tier, {*algo_fields, *train_fields})
        overrides["algo"].update({k: v for k, v in budget.items() if k in algo_fields})
        overrides["train"].update({k: v for k, v in budget.items() if k in train_fields}, tier=tier)
    for item in sets:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep:
            raise UserError(f"--set expects key=value, got '{item}'")
        if key == "tier":
            raise UserError("the tier is chosen with --tier, not --set")
        if key in algo_fields:
            overrides["algo"][key] = _parse_value(text.strip(), algo_fields[key], key)
        elif key in train_fields:
            overrides["train"][key] = _parse_value(text.strip(), train_fields[key], key)
        else:
            known = ", ".join(sorted({*algo_fields, *train_fields}))
            raise UserError(f"unknown --set key '{key}' for {algo.name}; known keys: {known}")
    configs = from_dict(algo.Config, overrides["algo"]), from_dict(TrainConfig, overrides["train"])
    for config in configs:
        validate(config)
    return configs


def from_dict(cls, values: dict):
    hints = _fields(cls)
    fix = lambda k, v: tuple(v) if typing.get_origin(hints[k]) is tuple else v
    return cls(**{k: fix(k, v) for k, v in values.items()})
