"""The mismatch oracle's pass: every row of a dataset restored and stepped in the target env.

    python benchmarks/oracle_bench.py [--dataset walker2d-joint-medium] [--rows 1000000] [--env walker2d]

Builds (or reads from the cache) the zoo dataset, then times `bosa.data.oracle.true_next` over
its first `--rows` rows on one thread, and prints rows/s and the time a 10⁶-row pass takes.
"""

from __future__ import annotations

import argparse
import json
import time

from bosa import envs
from bosa.data import oracle
from bosa.zoo import collect


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dataset", default="walker2d-joint-medium")
    p.add_argument("--rows", type=int, default=1_000_000)
    p.add_argument("--env", default=None, help="target env (default: the dataset's base env)")
    args = p.parse_args()
    data = collect.load_named(args.dataset)
    data = data.take(slice(0, min(args.rows, len(data))))
    env = args.env or envs.parse_variant(data.metadata["env"])[0]
    t0 = time.perf_counter()
    truth = oracle.true_next(data, env)
    seconds = time.perf_counter() - t0
    rate = len(data) / seconds
    print(json.dumps({
        "dataset": args.dataset, "env": env, "rows": len(data), "seconds": round(seconds, 2), "rows_per_s": round(rate),
        "seconds_per_1e6_rows": round(1e6 / rate, 1), "unrestorable": int((~truth.restorable).sum()),
    }))  # fmt: skip


if __name__ == "__main__":
    main()
