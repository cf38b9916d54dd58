"""Budget tiers: one name for every phase's budget, so a run's cost is chosen with one flag.

`paper` is the appendix: 10⁶ main updates, CVAEs and models 10⁵ steps (750 wide), 5 ensemble
members, 10 filter samples; the algorithms' own defaults are this tier. `cpu` fits one cell of
the paper's Table 1 (BOSA, SPOT on the mix and SPOT on the 10% target, at one task and seed,
datasets included) into one 2-core machine's life, with one run per core (docs/validation.md
measures each phase), by cutting steps and filter samples, not widths or ensemble sizes, and by
stopping the transition ensemble on held-out target rows. A ledger cell's `config.json` records the
values it ran with, so a cell of an earlier `cpu` is stale (`bosa.results.ledger.current`).
A tier sits between the task's defaults and `--set`: `--set` still overrides any key.
"""

from __future__ import annotations

TIERS: dict[str, dict[str, object]] = {
    "paper": {},
    "cpu": {
        "steps": 100_000,  # main-phase updates
        "eval_every": 5_000,
        "vae_steps": 30_000,  # behavior CVAE (SPOT, BOSA)
        "transition_steps": 30_000,  # BOSA's transition ensemble, 5 members: the cap
        "transition_holdout": 0.05,  # ... 5% of D_target held out (5,000 rows of a 10% target, MBPO's cap)
        "transition_patience": 3_000,  # ... ends once their log-likelihood gains < 0.01 nats in 3,000 steps
        "filter_samples": 4,  # importance samples per row in BOSA's filter
        "model_steps": 30_000,  # MOPO/MABE dynamics ensemble
        "prior_steps": 30_000,  # MABE's behavioral prior
        "classifier_steps": 30_000,  # DARA's domain classifiers
        "bc_steps": 4_000,  # CQL's behavior-cloning warm-up, 4% of the main phase as in the paper tier
        "lr_decay_steps": 100_000,  # IQL's cosine horizon follows the main phase
    },
}


def tier_overrides(tier: str, keys) -> dict[str, object]:
    """The tier's values for the keys an algorithm (with the engine's `TrainConfig`) has."""
    from bosa.errors import UserError

    if tier not in TIERS:
        raise UserError(f"unknown tier '{tier}'; choose from {', '.join(TIERS)}")
    return {k: v for k, v in TIERS[tier].items() if k in keys}
