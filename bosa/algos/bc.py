"""Behavior cloning: regress the dataset's actions from its (normalized) states.

The BC baseline of TD3+BC's code (Fujimoto & Gu 2021, arXiv:2106.06860); the method goes back to
Dean A. Pomerleau (1991), "Efficient Training of Artificial Neural Networks for Autonomous
Navigation", Neural Computation 3(1).

    min_π E_D[(π(s) - a)²]

Defaults (`Config`): a 256-256 MLP with tanh output, Adam 3e-4, no dropout.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import optax
from flax import struct
from flax.training.train_state import TrainState

from bosa import nets
from bosa.algos.api import Spec


@dataclass(frozen=True)
class Config:
    """The BC baseline of TD3+BC's code (Fujimoto & Gu 2021): 256-256 MLP, Adam 3e-4, MSE."""

    lr: float = 3e-4  # Adam learning rate of the actor
    hidden: tuple[int, ...] = (256, 256)  # hidden widths of the actor
    dropout: float = 0.0  # dropout rate of the actor's hidden layers while training


@struct.dataclass
class State:
    actor: TrainState
    obs_norm: nets.Normalizer
    step: jax.Array


def init(key, spec: Spec, config: Config) -> State:
    actor = nets.Actor(spec.act_dim, config.hidden, config.dropout)
    params = actor.init(key, jnp.zeros((1, spec.obs_dim)))
    return State(
        TrainState.create(apply_fn=actor.apply, params=params, tx=optax.adam(config.lr)),
        nets.Normalizer.of(spec.obs_mean, spec.obs_std),
        jnp.zeros((), jnp.int32),
    )


def update(state: State, batch, key):
    obs = state.obs_norm(batch["observations"])

    def loss_fn(params):
        pi = state.actor.apply_fn(params, obs, True, rngs={"dropout": key})
        return ((pi - batch["actions"]) ** 2).mean()

    loss, grads = jax.value_and_grad(loss_fn)(state.actor.params)
    return state.replace(actor=state.actor.apply_gradients(grads=grads), step=state.step + 1), {"bc_loss": loss}


def act(state: State, obs):
    return state.actor.apply_fn(state.actor.params, state.obs_norm(obs))
