"""Finetune: train a base offline algorithm on D_source, then continue training it on D_target.

The fine-tuning baseline of the BOSA paper (Liu, Zhang et al. 2023, "Beyond OOD State Actions:
Supported Cross-Domain Offline Reinforcement Learning", arXiv:2306.12755, Section 5: it "first
trains a policy on the source-domain data and then finetunes it over the target-domain data")
names no base algorithm.

Defaults (`Options`): base TD3+BC, `source_fraction` 0.5, `pretrain_rows` "source". TD3+BC is
the default base because BOSA is TD3-based, and TD3+BC's whole state (actor, twin critics,
targets, optimizer moments) carries over from one stage to the next, with no model fitted to one
domain's data that the second stage would have to keep or refit. `--set base=spot|bcq|cql|iql`
picks another.

The run, on the engine's phases (`--steps N` counts every RL update of both stages):

1. the base's own pre-training phases (e.g. SPOT's behavior CVAE), on `pretrain_rows`
   (default "source": the first stage sees no target row; the models are then kept, frozen,
   for the second stage; "all" fits them on D_mix);
2. phase "source": round(source_fraction·N) updates of the base on source rows only;
3. phase "main": the remaining updates on target rows only, starting from the final state
   of phase "source" (parameters, optimizer moments, step counters). Evaluations run here, so
   the step column of evals.csv counts target-stage updates.

Both stages normalize states with the statistics of all training rows (the engine's `Spec`),
so the network's inputs mean the same in both.

A wrapper, not a copy, built like DARA's: `--algo finetune --set base=spot` (or
`--algo finetune-spot`; the run records `finetune-spot`) resolves the base through the registry,
and the wrapper's `Config` is the base's with Finetune's `Options` and `base` added, so the
base's fields and per-task defaults (e.g. SPOT's λ) work as they do for the base alone. Every
phase calls the base's own `init`/`update`/`act`. The batch metric `source_rows` (fraction of
the batch from D_source) shows which rows each phase trained on.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import jax.numpy as jnp

from bosa.algos.api import Algorithm, Phase
from bosa.data.dataset import SOURCE
from bosa.errors import UserError

BASES = ("td3bc", "spot", "bcq", "cql", "iql")
DEFAULT_BASE = "td3bc"
ROWS = ("source", "all", "target")


@dataclass(frozen=True)
class Options:
    """Finetune's own settings (added to the base's `Config`)."""

    base: str = ""  # the wrapped algorithm, fixed by --algo's suffix (read-only)
    source_fraction: float = 0.5  # share of --steps on D_source
    pretrain_rows: str = "source"  # rows of the base's pre-training phases


def _check(config, base: str) -> None:
    if config.base != base:
        raise UserError(f"this Finetune wraps '{base}', not base={config.base}; use --algo finetune --set base={config.base}")
    if not 0 <= config.source_fraction < 1:
        raise UserError(f"--set source_fraction={config.source_fraction}: expected a value in [0, 1)")
    if config.pretrain_rows not in ROWS:
        raise UserError(f"--set pretrain_rows={config.pretrain_rows}: choose from {', '.join(ROWS)}")


def wrap(base: Algorithm) -> Algorithm:
    """Finetune around `base`: its pre-training, a source-only stage, then the target-only main phase."""
    if base.name not in BASES:
        raise UserError(f"finetune's base must be one of {', '.join(BASES)}, not '{base.name}'")
    Config = dataclasses.make_dataclass(
        "Config", [("base", str, dataclasses.field(default=base.name))], bases=(Options, base.Config), frozen=True,
        namespace={"__module__": __name__, "__post_init__": lambda self: _check(self, base.name)},
    )  # fmt: skip
    Config.__doc__ = f"Finetune's `Options` added to {base.name}'s Config."

    def update(state, batch, key):
        state, metrics = base.update(state, batch, key)
        return state, {**metrics, "source_rows": (batch["domain"] == SOURCE).mean(dtype=jnp.float32)}

    def schedule(config, main: Phase) -> tuple[Phase, ...]:
        source_steps = round(config.source_fraction * main.steps)
        pre = tuple(dataclasses.replace(p, rows=config.pretrain_rows) for p in base.pretrain(config))
        source = Phase("source", source_steps, base.init, update, main.batch_size, rows="source")
        target_init = lambda key, spec, _: spec.pretrained["source"]  # continue where the source stage ended
        target = dataclasses.replace(main, steps=main.steps - source_steps, init=target_init, update=update, rows="target", target_ratio=None)
        return (*pre, source, target)

    return base.replace(name=f"finetune-{base.name}", Config=Config, init=base.init, update=update, schedule=schedule)
