"""TD3+BC: TD3 whose actor also regresses the dataset actions.

Scott Fujimoto, Shixiang Shane Gu (2021), "A Minimalist Approach to Offline Reinforcement
Learning", NeurIPS 2021, arXiv:2106.06860.

actor loss = -α / mean|Q| · Q(s, π(s)) + (π(s) - a)², with normalized states (no gradient
through α / mean|Q|); the critics are TD3's (`common.td3_update`).

Defaults (`Config`): the TD3 base (`common.TD3Config`: Adam 3e-4, 256-256, γ 0.99, τ 0.005,
policy noise 0.2 clipped at 0.5, actor every 2 steps, no actor dropout) and α = 2.5.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax

from bosa.algos import common
from bosa.algos.api import Spec


@dataclass(frozen=True)
class Config(common.TD3Config):
    """TD3+BC's defaults: the TD3 base plus α = 2.5 (no actor dropout, as in its paper)."""

    alpha: float = 2.5  # α: weight of the Q term (÷ mean|Q|) against the BC term


def init(key, spec: Spec, config: Config) -> common.TD3State:
    return common.init_td3(key, spec, config)


def actor_loss(params, state: common.TD3State, batch, key):
    pi = state.pi(params, batch["observations"], key)
    q = state.q1(state.critic.params, batch["observations"], pi)
    lmbda = jax.lax.stop_gradient(state.config.alpha / abs(q).mean())
    bc = ((pi - batch["actions"]) ** 2).mean()
    loss = -lmbda * q.mean() + bc
    return loss, {"actor_loss": loss, "bc_loss": bc, "q_policy": q.mean()}


def update(state: common.TD3State, batch, key):
    return common.td3_update(state, batch, key, actor_loss)


act = common.act
