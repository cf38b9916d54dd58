"""This machine's measured rates, from which a run's plan estimates its wall time (`bosa.engine.plan`).

`$BOSA_DATA/rates.json` (or `$BOSA_RATES`) maps a key to the last rate measured here: updates/s of a phase
(`phase_key`: algorithm, phase, network width, ensemble members), rows/s of a phase's one-time
columns (`finish_key`), transitions/s of dataset collection (`COLLECT`) and env steps/s of
evaluation (`EVALUATE`). Every finished phase, build and evaluation records its rate; a key this
machine has not measured yet falls back to `DEFAULTS`.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from bosa import atomic
from bosa.paths import data_root

COLLECT = "collect"  # dataset transitions/s (`bosa.zoo.collect.make`)
EVALUATE = "evaluate"  # env steps/s of an evaluation, policy calls included

# Measured on the 2-core development machine (an AMD EPYC, both cores unless noted):
# `bosa bench` (docs/validation.md, "Throughput"), or for algorithms bench does not time, 200k
# updates over a validation sweep's wall minutes, its 20 evaluations included (docs/validation.md,
# "Baselines on hopper-medium").
DEFAULTS = {
    "bc/main/hidden=256x256": 546.0,  # 6.1 min per 200k updates
    "td3bc/main/hidden=256x256": 244.8,
    "spot/main/hidden=256x256": 94.3,
    "bosa/main/hidden=256x256": 117.8,
    "bcq/main/hidden=400x300": 19.4,
    "cql/main/hidden=256x256x256": 6.1,
    "iql/main/hidden=256x256": 126.0,  # 26.4 min per 200k updates
    "mopo/main/hidden=256x256": 42.1,
    "mabe/main/hidden=256x256": 38.7,
    "dara-bcq/main/hidden=400x300": 15.3,
    "finetune-td3bc/source/hidden=256x256": 174.0,  # 19.2 min per 200k updates of both stages
    "finetune-td3bc/main/hidden=256x256": 174.0,
    "spot/behavior/hidden=750": 72.6,  # bench's cvae-behavior
    "bosa/behavior/hidden=750": 72.6,
    "bosa/transition/hidden=750/members=5": 11.7,  # bench's cvae-transition-x5
    "bosa/transition/hidden=750/members=5/finish": 1395.0,  # the filter: 1M rows in 717 s (benchmarks/filter_bench.py)
    # --quick's 256-wide CVAEs: the 750-wide rate times the speed-up of 256 over 750 measured back
    # to back on one shared core of that machine (7.5x, 6.7x, 6.3x)
    "spot/behavior/hidden=256": 540.0,
    "bosa/behavior/hidden=256": 540.0,
    "bosa/transition/hidden=256/members=5": 78.0,
    "bosa/transition/hidden=256/members=5/finish": 8800.0,
    # pre-training phases: `bosa bench --phases --seconds 4` on one core, the other training
    "mopo/dynamics/hidden=200x200x200x200/members=7": 44.2,
    "mabe/dynamics/hidden=200x200x200x200/members=7": 42.9,
    "dara-mopo/dynamics/hidden=200x200x200x200/members=7": 44.2,  # MOPO's ensemble
    "mabe/prior/hidden=256x256": 268.7,
    "dara-bcq/dara/hidden=256x256": 257.3,
    "dara-cql/dara/hidden=256x256": 257.3,  # the same classifiers on any base
    "dara-mopo/dara/hidden=256x256": 257.3,
    "iql/reward_scale/hidden=256x256": 15795.7,
    COLLECT: 4200.0,  # the 1M-row hopper-medium builds in about 240 s
    EVALUATE: 1400.0,  # 10 halfcheetah episodes of 1000 steps in 7.1 s on one core, the other busy
}

COLD_MIN_S = 10.0  # below this, a timing that includes compilation says little of the steady rate

# The Config field that sets a phase's network width; any other phase: `hidden`.
WIDTH_FIELD = {"behavior": "vae_hidden", "transition": "vae_hidden", "dynamics": "model_hidden", "prior": "prior_hidden", "dara": "classifier_hidden"}


def path() -> Path:
    return Path(os.environ.get("BOSA_RATES", data_root() / "rates.json")).expanduser()


def phase_key(algo: str, phase, config) -> str:
    """What a phase's rate depends on beyond the machine: algorithm, phase, width, members."""
    width = getattr(config, WIDTH_FIELD.get(phase.name, "hidden"), None)
    width = "x".join(map(str, width)) if isinstance(width, (tuple, list)) else width
    return f"{algo}/{phase.name}/hidden={width}" + (f"/members={phase.members}" if phase.members else "")


def finish_key(algo: str, phase, config) -> str:
    return phase_key(algo, phase, config) + "/finish"


def measured() -> dict:
    try:
        return json.loads(path().read_text())
    except (OSError, ValueError):
        return {}


def lookup(key: str) -> tuple[float | None, bool]:
    """(rate, measured on this machine); (None, False) where neither a measurement nor a default exists."""
    mine = measured()
    if key in mine:
        return float(mine[key]), True
    return DEFAULTS.get(key), False


def record(key: str, count: float, seconds: float, cold: bool = False) -> None:
    """Keep `count / seconds` as this machine's rate of `key` (the last one wins). A `cold` timing
    includes compilation and start-up: kept only when it took `COLD_MIN_S` or more."""
    if not (count > 0 and seconds > 0) or (cold and seconds < COLD_MIN_S):
        return
    try:
        atomic.write_json(path(), {**measured(), key: round(count / seconds, 3)})
    except OSError:
        pass  # a read-only data folder costs the next plan its estimate, never the run
