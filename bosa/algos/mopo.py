"""MOPO (Yu et al. 2020, "MOPO: Model-based Offline Policy Optimization").

1. Phase "dynamics": an ensemble of 7 probabilistic models of (r, Δs), 5 elites
   (`bosa.dynamics`), on `model_rows`.
2. Main: SAC on batches that mix real transitions (`real_ratio` = 5%) with transitions of short
   model rollouts whose rewards are penalized by the model's uncertainty,

       r̃(s, a) = r̂(s, a) - λ · max_i ‖σ_i(s, a)‖,

   all on the device: every update rolls the current policy out for `horizon` steps from
   `rollout_batch` start states of its batch (vmapped over starts, `lax.scan` over the horizon,
   a random elite's sample per step, the env's termination function; a rollout that terminates
   restarts from another real state) and writes them into a fixed-size ring buffer held in the
   state, which keeps the rollouts of the last `retain_updates` updates.

Defaults from MOPO's code (github.com/tianheyu927/mopo, examples/config/d4rl): real_ratio 0.05,
7 models / 5 elites, 200-unit hidden layers, SAC lr 3e-4, γ 0.99, τ 5e-3, batch 256; MOPO rolls
out 50 000 start states every 1000 updates and keeps 5 such epochs, which is 50 start states per
update kept for 5000 updates here (the same rows per update and buffer size, refreshed smoothly).
(h, λ) per task from those configs: hopper medium / medium-replay / medium-expert (5, 5) / (5, 1)
/ (5, 1); walker2d (5, 5) / (1, 1) / (1, 2); halfcheetah (1, 1) / (5, 1) / (5, 5); otherwise
(5, 1). SAC's target entropy is -dim(A) (softlearning's 'auto'; MOPO's base config writes -3,
hopper's value, for every env). SAC's log-std is clipped to [-5, 2] as in CORL's SAC-N.

The SAC pieces and the model-rollout buffer here are reused by MABE (`bosa.algos.mabe`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct
from flax.training.train_state import TrainState

from bosa import dynamics, nets
from bosa.algos.api import Spec

# (horizon, λ) from MOPO's D4RL configs.
TASKS = {
    ("hopper", "medium"): (5, 5.0), ("hopper", "medium-replay"): (5, 1.0), ("hopper", "medium-expert"): (5, 1.0),
    ("walker2d", "medium"): (5, 5.0), ("walker2d", "medium-replay"): (1, 1.0), ("walker2d", "medium-expert"): (1, 2.0),
    ("halfcheetah", "medium"): (1, 1.0), ("halfcheetah", "medium-replay"): (5, 1.0), ("halfcheetah", "medium-expert"): (5, 5.0),
    ("hopper", "random"): (5, 1.0), ("walker2d", "random"): (1, 1.0), ("halfcheetah", "random"): (5, 0.5),
}  # fmt: skip


@dataclass(frozen=True)
class SACConfig:
    """SAC as MOPO runs it (softlearning defaults)."""

    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    alpha_lr: float = 3e-4
    hidden: tuple[int, ...] = (256, 256)
    discount: float = 0.99
    tau: float = 5e-3
    target_entropy: float | None = None  # None: -dim(A)
    auto_alpha: bool = True
    alpha: float = 1.0  # initial (auto_alpha) or fixed temperature


@dataclass(frozen=True)
class ModelConfig:
    """The dynamics ensemble and its rollouts (shared by MOPO and MABE)."""

    penalty: float = 1.0  # λ
    horizon: int = 5  # h
    real_ratio: float = 0.05
    rollout_batch: int = 50  # start states per update
    retain_updates: int = 5000  # the buffer holds the rollouts of this many updates
    termination: str = "none"  # an env's name (bosa.dynamics.TERMINATIONS); set per task
    model_rows: str = "all"
    ensemble: int = 7
    elites: int = 5
    model_hidden: tuple[int, ...] = (200, 200, 200, 200)
    model_lr: float = 1e-3
    model_steps: int = 100_000
    model_batch_size: int = 256
    model_holdout: float = 0.2


@dataclass(frozen=True)
class Config(SACConfig, ModelConfig):
    """MOPO's defaults (module docstring); (h, λ) per task by `task_defaults`."""


def model_task_defaults(env: str, quality: str | None) -> dict:
    return {"termination": env if env in dynamics.TERMINATIONS else "none"}


def task_defaults(env: str, quality: str | None) -> dict:
    out = model_task_defaults(env, quality)
    if (env, quality) in TASKS:
        out["horizon"], out["penalty"] = TASKS[env, quality]
    return out


def model_phase(config: ModelConfig):
    return dynamics.phase(
        "dynamics", config.model_steps, config.model_rows, config.ensemble, config.elites, config.model_hidden,
        config.model_lr, config.model_batch_size, config.model_holdout,
    )  # fmt: skip


def pretrain(config: Config):
    return (model_phase(config),)


# --- SAC -----------------------------------------------------------------------------------------

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0


class TanhGaussian(nn.Module):
    """obs -> (mean, log std) of a Gaussian squashed by tanh into [-1, 1]."""

    act_dim: int
    hidden: tuple[int, ...] = (256, 256)

    @nn.compact
    def __call__(self, obs):
        mean, log_std = jnp.split(nets.MLP(self.hidden, 2 * self.act_dim)(obs), 2, -1)
        return mean, jnp.clip(log_std, LOG_STD_MIN, LOG_STD_MAX)


def tanh_sample(mean, log_std, key):
    """Reparameterized a = tanh(u), u ~ N(mean, std), and log π(a)."""
    u = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)
    logp = (-0.5 * ((u - mean) / jnp.exp(log_std)) ** 2 - log_std - 0.5 * jnp.log(2 * jnp.pi)).sum(-1)
    logp -= (2 * (jnp.log(2.0) - u - jax.nn.softplus(-2 * u))).sum(-1)  # log |d tanh(u)/du|
    return jnp.tanh(u), logp


@struct.dataclass
class SACState:
    actor: TrainState
    critic: TrainState  # twin critic: params stacked on a leading axis of 2
    critic_target: Any
    log_alpha: jax.Array
    alpha_opt: Any
    obs_norm: nets.Normalizer
    step: jax.Array
    config: Any = struct.field(pytree_node=False)

    def sample(self, params, obs, key):
        mean, log_std = self.actor.apply_fn(params, self.obs_norm(obs))
        return tanh_sample(mean, log_std, key)

    def q(self, params, obs, act):
        return nets.apply_ensemble(nets.Critic(self.config.hidden), params, self.obs_norm(obs), act)


def init_sac(key, spec: Spec, config: SACConfig) -> SACState:
    k_actor, k_critic = jax.random.split(key)
    obs, act = jnp.zeros((1, spec.obs_dim)), jnp.zeros((1, spec.act_dim))
    actor = TanhGaussian(spec.act_dim, config.hidden)
    critic = nets.init_ensemble(nets.Critic(config.hidden), k_critic, 2, obs, act)
    log_alpha = jnp.log(jnp.asarray(config.alpha, jnp.float32))
    return SACState(
        actor=TrainState.create(apply_fn=actor.apply, params=actor.init(k_actor, obs), tx=optax.adam(config.actor_lr)),
        critic=TrainState.create(apply_fn=None, params=critic, tx=optax.adam(config.critic_lr)),
        critic_target=critic,
        log_alpha=log_alpha,
        alpha_opt=optax.adam(config.alpha_lr).init(log_alpha),
        obs_norm=nets.Normalizer.of(spec.obs_mean, spec.obs_std),
        step=jnp.zeros((), jnp.int32),
        config=config,
    )


def sac_update(state: SACState, batch, key, actor_reg: Callable | None = None):
    """One SAC step (twin critics, actor, temperature, target EMA every step).

    `actor_reg(obs, act, log π(act|obs)) -> per-row term` is added to the actor loss (MABE's
    regularization towards its prior).
    """
    cfg = state.config
    k_next, k_pi = jax.random.split(key)
    alpha = jnp.exp(state.log_alpha)

    next_act, next_logp = state.sample(state.actor.params, batch["next_observations"], k_next)
    next_q = state.q(state.critic_target, batch["next_observations"], next_act).min(0)
    next_v = next_q - alpha * next_logp
    target = jax.lax.stop_gradient(batch["rewards"] + cfg.discount * (1.0 - batch["terminals"]) * next_v)

    def critic_loss(params):
        q = state.q(params, batch["observations"], batch["actions"])
        return 0.5 * ((q - target) ** 2).mean(-1).sum(), q[0].mean()

    (c_loss, q_mean), grads = jax.value_and_grad(critic_loss, has_aux=True)(state.critic.params)
    critic = state.critic.apply_gradients(grads=grads)

    def actor_loss(params):
        act, logp = state.sample(params, batch["observations"], k_pi)
        q = state.q(critic.params, batch["observations"], act).min(0)
        reg = 0.0 if actor_reg is None else actor_reg(batch["observations"], act, logp)
        return (alpha * logp - q + reg).mean(), logp

    (a_loss, logp), grads = jax.value_and_grad(actor_loss, has_aux=True)(state.actor.params)
    actor = state.actor.apply_gradients(grads=grads)

    target_entropy = -batch["actions"].shape[-1] if cfg.target_entropy is None else cfg.target_entropy
    gap = jax.lax.stop_gradient(logp + target_entropy).mean()
    log_alpha, alpha_opt = state.log_alpha, state.alpha_opt
    if cfg.auto_alpha:  # minimize -log α · (log π + target entropy)
        step, alpha_opt = optax.adam(cfg.alpha_lr).update(-gap, alpha_opt)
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


def sac_act(state: SACState, obs):
    """Deterministic: tanh of the mean."""
    return jnp.tanh(state.actor.apply_fn(state.actor.params, state.obs_norm(obs))[0])


# --- model rollouts into a fixed-size buffer on the device --------------------------------------

KEYS = ("observations", "actions", "rewards", "next_observations", "terminals")


@struct.dataclass
class ModelBuffer:
    """A ring of model transitions: `rows[k]` with a leading axis of size `capacity`."""

    rows: dict
    ptr: jax.Array
    filled: jax.Array


def empty_buffer(spec: Spec, config: ModelConfig) -> ModelBuffer:
    n = config.retain_updates * config.rollout_batch * config.horizon
    shapes = {"observations": (spec.obs_dim,), "actions": (spec.act_dim,), "rewards": (), "next_observations": (spec.obs_dim,), "terminals": ()}
    rows = {k: jnp.zeros((n, *s), jnp.float32) for k, s in shapes.items()}
    return ModelBuffer(rows, jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))


def rollout(model: dynamics.Ensemble, policy: Callable, real_obs, key, config: ModelConfig):
    """`horizon` model steps from `rollout_batch` real start states (all rows of one step as one
    batched call; `lax.scan` over the steps). A terminated rollout restarts from a real state.
    Returns the transitions (rewards penalized), flattened to [horizon * rollout_batch, ...]."""
    termination = dynamics.TERMINATIONS[config.termination]
    k_start, k_steps = jax.random.split(key)
    pick = lambda k: real_obs[jax.random.randint(k, (config.rollout_batch,), 0, real_obs.shape[0])]

    def step(obs, key):
        k_pi, k_model, k_restart = jax.random.split(key, 3)
        act = policy(obs, k_pi)
        nxt, reward, done, u = model.step(obs, act, k_model, termination)
        row = {"observations": obs, "actions": act, "rewards": reward - config.penalty * u, "next_observations": nxt, "terminals": done.astype(jnp.float32)}
        return jnp.where(done[:, None], pick(k_restart), nxt), (row, u, reward)

    _, (rows, u, reward) = jax.lax.scan(step, pick(k_start), jax.random.split(k_steps, config.horizon))
    rows = {k: v.reshape(-1, *v.shape[2:]) for k, v in rows.items()}
    stats = {"model_penalty": u.mean(), "model_reward": reward.mean(), "model_done": rows["terminals"].mean()}
    return rows, stats


def push(buffer: ModelBuffer, rows: dict) -> ModelBuffer:
    """Write rows at the pointer. The capacity is a multiple of the rows per update: no wrap inside."""
    n, capacity = rows["rewards"].shape[0], buffer.rows["rewards"].shape[0]
    new = {k: jax.lax.dynamic_update_slice_in_dim(buffer.rows[k], rows[k], buffer.ptr, 0) for k in KEYS}
    return ModelBuffer(new, (buffer.ptr + n) % capacity, jnp.minimum(buffer.filled + n, capacity))


def mixed_batch(batch, buffer: ModelBuffer, key, real_ratio: float) -> dict:
    """The first `real_ratio` of the (uniformly drawn) real batch, the rest from the model buffer."""
    size = batch["rewards"].shape[0]
    n_real = int(round(real_ratio * size))
    idx = jax.random.randint(key, (size - n_real,), 0, buffer.filled)
    return {k: jnp.concatenate([batch[k][:n_real], buffer.rows[k][idx]]) for k in KEYS}


# --- MOPO ----------------------------------------------------------------------------------------


@struct.dataclass
class State:
    sac: SACState
    model: dynamics.Ensemble  # frozen after pre-training
    buffer: ModelBuffer


def init(key, spec: Spec, config: Config) -> State:
    if config.termination not in dynamics.TERMINATIONS:
        raise ValueError(f"termination must be one of {', '.join(dynamics.TERMINATIONS)}, got {config.termination!r}")
    return State(init_sac(key, spec, config), spec.pretrained["dynamics"].model, empty_buffer(spec, config))


def update(state: State, batch, key):
    config = state.sac.config
    k_roll, k_mix, k_sac = jax.random.split(key, 3)
    policy = lambda obs, k: state.sac.sample(state.sac.actor.params, obs, k)[0]
    rows, stats = rollout(state.model, policy, batch["observations"], k_roll, config)
    buffer = push(state.buffer, rows)
    sac, metrics = sac_update(state.sac, mixed_batch(batch, buffer, k_mix, config.real_ratio), k_sac)
    return state.replace(sac=sac, buffer=buffer), {**metrics, **stats}


def act(state: State, obs):
    return sac_act(state.sac, obs)
