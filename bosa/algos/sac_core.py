"""Soft actor-critic (Haarnoja et al. 2018), the pieces CQL, MOPO, MABE and the zoo's SAC share.

A tanh-Gaussian policy a = tanh(u), u ~ N(μ(s), σ(s)), whose log-density follows by the change
of variables; twin critics trained to the soft Bellman target with an EMA target copy; the
entropy temperature α learned towards a target entropy (-dim(A) by default). The losses below
take a *learner*, anything with `sample(params, obs, key) -> (action, log π)` and
`q(params, obs, act) -> [2, batch]`, so each user composes them with its own networks and
optimizer states: `SACState`/`update` is the SAC that MOPO and MABE run, CQL adds its penalty to
`td_loss` on a state of its own, and the zoo's trainer (`bosa.zoo.sac`) keeps the networks of its
shipped snapshots.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct
from flax.training.train_state import TrainState

from bosa import nets
from bosa.algos.api import Spec

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0  # CORL's SAC-N (and CleanRL's): MOPO's and MABE's bounds

# --- the tanh-Gaussian policy --------------------------------------------------------------------


class TanhGaussian(nn.Module):
    """obs -> (mean, log std) of a Gaussian that tanh squashes into [-1, 1], log std clipped."""

    act_dim: int
    hidden: Sequence[int] = (256, 256)
    log_std_min: float = LOG_STD_MIN
    log_std_max: float = LOG_STD_MAX

    @nn.compact
    def __call__(self, obs):
        mean, log_std = jnp.split(nets.MLP(self.hidden, 2 * self.act_dim)(obs), 2, -1)
        return mean, jnp.clip(log_std, self.log_std_min, self.log_std_max)


def _log_prob(u, mean, log_std):
    """log π(tanh(u)): the Gaussian's log-density at u less log |d tanh(u)/du| in the stable form
    2(log 2 - u - softplus(-2u)), each summed over action dims."""
    gaussian = (-0.5 * ((u - mean) / jnp.exp(log_std)) ** 2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
    return gaussian - (2 * (math.log(2.0) - u - jax.nn.softplus(-2 * u))).sum(-1)


def sample(mean, log_std, key):
    """A reparameterized action a = tanh(u), u ~ N(mean, exp(log_std)), and log π(a)."""
    u = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)
    logp = _log_prob(u, mean, log_std)  # before tanh: the order sets how backprop sums u's gradients, to the last bit
    return jnp.tanh(u), logp


def log_prob(mean, log_std, act):
    """log π(act) of actions in [-1, 1] (pulled 1e-6 inside the bounds, where arctanh is finite)."""
    return _log_prob(jnp.arctanh(jnp.clip(act, -1 + 1e-6, 1 - 1e-6)), mean, log_std)


class SoftActorCritic:
    """The calls of a state with a `TanhGaussian` actor (`actor`, a TrainState), a twin critic of
    `nets.Critic(config.hidden)` and `obs_norm`: a learner for the losses below."""

    def pi(self, params, obs):
        return self.actor.apply_fn(params, self.obs_norm(obs))

    def sample(self, params, obs, key):
        return sample(*self.pi(params, obs), key)

    def log_prob(self, params, obs, act):
        return log_prob(*self.pi(params, obs), act)

    def q(self, params, obs, act):
        """Both critics' values, shape [2, ...batch]."""
        return nets.apply_ensemble(nets.Critic(self.config.hidden), params, self.obs_norm(obs), act)

    def act(self, obs):
        """Deterministic: tanh of the mean."""
        return jnp.tanh(self.pi(self.actor.params, obs)[0])


def init_actor_critic(key, spec: Spec, config, log_std_min: float = LOG_STD_MIN, log_std_max: float = LOG_STD_MAX):
    """The actor and the twin critic (params stacked on a leading axis of 2), each with its Adam
    (`config.actor_lr`, `config.critic_lr`)."""
    k_actor, k_critic = jax.random.split(key)
    obs, act = jnp.zeros((1, spec.obs_dim)), jnp.zeros((1, spec.act_dim))
    actor = TanhGaussian(spec.act_dim, config.hidden, log_std_min, log_std_max)
    critic = nets.init_ensemble(nets.Critic(config.hidden), k_critic, 2, obs, act)
    return (
        TrainState.create(apply_fn=actor.apply, params=actor.init(k_actor, obs), tx=optax.adam(config.actor_lr)),
        TrainState.create(apply_fn=None, params=critic, tx=optax.adam(config.critic_lr)),
    )


# --- the losses ----------------------------------------------------------------------------------


def soft_target(learner, actor_params, target_params, batch, key, alpha, discount: float, entropy: bool = True):
    """r + γ (1 - d) (min_i Q'_i(s', a') - α log π(a'|s')), a' ~ π(·|s'), without gradient.
    `entropy=False` drops the α log π term (CQL's deterministic backup)."""
    next_act, next_logp = learner.sample(actor_params, batch["next_observations"], key)
    next_v = learner.q(target_params, batch["next_observations"], next_act).min(0)
    if entropy:
        next_v = next_v - alpha * next_logp
    return jax.lax.stop_gradient(batch["rewards"] + discount * (1.0 - batch["terminals"]) * next_v)


def td_loss(learner, params, batch, target):
    """Each critic's mean squared error to `target`, shape [2], and the critics' values [2, batch]."""
    q = learner.q(params, batch["observations"], batch["actions"])
    return ((q - target) ** 2).mean(-1), q


def actor_loss(learner, params, critic_params, obs, key, alpha, reg: Callable | None = None):
    """E[α log π(a|s) - min_i Q_i(s, a)], a ~ π(·|s) reparameterized, and log π as the aux.
    `reg(obs, a, log π(a|s)) -> per-row term` is added inside the mean."""
    act, logp = learner.sample(params, obs, key)
    per_row = alpha * logp - learner.q(critic_params, obs, act).min(0)
    if reg is not None:
        per_row = per_row + reg(obs, act, logp)
    return per_row.mean(), logp


def temperature_loss(log_alpha, logp, target_entropy: float):
    """-log α · E[log π + target entropy]: its gradient raises α while the policy's entropy is
    below the target and lowers it above."""
    return -log_alpha * jax.lax.stop_gradient(logp + target_entropy).mean()


def target_entropy(act_dim: int, value: float | None = None) -> float:
    """`value`, or -dim(A) when None (the usual automatic choice)."""
    return -act_dim if value is None else value


# --- SAC as MOPO and MABE run it -----------------------------------------------------------------


@dataclass(frozen=True)
class SACConfig:
    """SAC as MOPO runs it (softlearning defaults)."""

    actor_lr: float = 3e-4  # Adam learning rate of the actor
    critic_lr: float = 3e-4  # Adam learning rate of the twin critics
    alpha_lr: float = 3e-4  # Adam learning rate of log α (with auto_alpha)
    hidden: tuple[int, ...] = (256, 256)  # hidden widths of actor and each critic
    discount: float = 0.99  # γ: discount factor
    tau: float = 5e-3  # soft-update rate of the target critics (EMA)
    target_entropy: float | None = None  # None: -dim(A)
    auto_alpha: bool = True  # learn α towards the target entropy; False: α fixed
    alpha: float = 1.0  # initial (auto_alpha) or fixed temperature


@struct.dataclass
class SACState(SoftActorCritic):
    actor: TrainState
    critic: TrainState  # twin critic: params stacked on a leading axis of 2
    critic_target: Any
    log_alpha: jax.Array
    alpha_opt: Any
    obs_norm: nets.Normalizer
    step: jax.Array
    config: Any = struct.field(pytree_node=False)


def init(key, spec: Spec, config: SACConfig) -> SACState:
    actor, critic = init_actor_critic(key, spec, config)
    log_alpha = jnp.log(jnp.asarray(config.alpha, jnp.float32))
    return SACState(
        actor=actor,
        critic=critic,
        critic_target=critic.params,
        log_alpha=log_alpha,
        alpha_opt=optax.adam(config.alpha_lr).init(log_alpha),
        obs_norm=nets.Normalizer.of(spec.obs_mean, spec.obs_std),
        step=jnp.zeros((), jnp.int32),
        config=config,
    )


def update(state: SACState, batch, key, actor_reg: Callable | None = None):
    """One SAC step: twin critics, then the actor against the updated critics, the temperature,
    and the target EMA, every step. `actor_reg` as in `actor_loss` (MABE's KL to its prior)."""
    cfg = state.config
    k_next, k_pi = jax.random.split(key)
    alpha = jnp.exp(state.log_alpha)
    target = soft_target(state, state.actor.params, state.critic_target, batch, k_next, alpha, cfg.discount)

    def critic_loss(params):
        td, q = td_loss(state, params, batch, target)
        return 0.5 * td.sum(), q[0].mean()

    (c_loss, q_mean), grads = jax.value_and_grad(critic_loss, has_aux=True)(state.critic.params)
    critic = state.critic.apply_gradients(grads=grads)
    policy_loss = lambda params: actor_loss(state, params, critic.params, batch["observations"], k_pi, alpha, actor_reg)
    (a_loss, logp), grads = jax.value_and_grad(policy_loss, has_aux=True)(state.actor.params)
    actor = state.actor.apply_gradients(grads=grads)

    log_alpha, alpha_opt = state.log_alpha, state.alpha_opt
    if cfg.auto_alpha:
        grad = jax.grad(temperature_loss)(log_alpha, logp, target_entropy(batch["actions"].shape[-1], cfg.target_entropy))
        step, alpha_opt = optax.adam(cfg.alpha_lr).update(grad, alpha_opt)
        log_alpha = log_alpha + step
    new = state.replace(
        actor=actor,
        critic=critic,
        critic_target=optax.incremental_update(critic.params, state.critic_target, cfg.tau),
        log_alpha=log_alpha,
        alpha_opt=alpha_opt,
        step=state.step + 1,
    )
    return new, {"critic_loss": c_loss, "actor_loss": a_loss, "q": q_mean, "alpha": alpha, "entropy": -logp.mean()}
