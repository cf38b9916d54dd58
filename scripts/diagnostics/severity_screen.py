"""The one-step mismatch of shifted dynamics under a fixed behavior: how severities are chosen.

    python scripts/diagnostics/severity_screen.py hopper gravity=0.5 friction=2 joint:all=0.3 ...

For each shift, 20k rows collected by ENV's shipped medium policy in ENV-SHIFT, stepped again in ENV
by the oracle (`bosa.data.oracle`); prints one JSON line per shift: the mean, median and 99th
percentile of Σ((s' − s'*)/std)² over the restorable rows (std: 20k rows of ENV itself), the
share past BOSA's filter tolerance, the share not restorable, and the episodes' mean return.
"""

import json
import sys

import numpy as np

from bosa.algos.bosa import Config
from bosa.data import Dataset, oracle
from bosa.zoo import collect

ROWS = 20_000


def main():
    env, shifts = sys.argv[1], sys.argv[2:]
    params = collect.load_policy(env, "medium.npz")
    std = Dataset(**collect.collect(env, params, ROWS, 0)["arrays"]).normalization()[1]
    for shift in shifts:
        part = collect.collect(f"{env}-{shift}", params, ROWS, 0)
        ds = Dataset(**part["arrays"])
        truth = oracle.true_next(ds, env)
        x = oracle.squared_mismatch(ds, truth, std)[truth.restorable]
        tolerance = oracle.filter_tolerance(ds.obs_dim, Config.kl_weight, Config.filter_threshold)
        print(json.dumps({
            "source": f"{env}-{shift}", "mean": float(x.mean()), "median": float(np.median(x)), "p99": float(np.quantile(x, 0.99)),
            "above_tolerance": float((x > tolerance).mean()), "unrestorable": float((~truth.restorable).mean()),
            "return": float(np.mean(part["episode_returns"])),
        }), flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
