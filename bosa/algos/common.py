"""Pieces shared by the TD3-based algorithms, and the CVAE pre-training phase.

TD3 (Fujimoto et al. 2018) as the paper's base: twin critics trained to the clipped double-Q
target with target-policy smoothing (noise 0.2, clip 0.5), the actor and both target networks
updated every `policy_delay` steps, target networks by EMA with rate `tau`. An algorithm
supplies its actor loss (and, if it changes value learning, its critic loss).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, is_dataclass
from typing import Any, Callable

import jax
import jax.numpy as jnp
import optax
from flax import struct
from flax.training.train_state import TrainState

from bosa import nets
from bosa.algos.api import EarlyStop, Phase, Spec


@dataclass(frozen=True)
class TD3Config:
    """The TD3 base of the paper's hyper-parameter table (BOSA appendix)."""

    actor_lr: float = 3e-4  # Adam learning rate of the actor
    critic_lr: float = 3e-4  # Adam learning rate of the twin critics
    hidden: tuple[int, ...] = (256, 256)  # hidden widths of actor and each critic
    actor_dropout: float = 0.0  # dropout rate of actor and target actor in training
    discount: float = 0.99  # γ: discount factor
    tau: float = 0.005  # τ: soft-update rate of the target networks (EMA)
    policy_noise: float = 0.2  # std of the target-policy smoothing noise
    noise_clip: float = 0.5  # the smoothing noise is clipped to ±noise_clip
    policy_delay: int = 2  # critic updates per actor and target-network update


@struct.dataclass
class TD3State:
    actor: TrainState
    critic: TrainState  # twin critic: params stacked on a leading axis of 2
    actor_target: Any
    critic_target: Any
    obs_norm: nets.Normalizer
    step: jax.Array
    config: Any = struct.field(pytree_node=False)

    def pi(self, params, obs, key=None):
        """The actor on raw `obs`; with `key`, in training mode (dropout on)."""
        rngs = None if key is None else {"dropout": key}
        return self.actor.apply_fn(params, self.obs_norm(obs), key is not None, rngs=rngs)

    def q(self, params, obs, act):
        """Both critics' values, shape [2, batch]."""
        return nets.apply_ensemble(nets.Critic(self.config.hidden), params, self.obs_norm(obs), act)

    def q1(self, params, obs, act):
        """The first critic only (what TD3's actor maximizes), without computing the second."""
        first = jax.tree.map(lambda p: p[0], params)
        return nets.Critic(self.config.hidden).apply(first, self.obs_norm(obs), act)


def init_td3(key, spec: Spec, config: TD3Config) -> TD3State:
    k_actor, k_critic = jax.random.split(key)
    obs, act = jnp.zeros((1, spec.obs_dim)), jnp.zeros((1, spec.act_dim))
    actor = nets.Actor(spec.act_dim, config.hidden, config.actor_dropout)
    actor_params = actor.init(k_actor, obs)
    critic_params = nets.init_ensemble(nets.Critic(config.hidden), k_critic, 2, obs, act)
    return TD3State(
        actor=TrainState.create(apply_fn=actor.apply, params=actor_params, tx=optax.adam(config.actor_lr)),
        critic=TrainState.create(apply_fn=None, params=critic_params, tx=optax.adam(config.critic_lr)),
        actor_target=actor_params,
        critic_target=critic_params,
        obs_norm=nets.Normalizer.of(spec.obs_mean, spec.obs_std),
        step=jnp.zeros((), jnp.int32),
        config=config,
    )


def td_target(state: TD3State, batch, key):
    """r + γ (1 - terminal) min_i Q'_i(s', clip(π'(s') + clipped noise)).

    With actor dropout the target actor π' runs in training mode, dropout on, as in SPOT's code
    (its target actor is a copy of the actor, which stays in training mode)."""
    cfg = state.config
    key, k_drop = jax.random.split(key) if cfg.actor_dropout > 0 else (key, None)
    noise = jnp.clip(cfg.policy_noise * jax.random.normal(key, batch["actions"].shape), -cfg.noise_clip, cfg.noise_clip)
    next_act = jnp.clip(state.pi(state.actor_target, batch["next_observations"], k_drop) + noise, -1.0, 1.0)
    next_q = state.q(state.critic_target, batch["next_observations"], next_act).min(0)
    return batch["rewards"] + cfg.discount * (1.0 - batch["terminals"]) * next_q


def td_loss(params, state: TD3State, batch, target):
    """Mean squared TD error of both critics."""
    q = state.q(params, batch["observations"], batch["actions"])
    return ((q - target) ** 2).mean(-1).sum(), {"critic_loss": ((q - target) ** 2).mean(), "q": q[0].mean()}


def ema(target, online, tau: float):
    return jax.tree.map(lambda t, o: (1 - tau) * t + tau * o, target, online)


ActorLoss = Callable[[Any, TD3State, dict, jax.Array], tuple[jax.Array, dict]]


def td3_update(state: TD3State, batch, key, actor_loss: ActorLoss, critic_loss=td_loss):
    """One TD3 step: critics every call; actor and targets every `policy_delay` calls.

    `actor_loss(params, state, batch, key) -> (loss, metrics)`; `critic_loss(params, state,
    batch, target) -> (loss, metrics)`. Actor metrics are NaN on steps without an actor update.
    """
    cfg = state.config
    k_target, k_actor = jax.random.split(key)
    target = jax.lax.stop_gradient(td_target(state, batch, k_target))
    grads, metrics = jax.grad(critic_loss, has_aux=True)(state.critic.params, state, batch, target)
    state = state.replace(critic=state.critic.apply_gradients(grads=grads))

    def actor_step(state):
        grads, actor_metrics = jax.grad(actor_loss, has_aux=True)(state.actor.params, state, batch, k_actor)
        actor = state.actor.apply_gradients(grads=grads)
        return state.replace(
            actor=actor,
            actor_target=ema(state.actor_target, actor.params, cfg.tau),
            critic_target=ema(state.critic_target, state.critic.params, cfg.tau),
        ), actor_metrics

    shapes = jax.eval_shape(lambda s: actor_step(s)[1], state)
    skip = lambda s: (s, jax.tree.map(lambda m: jnp.full(m.shape, jnp.nan, m.dtype), shapes))
    state, actor_metrics = jax.lax.cond((state.step + 1) % cfg.policy_delay == 0, actor_step, skip, state)
    return state.replace(step=state.step + 1), {**metrics, **actor_metrics}


def act(state: TD3State, obs):
    return state.pi(state.actor.params, obs)


# --- CVAE pre-training ---------------------------------------------------------------------


def held_out(rows, fraction):
    """A fixed pseudo-random `fraction` of `rows` (the last axis is one row's values), picked by
    hashing each row: the same rows in every batch and after the phase, so never trained on."""
    words = jax.lax.bitcast_convert_type(rows, jnp.uint32)
    mult = (2 * jnp.arange(words.shape[-1], dtype=jnp.uint32) + 1) * jnp.uint32(0x9E3779B1)
    h = (words * mult).sum(-1, dtype=jnp.uint32)
    h = (h ^ (h >> 16)) * jnp.uint32(0x45D9F3B)
    h = (h ^ (h >> 16)) * jnp.uint32(0x45D9F3B)
    h = h ^ (h >> 16)
    return (h >> 8).astype(jnp.float32) < fraction * 2.0**24


@struct.dataclass
class FitState:
    """A density model being fitted (an ensemble when its leaves have a member axis)."""

    model: nets.Density
    opt_state: Any
    step: jax.Array


def _column_norm(spec: Spec, column: str) -> nets.Normalizer:
    """States are normalized with the training data's statistics; actions are already in [-1, 1]."""
    if column in ("observations", "next_observations"):
        return nets.Normalizer.of(spec.obs_mean, spec.obs_std)
    return nets.Normalizer.identity(spec.act_dim)


@dataclass(frozen=True)
class CVAEFit:
    """init/update of a phase fitting p(batch[y] | batch[x...]); with `holdout`, that fraction of
    the rows (`held_out`) is left out of the loss and logged as `holdout_nll`: -ELBO in nats per
    row (`nets.Density.nll_of_loss`), the units of the log-likelihoods BOSA's thresholds compare."""

    x: tuple[str, ...]
    y: str
    members: int | None
    hidden: int
    lr: float
    kl_weight: float
    holdout: float = 0.0

    def init(self, key, spec: Spec, config):
        x_norm = nets.Normalizer.concat(*(_column_norm(spec, c) for c in self.x))
        model = nets.make_density(
            key, x_norm, _column_norm(spec, self.y), self.hidden, bounded=(self.y == "actions"),
            kl_weight=self.kl_weight, members=self.members,
        )  # fmt: skip
        return FitState(model, optax.adam(self.lr).init(model.params), jnp.zeros((), jnp.int32))

    def loss(self, params, model: nets.Density, batch, key):
        """Sum over members of each member's mean loss on its batch's fitted rows; the held-out rows' mean."""
        inputs, outputs = jnp.concatenate([batch[c] for c in self.x], -1), batch[self.y]
        if self.members is None:
            per_row = model.replace(params=params).loss(inputs, outputs, key)
        else:
            keys = jax.random.split(key, self.members)
            per_row = jax.vmap(lambda m, p, i, o, k: m.replace(params=p).loss(i, o, k))(model, params, inputs, outputs, keys)
        if not self.holdout:
            return per_row.mean(-1).sum(), {}
        held = held_out(jnp.concatenate([inputs, outputs], -1), self.holdout).astype(per_row.dtype)
        fitted = (per_row * (1 - held)).sum(-1) / jnp.maximum((1 - held).sum(-1), 1.0)
        held_loss = (per_row * held).sum() / held.sum()  # NaN (not computed) in a batch without held-out rows
        return fitted.sum(), {"holdout_nll": model.nll_of_loss(held_loss)}

    def update(self, state: FitState, batch, key):
        (loss, metrics), grads = jax.value_and_grad(self.loss, has_aux=True)(state.model.params, state.model, batch, key)
        updates, opt_state = optax.adam(self.lr).update(grads, state.opt_state)
        model = state.model.replace(params=optax.apply_updates(state.model.params, updates))
        return FitState(model, opt_state, state.step + 1), {"cvae_loss": loss / (self.members or 1), **metrics}


@functools.cache  # the same arguments give the same Phase, so its compiled programs are reused
def cvae_phase(
    name: str,
    steps: int,
    x: tuple[str, ...],
    y: str,
    rows: str = "all",
    members: int | None = None,
    hidden: int = 750,
    lr: float = 1e-3,
    batch_size: int = 256,
    kl_weight: float = 0.5,
    finish=None,
    holdout: float = 0.0,
    patience: int = 0,
) -> Phase:
    """A phase fitting a CVAE p(batch[y] | batch[x...]) (the paper's appendix, "Dataset and
    Hyper-parameters", its CVAE tables: Adam 1e-3, batch 256, ELBO with KL weight 0.5).

    With `members`, an ensemble, each member on its own batch. Its final `FitState.model` is
    the fitted `nets.Density`. With `patience`, the phase ends once the log-likelihood of the
    `holdout` fraction of its rows has not risen 0.01 nats in that many steps (`api.EarlyStop`). The phase
    is reusable across runs (`Phase.identity`) when `finish` is None or a dataclass, whose fields
    then say all it does.
    """
    if patience and not 0 < holdout < 1:
        raise ValueError(f"phase '{name}': early stopping (patience {patience}) needs a held-out fraction in (0, 1), got {holdout}")
    fit = CVAEFit(tuple(x), y, members, hidden, lr, kl_weight, holdout)
    stop = EarlyStop("holdout_nll", patience, min_delta=0.01) if patience else None
    identity = f"{fit!r} stop={stop!r} finish={finish!r}" if finish is None or is_dataclass(finish) else None
    return Phase(name, steps, fit.init, fit.update, batch_size, rows, members, finish=finish, identity=identity, early_stop=stop)
