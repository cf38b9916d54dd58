"""The model-based half that MOPO and MABE share (MBPO's scheme, Janner et al. 2019).

A dynamics ensemble (`bosa.algos.dynamics`) fitted in a pre-training phase; then before every
SAC update, `horizon`-step rollouts of the current policy in the frozen model from
`rollout_batch` real start states, written into a fixed-size ring buffer held in the state (the
rollouts of the last `retain_updates` updates), and a batch that is `real_ratio` real rows, the
rest drawn from that buffer. All on the device.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import jax
import jax.numpy as jnp
from flax import struct

from bosa.algos import dynamics
from bosa.algos.api import Spec


@dataclass(frozen=True)
class ModelConfig:
    """The dynamics ensemble and its rollouts."""

    penalty: float = 1.0  # λ
    horizon: int = 5  # h
    real_ratio: float = 0.05  # real share of each SAC batch; the rest: model rows
    rollout_batch: int = 50  # start states per update
    retain_updates: int = 5000  # the buffer holds the rollouts of this many updates
    termination: str = "none"  # an env's name (dynamics.TERMINATIONS); set per task
    model_rows: str = "all"  # rows the dynamics ensemble fits: all, target or source
    ensemble: int = 7  # dynamics models in the ensemble
    elites: int = 5  # members with the lowest held-out MSE; rollouts sample from these
    model_hidden: tuple[int, ...] = (200, 200, 200, 200)  # hidden widths of each model
    model_lr: float = 1e-3  # Adam learning rate of the dynamics ensemble
    model_steps: int = 100_000  # updates of the dynamics ensemble (phase "dynamics")
    model_batch_size: int = 256  # rows per dynamics update, for each member
    model_holdout: float = 0.2  # held-out fraction that picks the elites (≤ 5000 rows)


def task_defaults(env: str, quality: str | None) -> dict:
    return {"termination": env if env in dynamics.TERMINATIONS else "none"}


def model_phase(config: ModelConfig):
    return dynamics.phase(
        "dynamics", config.model_steps, config.model_rows, config.ensemble, config.elites, config.model_hidden,
        config.model_lr, config.model_batch_size, config.model_holdout,
    )  # fmt: skip


def check(config: ModelConfig):
    if config.termination not in dynamics.TERMINATIONS:
        raise ValueError(f"termination must be one of {', '.join(dynamics.TERMINATIONS)}, got {config.termination!r}")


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


def rollout_and_mix(state, batch, k_rollout, k_mix):
    """The step before each SAC update of a state with `sac`, `model` and `buffer`: roll its
    policy out of the batch's states into the buffer; returns the mixed batch, the buffer and the
    rollouts' statistics."""
    config = state.sac.config
    policy = lambda obs, k: state.sac.sample(state.sac.actor.params, obs, k)[0]
    rows, stats = rollout(state.model, policy, batch["observations"], k_rollout, config)
    buffer = push(state.buffer, rows)
    return mixed_batch(batch, buffer, k_mix, config.real_ratio), buffer, stats
