"""SPOT (Wu et al. 2022, "Supported Policy Optimization"), BOSA's codebase and a baseline.

1. Pre-train a behavior CVAE π̂_β(a | s) on the training data (phase "behavior").
2. TD3 whose actor minimizes -Q(s, π(s)) / mean|Q| + λ · (-log π̂_β(π(s) | s)), with
   -log π̂_β estimated by the CVAE's negative ELBO (SPOT's default) or by importance sampling.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
from flax import struct

from bosa import nets
from bosa.algos import common
from bosa.algos.api import Spec

# λ per task, from SPOT's configs (SPEC §5).
LAMBDA = {
    ("hopper", "medium"): 0.1, ("hopper", "medium-replay"): 0.1, ("hopper", "medium-expert"): 0.2,
    ("walker2d", "medium"): 0.2, ("walker2d", "medium-replay"): 0.2, ("walker2d", "medium-expert"): 0.5,
    ("halfcheetah", "medium"): 0.05, ("halfcheetah", "medium-replay"): 0.05, ("halfcheetah", "medium-expert"): 1.0,
}  # fmt: skip


@dataclass(frozen=True)
class Config(common.TD3Config):
    """SPOT's defaults (thuml/SPOT main.py, train_vae.py): the TD3 base with actor dropout 0.1
    (also the BOSA table's), λ from LAMBDA, the penalty by the 1-sample ELBO; the CVAE of SPEC §5
    (750-750, latent 2·dim(a), β = 0.5, Adam 1e-3, batch 256, 1e5 steps, normalized states)."""

    actor_dropout: float = 0.1
    lam: float = 0.1  # replaced per task by LAMBDA
    density: str = "elbo"  # "elbo" (SPOT's default) or "iwae" (importance-sampled log-likelihood)
    density_samples: int = 1  # latent samples per row in the penalty
    vae_steps: int = 100_000
    vae_hidden: int = 750
    vae_lr: float = 1e-3
    vae_batch_size: int = 256
    kl_weight: float = 0.5


def task_defaults(env: str, quality: str | None) -> dict:
    return {"lam": LAMBDA[env, quality]} if (env, quality) in LAMBDA else {}


def pretrain(config: Config):
    behavior = common.cvae_phase(
        "behavior", config.vae_steps, x=("observations",), y="actions", hidden=config.vae_hidden,
        lr=config.vae_lr, batch_size=config.vae_batch_size, kl_weight=config.kl_weight,
    )  # fmt: skip
    return (behavior,)


@struct.dataclass
class State:
    td3: common.TD3State
    behavior: nets.Density  # frozen after pre-training


def init(key, spec: Spec, config: Config) -> State:
    if config.density not in ("elbo", "iwae"):
        raise ValueError(f"density must be 'elbo' or 'iwae', got {config.density!r}")
    return State(common.init_td3(key, spec, config), spec.pretrained["behavior"].model)


def neg_log_behavior(behavior: nets.Density, obs, act, key, config: Config):
    """-log π̂_β(act | obs) per row."""
    if config.density == "iwae":
        return -behavior.log_prob(obs, act, key, config.density_samples)
    keys = jax.random.split(key, config.density_samples)
    return jax.vmap(lambda k: behavior.loss(obs, act, k))(keys).mean(0)


def update(state: State, batch, key):
    config = state.td3.config

    def actor_loss(params, td3: common.TD3State, batch, key):
        k_drop, k_density = jax.random.split(key)
        pi = td3.pi(params, batch["observations"], k_drop)
        q = td3.q1(td3.critic.params, batch["observations"], pi)
        q_term = -q.mean() / jax.lax.stop_gradient(abs(q).mean())
        penalty = neg_log_behavior(state.behavior, batch["observations"], pi, k_density, config).mean()
        loss = q_term + config.lam * penalty
        return loss, {"actor_loss": loss, "neg_log_beta": penalty, "q_policy": q.mean()}

    td3, metrics = common.td3_update(state.td3, batch, key, actor_loss)
    return state.replace(td3=td3), metrics


def act(state: State, obs):
    return common.act(state.td3, obs)
