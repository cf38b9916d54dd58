"""SPOT: density-regularized TD3, BOSA's codebase and a baseline.

Jialong Wu, Haixu Wu, Zihan Qiu, Jianmin Wang, Mingsheng Long (2022), "Supported Policy
Optimization for Offline Reinforcement Learning", NeurIPS 2022, arXiv:2202.06239.

1. Pre-train a behavior CVAE π̂_β(a | s) on the training data (phase "behavior").
2. TD3 whose actor minimizes -Q(s, π(s)) / mean|Q| + λ · (-log π̂_β(π(s) | s)), with
   -log π̂_β estimated by the CVAE's negative ELBO (SPOT's default) or by importance sampling.

Defaults (`Config`): the TD3 base with actor dropout 0.1; λ per task from SPOT's configs
(`LAMBDA`, 0.1 otherwise); the 1-sample ELBO penalty; the CVAE 750-750, latent 2·dim(a),
β = 0.5, Adam 1e-3, batch 256, 10⁵ steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
from flax import struct

from bosa import nets
from bosa.algos import common
from bosa.algos.api import Spec

# λ per task, from SPOT's configs (thuml/SPOT, configs/offline/*.yml).
LAMBDA = {
    ("hopper", "medium"): 0.1, ("hopper", "medium-replay"): 0.1, ("hopper", "medium-expert"): 0.2,
    ("walker2d", "medium"): 0.2, ("walker2d", "medium-replay"): 0.2, ("walker2d", "medium-expert"): 0.5,
    ("halfcheetah", "medium"): 0.05, ("halfcheetah", "medium-replay"): 0.05, ("halfcheetah", "medium-expert"): 1.0,
}  # fmt: skip


@dataclass(frozen=True)
class Config(common.TD3Config):
    """SPOT's defaults (thuml/SPOT main.py, train_vae.py): the TD3 base with actor dropout 0.1
    (also the BOSA table's), λ from LAMBDA, the penalty by the 1-sample ELBO; the CVAE of the BOSA
    paper's appendix table for π̂_β_mix (750-750, latent 2·dim(a), β = 0.5, Adam 1e-3, batch 256,
    1e5 steps, normalized states)."""

    actor_dropout: float = 0.1  # dropout rate of actor and target actor in training
    lam: float = 0.1  # replaced per task by LAMBDA
    density: str = "elbo"  # "elbo" (SPOT's default) or "iwae" (importance-sampled log-likelihood)
    density_samples: int = 1  # latent samples per row in the penalty
    vae_steps: int = 100_000  # updates of the behavior CVAE π̂_β (phase "behavior")
    vae_hidden: int = 750  # width of the CVAE's encoder and decoder layers (two each)
    vae_lr: float = 1e-3  # Adam learning rate of the CVAE
    vae_batch_size: int = 256  # rows per CVAE update
    kl_weight: float = 0.5  # β: KL weight of the CVAE's loss; decoder std sqrt(β/4)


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


def neg_log_behavior(behavior: nets.Density, obs, act, key, density: str = "elbo", samples: int = 1):
    """SPOT's penalty, -log π̂_β(act | obs) per row: the CVAE loss (`nets.Density.loss`, SPOT's
    `elbo_loss`) averaged over `samples` latents, or minus the importance-sampled log-likelihood."""
    if density == "iwae":
        return -behavior.log_prob(obs, act, key, samples)
    keys = jax.random.split(key, samples)
    return jax.vmap(lambda k: behavior.loss(obs, act, k))(keys).mean(0)


def policy_q(params, td3: common.TD3State, obs, key):
    """π(s) in training mode (dropout from `key`), Q1(s, π(s)), and the actor's value term
    -E[Q1] / mean|Q1|, with no gradient through the scale."""
    pi = td3.pi(params, obs, key)
    q = td3.q1(td3.critic.params, obs, pi)
    return pi, q, -q.mean() / jax.lax.stop_gradient(abs(q).mean())


def actor_loss(params, td3: common.TD3State, batch, key, behavior: nets.Density, lam, density: str = "elbo", samples: int = 1):
    """SPOT's actor loss, -Q(s, π(s)) / mean|Q| + λ · E[-log π̂_β(π(s) | s)]."""
    k_drop, k_density = jax.random.split(key)
    obs = batch["observations"]
    pi, q, q_term = policy_q(params, td3, obs, k_drop)
    penalty = neg_log_behavior(behavior, obs, pi, k_density, density, samples).mean()
    loss = q_term + lam * penalty
    return loss, {"actor_loss": loss, "neg_log_beta": penalty, "q_policy": q.mean()}


def update(state: State, batch, key):
    config = state.td3.config
    actor = lambda params, td3, batch, key: actor_loss(params, td3, batch, key, state.behavior, config.lam, config.density, config.density_samples)
    td3, metrics = common.td3_update(state.td3, batch, key, actor)
    return state.replace(td3=td3), metrics


def act(state: State, obs):
    return common.act(state.td3, obs)
