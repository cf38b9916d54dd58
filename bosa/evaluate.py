"""Vectorized evaluation in a (shifted) env and the D4RL normalized score."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from bosa import envs

# D4RL reference returns (random, expert), as in d4rl/infos.py. The A1 is not in D4RL: its
# random return is measured (uniform actions, `evaluate` with 10 episodes, seed 0); its expert
# return is pending until its zoo is trained, and its normalized score is NaN until then.
REF_RETURNS = {
    "hopper": (-20.272305, 3234.3),
    "halfcheetah": (-280.178953, 12135.0),
    "walker2d": (1.629008, 4592.3),
    "ant": (-325.6, 3879.7),
    "a1": (762.342503, None),  # expert: pending (the A1 zoo)
}
EVAL_SEED_OFFSET = 10_000  # evaluation seeds are disjoint from training seeds


def normalized_score(variant: str, returns) -> np.ndarray:
    """100 * (R - R_random) / (R_expert - R_random) with D4RL's references for the base env;
    NaN where a reference is pending."""
    base, _ = envs.parse_variant(variant)
    lo, hi = REF_RETURNS[base]
    returns = np.asarray(returns, dtype=np.float64)
    if hi is None:
        return np.full_like(returns, np.nan)
    return 100.0 * (returns - lo) / (hi - lo)


@dataclass
class EvalResult:
    returns: np.ndarray
    lengths: np.ndarray
    normalized: np.ndarray

    def summary(self) -> dict:
        return {
            "return_mean": float(self.returns.mean()),
            "return_std": float(self.returns.std()),
            "normalized_mean": float(self.normalized.mean()),
            "normalized_std": float(self.normalized.std()),
            "length_mean": float(self.lengths.mean()),
        }


def evaluate(
    policy: Callable[[np.ndarray], np.ndarray],
    variant: str,
    episodes: int = 10,
    seed: int = 0,
) -> EvalResult:
    """Run `episodes` episodes at once, one batched `policy(obs[B, d]) -> act[B, a]` call per step.

    Env i is reset with seed ``EVAL_SEED_OFFSET + seed * episodes + i``, so results are
    reproducible and never share seeds with training. Finished envs keep receiving (ignored)
    actions for their last observation so the batch shape, and so the jitted policy, stays fixed.
    """
    vec = [envs.make(variant) for _ in range(episodes)]
    obs = np.stack(
        [e.reset(seed=EVAL_SEED_OFFSET + seed * episodes + i)[0] for i, e in enumerate(vec)]
    ).astype(np.float32)
    returns = np.zeros(episodes)
    lengths = np.zeros(episodes, dtype=np.int64)
    active = np.ones(episodes, dtype=bool)
    while active.any():
        actions = np.asarray(policy(obs))
        for i in np.flatnonzero(active):
            o, r, terminated, truncated, _ = vec[i].step(actions[i])
            obs[i] = o
            returns[i] += r
            lengths[i] += 1
            active[i] = not (terminated or truncated)
    for e in vec:
        e.close()
    return EvalResult(returns, lengths, normalized_score(variant, returns))
