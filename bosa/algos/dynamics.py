"""Probabilistic dynamics-model ensembles (MBPO/MOPO) and the envs' termination functions.

Each member is a Gaussian MLP p(r, Δs | s, a) = N(μ, diag σ²) (Janner et al. 2019, MBPO; Yu et
al. 2020, MOPO): 4 hidden layers of 200 swish units, inputs [s, a] normalized, outputs [r, s' - s]
in raw units, log-variance softly bounded between learned limits,

    log σ² = max - softplus(max - h),   log σ² = min + softplus(log σ² - min),

trained on the Gaussian negative log-likelihood plus 0.01·(Σ max - Σ min) and MBPO's per-layer
weight decay (2.5e-5, 5e-5, 7.5e-5, 7.5e-5, 1e-4), Adam 1e-3, batch 256. The 7 members are one
vmapped module (parameters stacked on axis 0), each trained on its own batch; when the phase ends,
the 5 with the lowest mean squared error on held-out transitions are the *elites* used for
rollouts (MBPO holds out 20% of the data, at most 5000 rows).

Departures, all small: a fixed number of steps instead of MBPO's early stopping; held-out rows
are a fixed pseudo-random subset chosen by hashing each transition (the engine's batches carry
no row index); the log-variance limits belong to each member (MBPO shares one pair across the
ensemble); no spectral normalization (MOPO's `sn=True`).
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

from bosa import nets
from bosa.algos import common
from bosa.algos.api import Phase, Spec

# --- termination functions (MBPO's `static` functions, on next observations) -------------------


def _hopper(obs, act, nxt):
    height, angle = nxt[..., 0], nxt[..., 1]
    healthy = jnp.isfinite(nxt).all(-1) & (jnp.abs(nxt[..., 1:]) < 100).all(-1) & (height > 0.7) & (jnp.abs(angle) < 0.2)
    return ~healthy


def _walker2d(obs, act, nxt):
    height, angle = nxt[..., 0], nxt[..., 1]
    return ~((height > 0.8) & (height < 2.0) & (angle > -1.0) & (angle < 1.0))


def _ant(obs, act, nxt):
    z = nxt[..., 0]  # torso height: Gymnasium's Ant observation starts with it, as MBPO's truncated one
    return ~(jnp.isfinite(nxt).all(-1) & (z >= 0.2) & (z <= 1.0))


def _never(obs, act, nxt):
    return jnp.zeros(nxt.shape[:-1], bool)


# (obs, act, next_obs) -> done. MBPO's hopper function writes `np.abs(next_obs[:, 1:] < 100)`, an
# operator-precedence slip; here the intended |s'| < 100.
TERMINATIONS: dict[str, Callable] = {
    "hopper": _hopper,
    "walker2d": _walker2d,
    "halfcheetah": _never,
    "ant": _ant,
    "none": _never,
}


# --- the ensemble ------------------------------------------------------------------------------

MBPO_DECAY = (2.5e-5, 5e-5, 7.5e-5, 7.5e-5)  # hidden layers; the output layer gets 1e-4
OUTPUT_DECAY = 1e-4


class GaussianMLP(nn.Module):
    """[s, a] (normalized) -> mean and bounded log-variance of [r, Δs]."""

    out_dim: int
    hidden: Sequence[int] = (200, 200, 200, 200)

    @nn.compact
    def __call__(self, x):
        for width in self.hidden:
            x = nn.swish(nn.Dense(width)(x))
        mean, logvar = jnp.split(nn.Dense(2 * self.out_dim)(x), 2, -1)
        max_logvar = self.param("max_logvar", nn.initializers.constant(0.5), (self.out_dim,))
        min_logvar = self.param("min_logvar", nn.initializers.constant(-10.0), (self.out_dim,))
        logvar = max_logvar - nn.softplus(max_logvar - logvar)
        logvar = min_logvar + nn.softplus(logvar - min_logvar)
        return mean, logvar


@struct.dataclass
class Ensemble:
    """Members' parameters (leading axis), the input normalization and the elite indices."""

    params: Any
    in_norm: nets.Normalizer
    elites: jax.Array  # int32 [n_elites]
    net: GaussianMLP = struct.field(pytree_node=False)

    def inputs(self, obs, act):
        return self.in_norm(jnp.concatenate([obs, act], -1))

    def predict(self, obs, act, elites_only: bool = True):
        """Mean and log-variance of [r, Δs] from every elite (or member) on the same rows: [E, B, 1 + obs_dim]."""
        params = jax.tree.map(lambda p: p[self.elites], self.params) if elites_only else self.params
        return nets.apply_ensemble(self.net, params, self.inputs(obs, act))

    def uncertainty(self, obs, act):
        """MOPO's u(s, a) = max over every member of ‖σ_i(s, a)‖ (over the r and Δs outputs; MOPO's
        FakeEnv takes it over all networks, not only the elites)."""
        _, logvar = self.predict(obs, act, elites_only=False)
        return jnp.linalg.norm(jnp.exp(0.5 * logvar), axis=-1).max(0)

    def step(self, obs, act, key, termination: Callable):
        """One model step from each row, as MOPO's FakeEnv: a sample from a random elite.

        Returns (next_obs, reward, done, u) with u = max_i ‖σ_i‖ over every member.
        """
        mean, logvar = self.predict(obs, act, elites_only=False)
        std = jnp.exp(0.5 * logvar)
        k_member, k_noise = jax.random.split(key)
        rows = jnp.arange(obs.shape[0])
        pick = self.elites[jax.random.randint(k_member, rows.shape, 0, self.elites.shape[0])]
        sample = mean[pick, rows] + std[pick, rows] * jax.random.normal(k_noise, mean.shape[1:])
        nxt = obs + sample[:, 1:]
        return nxt, sample[:, 0], termination(obs, act, nxt), jnp.linalg.norm(std, axis=-1).max(0)


def make(key, spec: Spec, members: int = 7, elites: int = 5, hidden: Sequence[int] = (200,) * 4) -> Ensemble:
    net = GaussianMLP(1 + spec.obs_dim, tuple(hidden))
    x = jnp.zeros((1, spec.obs_dim + spec.act_dim))
    params = jax.jit(lambda k: nets.init_ensemble(net, k, members, x))(key)
    in_norm = nets.Normalizer.concat(nets.Normalizer.of(spec.obs_mean, spec.obs_std), nets.Normalizer.identity(spec.act_dim))
    return Ensemble(params, in_norm, jnp.arange(elites, dtype=jnp.int32), net)


# --- fitting it as an engine phase -------------------------------------------------------------


@struct.dataclass
class FitState:
    model: Ensemble
    opt_state: Any
    holdout: jax.Array  # fraction of rows held out for picking elites
    step: jax.Array


def held_out(obs, act, fraction):
    """A fixed pseudo-random `fraction` of transitions, picked by hashing each row's (s, a)."""
    return common.held_out(jnp.concatenate([obs, act], -1), fraction)


def _targets(batch):
    return jnp.concatenate([batch["rewards"][..., None], batch["next_observations"] - batch["observations"]], -1)


def _weight_decay(params) -> jax.Array:
    layers = params["params"]
    n = sum(1 for k in layers if k.startswith("Dense_"))
    decay = [*(MBPO_DECAY[min(i, len(MBPO_DECAY) - 1)] for i in range(n - 1)), OUTPUT_DECAY]
    return sum(d * 0.5 * (layers[f"Dense_{i}"]["kernel"] ** 2).sum() for i, d in enumerate(decay))


def phase(
    name: str = "dynamics",
    steps: int = 100_000,
    rows: str = "all",
    members: int = 7,
    elites: int = 5,
    hidden: Sequence[int] = (200,) * 4,
    lr: float = 1e-3,
    batch_size: int = 256,
    holdout: float = 0.2,
    max_holdout: int = 5000,
    logvar_weight: float = 0.01,
    chunk: int = 4096,
) -> Phase:
    """A phase fitting the ensemble on `rows` ("all" | "target" | "source"), one batch per member.

    `finish` picks the elites by held-out MSE and adds the column `dynamics_uncertainty` (MOPO's
    u(s, a) of every dataset row under the elites: a diagnostic, logged for target and source).
    """
    tx = optax.adam(lr)

    def init(key, spec: Spec, config):
        n = {"all": spec.n_target + spec.n_source, "target": spec.n_target, "source": spec.n_source}[rows]
        model = make(key, spec, members, elites, hidden)
        fraction = min(holdout, max_holdout / max(n, 1))
        return FitState(model, tx.init(model.params), jnp.asarray(fraction, jnp.float32), jnp.zeros((), jnp.int32))

    def loss_fn(params, state: FitState, batch):
        model = state.model
        mean, logvar = jax.vmap(model.net.apply)(params, model.inputs(batch["observations"], batch["actions"]))
        err = (mean - _targets(batch)) ** 2  # [M, B, D]
        train = 1.0 - held_out(batch["observations"], batch["actions"], state.holdout).astype(jnp.float32)
        per_row = (err * jnp.exp(-logvar) + logvar).mean(-1)
        nll = (per_row * train).sum(-1) / jnp.maximum(train.sum(-1), 1.0)  # per member
        p = params["params"]
        bounds = logvar_weight * (p["max_logvar"].sum() - p["min_logvar"].sum())
        loss = nll.sum() + bounds + jax.vmap(_weight_decay)(params).sum()
        mse = err.mean(-1)
        metrics = {
            "model_nll": nll.mean(),
            "model_mse": ((mse * train).sum() / jnp.maximum(train.sum(), 1.0)),
            "holdout_mse": ((mse * (1 - train)).sum() / jnp.maximum((1 - train).sum(), 1.0)),
        }
        return loss, metrics

    def update(state: FitState, batch, key):
        grads, metrics = jax.grad(loss_fn, has_aux=True)(state.model.params, state, batch)
        updates, opt_state = tx.update(grads, state.opt_state)
        model = state.model.replace(params=optax.apply_updates(state.model.params, updates))
        return state.replace(model=model, opt_state=opt_state, step=state.step + 1), metrics

    def finish(state: FitState, data, key):
        """Elites = the `elites` members with the lowest MSE on the held-out rows of `rows`."""
        model = state.model
        n = data["observations"].shape[0]
        pad = -n % chunk
        cols = {k: jnp.pad(data[k], [(0, pad)] + [(0, 0)] * (data[k].ndim - 1)) for k in ("observations", "actions", "rewards", "next_observations", "domain")}
        in_rows = {"all": jnp.ones(n + pad, bool), "target": cols["domain"] == 0, "source": cols["domain"] == 1}[rows]
        in_rows = in_rows & (jnp.arange(n + pad) < n)
        cols = {k: v.reshape(-1, chunk, *v.shape[1:]) for k, v in cols.items()}

        def one_chunk(c):
            mean, logvar = model.predict(c["observations"], c["actions"], elites_only=False)
            return ((mean - _targets(c)) ** 2).mean(-1).T, jnp.linalg.norm(jnp.exp(0.5 * logvar), axis=-1).T  # [chunk, M]

        mse, sigma = (x.reshape(n + pad, members) for x in jax.lax.map(one_chunk, cols))
        hold = held_out(data["observations"], data["actions"], state.holdout)
        hold = jnp.pad(hold, (0, pad)) & in_rows
        use = jnp.where(hold.any(), hold, in_rows)[:, None]  # no held-out rows (tiny data): all rows
        val = (mse * use).sum(0) / jnp.maximum(use.sum(), 1)
        best = jnp.argsort(val)[:elites].astype(jnp.int32)
        u = sigma[:n].max(-1)  # MOPO's u(s, a), as `Ensemble.uncertainty`
        return state.replace(model=model.replace(elites=best)), {"dynamics_uncertainty": u}

    settings = f"ensemble elites={elites} hidden={tuple(hidden)} lr={lr} holdout={holdout}/{max_holdout} logvar_weight={logvar_weight} chunk={chunk}"
    return Phase(name, steps, init, update, batch_size, rows, members, finish=finish, identity=settings)
