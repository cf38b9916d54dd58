"""BOSA's transition filter: the one-time pass that gives every D_mix row its
`transition_logp`, the min over the target-dynamics ensemble of log T̂(s'|s,a).

Its own module because it is the transition phase's `finish`, so `bosa.reuse` hashes this code
(not `bosa.py`) into the phase's key: changing BOSA's losses or defaults keeps the published
ensembles (hours on a CPU) valid, while changing this code retrains them.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp

from bosa import nets
from bosa.algos import common


def auto_filter_chunk() -> int:
    """Rows per step of the one-time filter on the default backend. On a CPU a step's decoder
    activations (rows × members × L × 750 floats) must stay in cache: 32 rows filter 1.4× the rows/s
    of 4096 on the 2-core development machine (benchmarks/filter_bench.py); an accelerator wants
    large steps."""
    return 32 if jax.default_backend() == "cpu" else 4096


def transition_logp(models: nets.Density, members: int, data: dict, key, samples: int, chunk: int):
    """min over the ensemble of log T̂(s'|s,a) for every row of `data`, `chunk` rows at a time."""
    n = data["observations"].shape[0]
    pad = -n % chunk
    cols = [jnp.pad(data[k], ((0, pad), (0, 0))) for k in ("observations", "actions", "next_observations")]
    obs, act, nxt = (c.reshape(-1, chunk, c.shape[-1]) for c in cols)

    def one_chunk(args):
        o, a, s2, k = args
        x = jnp.concatenate([o, a], -1)
        logp = jax.vmap(lambda m, mk: m.log_prob(x, s2, mk, samples))(models, jax.random.split(k, members))
        return logp.min(0)

    keys = jax.random.split(key, obs.shape[0])
    return jax.lax.map(one_chunk, (obs, act, nxt, keys)).reshape(-1)[:n]


@dataclass(frozen=True)
class TransitionFilter:
    """The transition phase's finish: adds the column `transition_logp` to every row."""

    members: int
    samples: int
    chunk: int

    def __call__(self, state: common.FitState, data, key):
        chunk = self.chunk or auto_filter_chunk()
        return state, {"transition_logp": transition_logp(state.model, self.members, data, key, self.samples, chunk)}
