"""CQL(H) on soft actor-critic, as in the official D4RL code (aviralkumar2907/CQL, rlkit).

Aviral Kumar, Aurick Zhou, George Tucker, Sergey Levine (2020), "Conservative Q-Learning for
Offline Reinforcement Learning", NeurIPS 2020, arXiv:2006.04779.

1. SAC: tanh-Gaussian actor maximizing min_j Q_j(s, a~π) - α log π(a|s), with the entropy
   temperature α learned towards the target entropy -dim(a); twin critics with EMA targets.
   The backup is deterministic (no entropy term in the target), the official default. For the
   first `bc_steps` updates the actor does behavior cloning (maximizes log π(a_data|s) - α log π)
   instead (the official `policy_eval_start`).
2. CQL(H): each critic also minimizes
       α' · ( T·log Σ exp(Q(s, a_k)/T) - E_data[Q(s, a)] ),
   the log-sum-exp estimated by importance sampling over 10 uniform actions (density 0.5^dim)
   and 10 actions of π at s and 10 at s' (density π(a|·)), all evaluated at s: 30 terms per
   state, one batched pass through both critics.
3. Automatic α' (CQL-Lagrange, `lagrange_threshold` = τ): the penalty becomes
   α'·(α'_weight·gap - τ) with α' = exp(log α') ∈ [0, 10⁶] trained to maximize it.

The actor, the critics, α and α' all step from the same state (their losses are computed
before any of them moves, as in rlkit, where every forward pass precedes the optimizer steps).
`act` returns tanh(mean): deterministic.

Defaults (`Config`, from the official code and README): 3×256 MLPs, actor lr 1e-4, critic lr
3e-4, γ 0.99, τ 5e-3, α' = 5.0 fixed (no Lagrange), 10 random and policy actions, temperature 1,
automatic entropy tuning, 40k behavior-cloning warm-up steps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import optax
from flax import struct
from flax.training.train_state import TrainState

from bosa import nets
from bosa.algos import common, sac_core
from bosa.algos.api import Spec

LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0  # rlkit's TanhGaussianPolicy


@dataclass(frozen=True)
class Config:
    """CQL(H) defaults of the official code and README for Gym-MuJoCo: 3×256 MLPs, actor lr 1e-4
    (README: 1e-4 or 3e-4), critic lr 3e-4, γ 0.99, τ 5e-3, α' (min_q_weight) 5.0 (README:
    "5.0 or 10.0"; no per-env value is given there), no Lagrange (README: lagrange_thresh -1),
    10 random/policy actions, temperature 1, automatic entropy tuning (lr = actor lr, as rlkit),
    40k behavior-cloning warm-up steps (the launcher's policy_eval_start)."""

    actor_lr: float = 1e-4  # Adam learning rate of the actor
    critic_lr: float = 3e-4  # Adam learning rate of the twin critics and of α'
    alpha_lr: float = 1e-4  # Adam learning rate of the entropy temperature α
    hidden: tuple[int, ...] = (256, 256, 256)  # hidden widths of actor and each critic
    discount: float = 0.99  # γ: discount factor
    tau: float = 5e-3  # soft-update rate of the target critics (EMA)
    target_entropy: float | None = None  # None: -dim(a)
    backup_entropy: bool = False  # False: the deterministic backup of the official runs
    bc_steps: int = 40_000  # first updates whose actor loss is behavior cloning
    min_q_weight: float = 5.0  # α'
    n_actions: int = 10  # random and policy actions per state in the log-sum-exp
    temperature: float = 1.0  # T: temperature of the log-sum-exp in the CQL(H) penalty
    lagrange_threshold: float | None = None  # τ of CQL-Lagrange; None: fixed α'


@struct.dataclass
class State(sac_core.SoftActorCritic):
    actor: TrainState
    critic: TrainState  # twin critic: params stacked on a leading axis of 2
    critic_target: object
    log_alpha: TrainState  # entropy temperature
    log_alpha_prime: TrainState  # CQL-Lagrange multiplier (unused with a fixed α')
    obs_norm: nets.Normalizer
    step: jax.Array
    config: Config = struct.field(pytree_node=False)


def _scalar(value: float, lr: float) -> TrainState:
    """A learned scalar (params {"log": value}) with its own Adam."""
    return TrainState.create(apply_fn=None, params={"log": jnp.asarray(value, jnp.float32)}, tx=optax.adam(lr))


def init(key, spec: Spec, config: Config) -> State:
    actor, critic = sac_core.init_actor_critic(key, spec, config, LOG_STD_MIN, LOG_STD_MAX)
    return State(
        actor=actor,
        critic=critic,
        critic_target=critic.params,
        log_alpha=_scalar(0.0, config.alpha_lr),
        log_alpha_prime=_scalar(0.0, config.critic_lr),
        obs_norm=nets.Normalizer.of(spec.obs_mean, spec.obs_std),
        step=jnp.zeros((), jnp.int32),
        config=config,
    )


def repeat(x, n: int):
    """[batch, dim] -> [batch, n, dim]."""
    return jnp.broadcast_to(x[:, None], (x.shape[0], n, x.shape[-1]))


def actor_loss(params, state: State, batch, key, alpha):
    """SAC's policy loss (or, during the warm-up, behavior cloning with the entropy term)."""
    obs = batch["observations"]
    sac, logp = sac_core.actor_loss(state, params, state.critic.params, obs, key, alpha)
    bc = (alpha * logp - state.log_prob(params, obs, batch["actions"])).mean()
    loss = jnp.where(state.step < state.config.bc_steps, bc, sac)
    return loss, {"actor_loss": loss, "entropy": -logp.mean()}


def cql_gap(q_params, state: State, batch, key, q_data):
    """Per critic: T·logsumexp(Q(s, a_k)/T) (importance-sampled) - E_data[Q(s, a)], shape [2];
    `q_data` = Q(s, a) of the batch's actions, [2, batch]."""
    cfg, obs, n = state.config, batch["observations"], state.config.n_actions
    k_rand, k_curr, k_next = jax.random.split(key, 3)
    obs_n = repeat(obs, n)
    rand = jax.random.uniform(k_rand, (*obs_n.shape[:-1], batch["actions"].shape[-1]), minval=-1.0, maxval=1.0)
    curr, logp_curr = jax.lax.stop_gradient(state.sample(state.actor.params, obs_n, k_curr))
    nxt, logp_next = jax.lax.stop_gradient(state.sample(state.actor.params, repeat(batch["next_observations"], n), k_next))
    acts = jnp.concatenate([rand, curr, nxt], 1)  # [B, 3n, act]
    log_density = jnp.concatenate([jnp.full(rand.shape[:-1], rand.shape[-1] * math.log(0.5)), logp_curr, logp_next], 1)
    q = state.q(q_params, jnp.concatenate([obs_n] * 3, 1), acts) - log_density  # [2, B, 3n]
    lse = cfg.temperature * jax.nn.logsumexp(q / cfg.temperature, axis=-1)
    return lse.mean(-1) - q_data.mean(-1)


def critic_loss(params, state: State, batch, target, key, alpha_prime):
    cfg = state.config
    td, q = sac_core.td_loss(state, params, batch, target)
    gap = cql_gap(params, state, batch, key, q)
    penalty = cfg.min_q_weight * gap
    if cfg.lagrange_threshold is not None:
        penalty = alpha_prime * (penalty - cfg.lagrange_threshold)
    loss = (td + penalty).sum()
    return loss, {"critic_loss": td.mean(), "cql_gap": gap.mean(), "q": q[0].mean()}


def update(state: State, batch, key):
    cfg = state.config
    k_actor, k_target, k_cql = jax.random.split(key, 3)
    alpha = jnp.exp(state.log_alpha.params["log"])
    alpha_prime = jnp.clip(jnp.exp(state.log_alpha_prime.params["log"]), 0.0, 1e6)

    actor_grads, actor_metrics = jax.grad(actor_loss, has_aux=True)(state.actor.params, state, batch, k_actor, alpha)
    logp = -actor_metrics["entropy"]
    target_entropy = sac_core.target_entropy(batch["actions"].shape[-1], cfg.target_entropy)
    alpha_grad = jax.grad(lambda p: sac_core.temperature_loss(p["log"], logp, target_entropy))(state.log_alpha.params)

    target = sac_core.soft_target(state, state.actor.params, state.critic_target, batch, k_target, alpha, cfg.discount, cfg.backup_entropy)
    critic_grads, critic_metrics = jax.grad(critic_loss, has_aux=True)(
        state.critic.params, state, batch, target, k_cql, alpha_prime
    )

    log_alpha_prime = state.log_alpha_prime
    if cfg.lagrange_threshold is not None:  # α' ascends on α'·(α'_weight·gap - τ), averaged over the critics
        gap = jax.lax.stop_gradient(critic_metrics["cql_gap"])
        ap_loss = lambda p: -jnp.clip(jnp.exp(p["log"]), 0.0, 1e6) * (cfg.min_q_weight * gap - cfg.lagrange_threshold)
        log_alpha_prime = log_alpha_prime.apply_gradients(grads=jax.grad(ap_loss)(log_alpha_prime.params))

    critic = state.critic.apply_gradients(grads=critic_grads)
    state = state.replace(
        actor=state.actor.apply_gradients(grads=actor_grads),
        critic=critic,
        critic_target=common.ema(state.critic_target, critic.params, cfg.tau),
        log_alpha=state.log_alpha.apply_gradients(grads=alpha_grad),
        log_alpha_prime=log_alpha_prime,
        step=state.step + 1,
    )
    return state, {**actor_metrics, **critic_metrics, "alpha": alpha, "alpha_prime": alpha_prime}


def act(state: State, obs):
    return state.act(obs)
