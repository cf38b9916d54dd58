"""BCQ, continuous-action version.

Scott Fujimoto, David Meger, Doina Precup (2019), "Off-Policy Deep Reinforcement Learning
without Exploration", ICML 2019, arXiv:1812.02900.

Batch-constrained Q-learning: the policy only picks among actions the data supports.

1. A CVAE G(a | s) models the behavior policy (encoder/decoder 750-750, latent 2·dim(a),
   loss = reconstruction + 0.5·KL, latent clipped to [-0.5, 0.5] when decoding). As in the
   paper (Algorithm 1), it is trained *jointly*, one step per update, not as a pre-training
   phase: it lives in the state as a `nets.Density`.
2. A perturbation network ξ(s, a) ∈ [-Φ, Φ] nudges each generated action: a + ξ(s, a),
   clipped to the action box.
3. Policy: sample n actions from G, perturb them, take the one with the largest Q1.
4. Twin critics trained to the soft clipped double-Q target
       y = r + γ (1 - d) max_{a'_i} [λ min_j Q'_j(s', a'_i) + (1 - λ) max_j Q'_j(s', a'_i)],
   a'_i = perturbed samples from G at s' through the target ξ'.
5. ξ maximizes Q1(s, ξ(s, a~G(s))); the targets of ξ and of both critics follow by EMA (τ).

All n samples per state are one batched computation ([batch, n, dim] arrays).

`act` is deterministic: it decodes n *fixed* latents (a constant key, the same for every row
and call) at the state, perturbs them and returns the argmax-Q1 action, so an action depends
only on the state. The official code samples 100 actions at evaluation and 10 in the target;
the paper says n = 10; both are settings (`act_samples`, `target_samples`).

Defaults (`Config`): 400-300 ξ and critics, 750-750 CVAE, Adam 1e-3 for all three, γ 0.99,
τ 0.005, λ 0.75, Φ 0.05, n = 10 at the target and at evaluation, batch 100 (`TRAIN_DEFAULTS`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct
from flax.training.train_state import TrainState

from bosa import nets
from bosa.algos import common
from bosa.algos.api import Spec

TRAIN_DEFAULTS = {"batch_size": 100}  # the paper's mini-batch; the engine's default is 256


@dataclass(frozen=True)
class Config:
    """BCQ's defaults (the paper's experimental details and the official code, github.com/sfujim/BCQ):
    400-300 actor (ξ) and critics, 750-750 CVAE, Adam 1e-3 for all three, γ 0.99, τ 0.005,
    λ 0.75, Φ 0.05, n = 10 sampled actions. Batch 100, the paper's (`TRAIN_DEFAULTS`; the
    engine's default for the other algorithms is 256)."""

    actor_lr: float = 1e-3  # Adam learning rate of the perturbation network ξ
    critic_lr: float = 1e-3  # Adam learning rate of the twin critics
    vae_lr: float = 1e-3  # Adam learning rate of the CVAE G
    hidden: tuple[int, ...] = (400, 300)  # hidden widths of ξ and each critic
    vae_hidden: int = 750  # width of G's encoder and decoder hidden layers (two each)
    kl_weight: float = 0.5  # KL weight of G's loss (reconstruction + kl_weight · KL)
    discount: float = 0.99  # γ: discount factor
    tau: float = 0.005  # τ: soft-update rate of the target ξ and critics (EMA)
    lmbda: float = 0.75  # λ: weight of the min in the soft clipped double-Q target
    phi: float = 0.05  # Φ: bound of the perturbation (actions are in [-1, 1])
    target_samples: int = 10  # n at the target
    act_samples: int = 10  # n at evaluation (the official code uses 100)


class Perturbation(nn.Module):
    """ξ_φ(s, a): a + Φ·tanh(MLP(s, a)), clipped to [-1, 1]."""

    act_dim: int
    hidden: Sequence[int]
    phi: float

    @nn.compact
    def __call__(self, obs, act):
        xi = self.phi * jnp.tanh(nets.MLP(self.hidden, self.act_dim)(jnp.concatenate([obs, act], -1)))
        return jnp.clip(act + xi, -1.0, 1.0)


@struct.dataclass
class State:
    actor: TrainState  # ξ
    critic: TrainState  # twin critic: params stacked on a leading axis of 2
    vae: nets.Density  # G(a | s), trained jointly
    vae_opt: Any
    actor_target: Any
    critic_target: Any
    obs_norm: nets.Normalizer
    step: jax.Array
    config: Config = struct.field(pytree_node=False)

    def perturb(self, params, obs, act):
        return self.actor.apply_fn(params, self.obs_norm(obs), act)

    def q(self, params, obs, act):
        """Both critics' values, shape [2, ...batch]."""
        return nets.apply_ensemble(nets.Critic(self.config.hidden), params, self.obs_norm(obs), act)


def init(key, spec: Spec, config: Config) -> State:
    k_actor, k_critic, k_vae = jax.random.split(key, 3)
    obs, act = jnp.zeros((1, spec.obs_dim)), jnp.zeros((1, spec.act_dim))
    obs_norm = nets.Normalizer.of(spec.obs_mean, spec.obs_std)
    actor = Perturbation(spec.act_dim, config.hidden, config.phi)
    actor_params = actor.init(k_actor, obs, act)
    critic_params = nets.init_ensemble(nets.Critic(config.hidden), k_critic, 2, obs, act)
    vae = nets.make_density(
        k_vae, obs_norm, nets.Normalizer.identity(spec.act_dim), config.vae_hidden, bounded=True, kl_weight=config.kl_weight
    )
    return State(
        actor=TrainState.create(apply_fn=actor.apply, params=actor_params, tx=optax.adam(config.actor_lr)),
        critic=TrainState.create(apply_fn=None, params=critic_params, tx=optax.adam(config.critic_lr)),
        vae=vae,
        vae_opt=optax.adam(config.vae_lr).init(vae.params),
        actor_target=actor_params,
        critic_target=critic_params,
        obs_norm=obs_norm,
        step=jnp.zeros((), jnp.int32),
        config=config,
    )


def repeat(obs, n: int):
    """[batch, dim] -> [batch, n, dim]: each state n times, for n candidate actions."""
    return jnp.broadcast_to(obs[:, None], (obs.shape[0], n, obs.shape[-1]))


def vae_loss(params, vae: nets.Density, batch, key):
    loss = vae.replace(params=params).loss(batch["observations"], batch["actions"], key).mean()
    return loss, {"vae_loss": loss}


def td_target(state: State, batch, key):
    """The soft clipped double-Q target over n perturbed CVAE samples at s'."""
    cfg = state.config
    next_obs = repeat(batch["next_observations"], cfg.target_samples)  # [B, n, obs]
    next_act = state.perturb(state.actor_target, next_obs, state.vae.sample(next_obs, key))
    q = state.q(state.critic_target, next_obs, next_act)  # [2, B, n]
    soft = cfg.lmbda * q.min(0) + (1.0 - cfg.lmbda) * q.max(0)
    return batch["rewards"] + cfg.discount * (1.0 - batch["terminals"]) * soft.max(-1)


def critic_loss(params, state: State, batch, target):
    q = state.q(params, batch["observations"], batch["actions"])  # [2, B]
    loss = ((q - target) ** 2).mean(-1).sum()
    return loss, {"critic_loss": loss / 2, "q": q[0].mean()}


def actor_loss(params, state: State, batch, key):
    """-Q1(s, ξ(s, a)), a ~ G(s)."""
    obs = batch["observations"]
    act = state.perturb(params, obs, jax.lax.stop_gradient(state.vae.sample(obs, key)))
    first = jax.tree.map(lambda p: p[0], state.critic.params)
    loss = -nets.Critic(state.config.hidden).apply(first, state.obs_norm(obs), act).mean()
    return loss, {"actor_loss": loss}


def update(state: State, batch, key):
    """One step of Algorithm 1: CVAE, critics (on the updated CVAE's samples), ξ, targets."""
    cfg = state.config
    k_vae, k_target, k_actor = jax.random.split(key, 3)

    grads, vae_metrics = jax.grad(vae_loss, has_aux=True)(state.vae.params, state.vae, batch, k_vae)
    updates, vae_opt = optax.adam(cfg.vae_lr).update(grads, state.vae_opt)
    state = state.replace(vae=state.vae.replace(params=optax.apply_updates(state.vae.params, updates)), vae_opt=vae_opt)

    target = jax.lax.stop_gradient(td_target(state, batch, k_target))
    grads, critic_metrics = jax.grad(critic_loss, has_aux=True)(state.critic.params, state, batch, target)
    state = state.replace(critic=state.critic.apply_gradients(grads=grads))

    grads, actor_metrics = jax.grad(actor_loss, has_aux=True)(state.actor.params, state, batch, k_actor)
    actor = state.actor.apply_gradients(grads=grads)
    state = state.replace(
        actor=actor,
        actor_target=common.ema(state.actor_target, actor.params, cfg.tau),
        critic_target=common.ema(state.critic_target, state.critic.params, cfg.tau),
        step=state.step + 1,
    )
    return state, {**vae_metrics, **critic_metrics, **actor_metrics}


def act(state: State, obs):
    """argmax_i Q1(s, ξ(s, a_i)) over a_i decoded from `act_samples` fixed latents (deterministic)."""
    n, vae = state.config.act_samples, state.vae
    z = jnp.clip(jax.random.normal(jax.random.PRNGKey(0), (n, vae.net.latent_dim)), -0.5, 0.5)
    obs_n = repeat(jnp.atleast_2d(obs), n)
    z = jnp.broadcast_to(z, (*obs_n.shape[:-1], z.shape[-1]))
    decoded = vae.net.apply(vae.params, vae.x_norm(obs_n), z, method=nets.CVAE.decode)
    candidates = state.perturb(state.actor.params, obs_n, decoded * vae.y_norm.std + vae.y_norm.mean)
    q1 = state.q(state.critic.params, obs_n, candidates)[0]  # [B, n]
    best = jnp.take_along_axis(candidates, q1.argmax(-1)[:, None, None], axis=1)[:, 0]
    return best.reshape(*obs.shape[:-1], -1)
