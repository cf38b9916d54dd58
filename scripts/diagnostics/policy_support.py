"""Where a SPOT or BOSA policy leaves the behavior's support: the behavior CVAE's ELBO of the
policy's action (the per-state term that BOSA's constraint and SPOT's penalty average over a batch)
on random D_mix rows and on the trajectories' first rows, next to the data's own actions, and
Q(s, pi(s)) and Q(s, a_data) there (whether a critic is inflated at the policy's actions only, or at
the data's too). The start states are a fraction of a percent of the rows, so a batch mean can hold
while the policy is far outside the support exactly where every episode begins.
`--train-mode` measures the actor with dropout on, as the actor loss and the TD target see it.
  python scripts/diagnostics/policy_support.py RUN_DIR... [--rows N] [--train-mode]"""

import argparse
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from bosa import engine, zoo

p = argparse.ArgumentParser()
p.add_argument("runs", type=Path, nargs="+")
p.add_argument("--rows", type=int, default=4096, help="random rows (and at most this many first rows)")
p.add_argument("--samples", type=int, default=16, help="latent samples averaged per ELBO (1: the one-sample estimate the training constraint takes)")
p.add_argument("--threshold", type=float, default=float(np.log(0.1)), help="the share of rows whose ELBO is under this is printed (default the paper's ε_th, log 0.1)")
p.add_argument("--train-mode", action="store_true", help="the actor with dropout on (one draw per row), as training sees it")
a = p.parse_args()
for run in a.runs:
    _, state, record = engine.load_run(run)
    td3, behavior = getattr(state, "td3", state), state.behavior
    d = record["data"]
    data = zoo.load_mix(d["target"], d["target_fraction"], d["sources"], record["seed"])
    starts = np.array([start for start, _ in data.episode_bounds()])
    rng = np.random.default_rng(0)
    keys = jax.random.split(jax.random.PRNGKey(0), a.samples)
    elbo = jax.jit(lambda o, act: jax.vmap(lambda k: behavior.elbo(o, act, k))(keys).mean(0))
    print(f"{run} (step {record['step']}{', actor in training mode' if a.train_mode else ''})")
    for name, rows in (("random rows", rng.choice(len(data), a.rows, replace=False)), ("first rows", rng.permutation(starts)[: a.rows])):
        obs = jnp.asarray(data.observations[rows])
        pi = td3.pi(td3.actor.params, obs, jax.random.PRNGKey(1) if a.train_mode else None)
        actions = jnp.asarray(data.actions[rows])
        lb, lb_data = np.asarray(elbo(obs, pi)), np.asarray(elbo(obs, actions))
        q, q_data = (float(td3.q1(td3.critic.params, obs, act).mean()) for act in (pi, actions))
        quantiles = "/".join(f"{np.percentile(lb, pct):.2f}" for pct in (1, 10, 50, 90))
        under = lambda elbos: f"{(elbos < a.threshold).mean():.2%} under {a.threshold:.2f}, shortfall {np.minimum(elbos - a.threshold, 0).mean():.4f}"
        print(f"  {name:11} ({len(rows)}): policy ELBO mean {lb.mean():6.2f} (1/10/50/90%: {quantiles}, {under(lb)}), "
              f"the data's actions {lb_data.mean():6.2f} ({under(lb_data)}), Q(s, pi(s)) {q:.0f}, Q(s, a) {q_data:.0f}")
