"""MABE: offline model-based RL with an adaptive behavioral prior.

Catherine Cang, Aravind Rajeswaran, Pieter Abbeel, Michael Laskin (2021), "Behavioral Priors and
Dynamics Models: Improving Performance and Domain Transfer in Offline RL", arXiv:2106.09119.

Its three parts, each a piece of this file:

1. Phase "dynamics": a learned dynamics model, the MOPO/MBPO ensemble (`bosa.algos.dynamics`) on
   `model_rows` (default: target rows; the whole data set when there is no source).
2. Phase "prior": an advantage-weighted behavioral prior π_p(a | s), a Gaussian fitted on
   `prior_rows` by weighted maximum likelihood (AWR, Peng et al. 2019),
       max E_D[ w(s, a) log π_p(a | s) ],   w = min(exp(A(s, a) / β), w_max),
   with the one-step advantage A = r + γ (1 - d) V(s') - V(s) of a state-value function V
   fitted on the same rows by TD(0) (target network, EMA τ).
3. Main: model-based policy improvement regularized towards the prior: MOPO's SAC on real +
   model rollouts (the device-side rollout buffer) whose actor loss adds the KL to the prior,
       E[α log π(a|s) - min Q(s, a) + w (log π(a|s) - log π_p(a|s))],   a ~ π(s),
   w = `prior_weight`. The uncertainty penalty is off by default (`penalty` = 0: MABE "does not
   require uncertainty estimation"; set it to add MOPO's).

Cross-domain transfer as in the paper: the prior from the source domain and the model from the
target (`--set prior_rows=source --set model_rows=target`); the defaults (prior on all rows,
model on target rows) work with and without a source. With a source, set `prior_rows=source`
(the paper's cross-domain recipe).

Simplifications (documented departures): the advantage is a TD(0) estimate (AWR uses TD(λ)
returns of whole trajectories; the engine's batches are single transitions); the prior is a
diagonal Gaussian with a tanh-bounded mean and a state-independent std; the KL is a one-sample
estimate at the policy's reparameterized action and regularizes the actor only (a KL inside the
soft TD target lets the critic diverge where the prior is narrow); w, β and w_max are not tuned
per task (w = 1 here; β = 1, w_max = 20 as in AWR).

Defaults (`Config`): MOPO's SAC, ensemble and rollouts (`bosa.algos.sac_core`,
`bosa.algos.model_based`) with no uncertainty penalty and the model on target rows; the prior a
256-256 Gaussian on all rows, 10⁵ steps, Adam 3e-4, batch 256; w = 1, β = 1, w_max = 20.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct
from flax.training.train_state import TrainState

from bosa import nets
from bosa.algos import dynamics, model_based, sac_core
from bosa.algos.api import Phase, Spec


@dataclass(frozen=True)
class Config(sac_core.SACConfig, model_based.ModelConfig):
    """MABE: MOPO's model, rollouts and SAC, no penalty, the actor regularized towards the prior."""

    prior_weight: float = 1.0  # w, the weight of the KL to the prior
    penalty: float = 0.0
    model_rows: str = "target"  # rows the dynamics ensemble fits: all, target or source
    # the advantage-weighted prior
    prior_rows: str = "all"  # rows π_p and its V fit: all, target or source
    prior_steps: int = 100_000  # updates of the prior and its V (phase "prior")
    prior_hidden: tuple[int, ...] = (256, 256)  # hidden widths of the prior and of V
    prior_lr: float = 3e-4  # Adam learning rate of the prior and of V
    prior_batch_size: int = 256  # rows per prior update
    awr_beta: float = 1.0  # β: AWR temperature, w = min(exp(A / β), w_max)
    awr_max_weight: float = 20.0  # w_max: clip of the AWR weight


task_defaults = model_based.task_defaults


# --- the advantage-weighted behavioral prior ------------------------------------------------------


@struct.dataclass
class Prior:
    params: Any
    obs_norm: nets.Normalizer
    net: nets.GaussianPolicy = struct.field(pytree_node=False)

    def log_prob(self, obs, act, params=None):
        mean, log_std = self.net.apply(self.params if params is None else params, self.obs_norm(obs))
        return (-0.5 * ((act - mean) / jnp.exp(log_std)) ** 2 - log_std - 0.5 * jnp.log(2 * jnp.pi)).sum(-1)


@struct.dataclass
class PriorState:
    prior: Prior
    prior_opt: Any
    value: TrainState  # V(s)
    value_target: Any
    step: jax.Array


class Value(nn.Module):
    hidden: tuple[int, ...] = (256, 256)

    @nn.compact
    def __call__(self, obs):
        return nets.MLP(self.hidden, 1)(obs)[..., 0]


def prior_phase(config: Config) -> Phase:
    tx = optax.adam(config.prior_lr)
    value_net = Value(config.prior_hidden)

    def init(key, spec: Spec, _config):
        k_prior, k_value = jax.random.split(key)
        obs = jnp.zeros((1, spec.obs_dim))
        net = nets.GaussianPolicy(spec.act_dim, config.prior_hidden, sac_core.LOG_STD_MIN, sac_core.LOG_STD_MAX)
        prior = Prior(net.init(k_prior, obs), nets.Normalizer.of(spec.obs_mean, spec.obs_std), net)
        v = value_net.init(k_value, obs)
        value = TrainState.create(apply_fn=value_net.apply, params=v, tx=optax.adam(config.prior_lr))
        return PriorState(prior, tx.init(prior.params), value, v, jnp.zeros((), jnp.int32))

    def update(state: PriorState, batch, key):
        norm = state.prior.obs_norm
        not_done = 1.0 - batch["terminals"]
        next_v = value_net.apply(state.value_target, norm(batch["next_observations"]))
        target = jax.lax.stop_gradient(batch["rewards"] + config.discount * not_done * next_v)

        def value_loss(params):
            v = value_net.apply(params, norm(batch["observations"]))
            return ((v - target) ** 2).mean(), v

        (v_loss, v), grads = jax.value_and_grad(value_loss, has_aux=True)(state.value.params)
        value = state.value.apply_gradients(grads=grads)
        advantage = jax.lax.stop_gradient(target - v)
        weight = jnp.minimum(jnp.exp(advantage / config.awr_beta), config.awr_max_weight)

        def prior_loss(params):
            return -(weight * state.prior.log_prob(batch["observations"], batch["actions"], params)).mean()

        p_loss, grads = jax.value_and_grad(prior_loss)(state.prior.params)
        updates, prior_opt = tx.update(grads, state.prior_opt)
        prior = state.prior.replace(params=optax.apply_updates(state.prior.params, updates))
        new = PriorState(prior, prior_opt, value, optax.incremental_update(value.params, state.value_target, config.tau), state.step + 1)
        return new, {"value_loss": v_loss, "prior_loss": p_loss, "awr_weight": weight.mean(), "advantage": advantage.mean()}

    return Phase("prior", config.prior_steps, init, update, config.prior_batch_size, config.prior_rows)


def pretrain(config: Config):
    return (model_based.model_phase(config), prior_phase(config))


# --- model-based policy improvement regularized towards the prior -----------------------------------


@struct.dataclass
class State:
    sac: sac_core.SACState
    model: dynamics.Ensemble  # frozen
    prior: Prior  # frozen
    buffer: model_based.ModelBuffer


def init(key, spec: Spec, config: Config) -> State:
    model_based.check(config)
    sac = sac_core.init(key, spec, config)
    return State(sac, spec.pretrained["dynamics"].model, spec.pretrained["prior"].prior, model_based.empty_buffer(spec, config))


def update(state: State, batch, key):
    k_roll, k_mix, k_sac = jax.random.split(key, 3)
    mixed, buffer, stats = model_based.rollout_and_mix(state, batch, k_roll, k_mix)
    kl = lambda obs, act, logp: state.sac.config.prior_weight * (logp - state.prior.log_prob(obs, act))
    sac, metrics = sac_core.update(state.sac, mixed, k_sac, actor_reg=kl)
    metrics["log_prior"] = state.prior.log_prob(batch["observations"], sac.act(batch["observations"])).mean()
    return state.replace(sac=sac, buffer=buffer), {**metrics, **stats}


def act(state: State, obs):
    return state.sac.act(obs)
