"""Where a TD3-based run's critic is off: Q(s,a), the TD target and Q(s,π(s)) on every D_mix row
of the run's latest checkpoint, grouped by domain, by BOSA's filter (when the run has one) and by
terminal rows. Rebuilds D_mix from the run's config.json exactly as `bosa train` did.
  python scripts/diagnostics/td_errors.py RUN_DIR [--rows N] [--threshold LOG]"""

import argparse
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from bosa import engine, zoo
from bosa.algos import common

p = argparse.ArgumentParser()
p.add_argument("run", type=Path)
p.add_argument("--rows", type=int, default=200_000, help="random D_mix rows to evaluate (0: all)")
p.add_argument("--threshold", type=float, default=math.log(0.2), help="ε'_th for the filter groups")
a = p.parse_args()

_, state, record = engine.load_run(a.run)
d = record["data"]
data = zoo.load_mix(d["target"], d["target_fraction"], d["sources"], record["seed"])
td3 = getattr(state, "td3", state)

rows = np.arange(len(data)) if a.rows == 0 else np.sort(np.random.default_rng(0).choice(len(data), a.rows, replace=False))
batch = {k: jnp.asarray(getattr(data, k)[rows]) for k in ("observations", "actions", "rewards", "next_observations", "terminals")}
batch["rewards"], batch["terminals"] = batch["rewards"].astype(jnp.float32), batch["terminals"].astype(jnp.float32)


@jax.jit
def values(batch, key):
    q = td3.q1(td3.critic.params, batch["observations"], batch["actions"])
    q_pi = td3.q1(td3.critic.params, batch["observations"], td3.pi(td3.actor.params, batch["observations"]))
    return q, common.td_target(td3, batch, key), q_pi


out = [values(jax.tree.map(lambda x: x[i : i + 4096], batch), jax.random.PRNGKey(i)) for i in range(0, len(rows), 4096)]
q, tgt, q_pi = (np.concatenate([np.asarray(o[j]) for o in out]) for j in range(3))
domain, terminal = data.domain[rows], data.terminals[rows].astype(bool)
groups = {"target": domain == 0, "source": domain == 1, "terminal rows": terminal}
col = a.run / "columns-transition.npz"
if col.exists():
    cut = np.load(col)["transition_logp"][rows] < a.threshold
    groups |= {"source, filter passes": (domain == 1) & ~cut, "source, filter cuts": (domain == 1) & cut,
               "source terminal, cut": (domain == 1) & cut & terminal}  # fmt: skip
print(f"{a.run} at step {record['step']}: {len(rows)} rows")
print(f"{'group':26s} {'rows':>7s} {'Q(s,a)':>8s} {'target':>8s} {'Q-target':>9s} {'|Q-tgt|':>8s} {'Q(s,pi)':>8s}")
for name, m in groups.items():
    if m.any():
        e = q[m] - tgt[m]
        print(f"{name:26s} {m.sum():7d} {q[m].mean():8.1f} {tgt[m].mean():8.1f} {e.mean():9.1f} {abs(e).mean():8.1f} {q_pi[m].mean():8.1f}")
