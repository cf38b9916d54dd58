"""IQL, as in the official code (github.com/ikostrikov/implicit_q_learning).

Ilya Kostrikov, Ashvin Nair, Sergey Levine (2021), "Offline Reinforcement Learning with Implicit
Q-Learning", ICLR 2022, arXiv:2110.06169.

Never queries Q at actions outside the data:

1. V(s) fits an upper expectile (τ) of min_j Q'_j(s, a) over the data's actions:
       L_V = E[|τ - 1(u < 0)| u²],  u = min_j Q'_j(s, a) - V(s)   (Q' the target critics).
2. Twin critics regress r + γ (1 - d) V(s') (the updated V).
3. The actor does advantage-weighted regression: maximize E[min(exp(β·(Q' - V)), 100) ·
   log π(a | s)], π a Gaussian with tanh-squashed mean and a state-independent log std, its
   learning rate on a cosine decay over `lr_decay_steps` (the paper's 10⁶ updates).
4. Target critics by EMA (τ_ema).

Rewards are rescaled as the paper does for locomotion: r · 1000 / (max return - min return)
over the training data's target-domain trajectories. A zero-step phase "reward_scale" computes
the factor once, on the device, when training starts (`normalize_rewards=False` turns it off).
`act` returns the policy's mean: deterministic.

Defaults (`Config`): 256-256 MLPs, Adam 3e-4 for actor, critics and value, the actor's lr
cosine-decayed over 10⁶ steps whatever the run's length (as the official code does), γ 0.99,
τ_ema 0.005, expectile τ 0.7, β 3.0, exp-advantage clip 100, rewards normalized.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct
from flax.training.train_state import TrainState

from bosa import nets
from bosa.algos import common
from bosa.algos.api import Phase, Spec
from bosa.data.dataset import TARGET

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0  # the official learner's bounds


@dataclass(frozen=True)
class Config:
    """IQL's MuJoCo-locomotion defaults (paper, appendix; official configs/mujoco_config.py):
    256-256 MLPs, Adam 3e-4 for actor, critics and value, actor lr cosine-decayed over 10⁶
    steps, γ 0.99, τ_ema 0.005, expectile τ 0.7, inverse temperature β 3.0, exp-advantage clip
    100, no dropout, rewards normalized by 1000 / (max - min trajectory return)."""

    actor_lr: float = 3e-4  # actor's initial Adam lr (cosine decay over lr_decay_steps)
    critic_lr: float = 3e-4  # Adam learning rate of the twin critics
    value_lr: float = 3e-4  # Adam learning rate of V
    hidden: tuple[int, ...] = (256, 256)  # hidden widths of actor, each critic and V
    discount: float = 0.99  # γ: discount factor
    tau: float = 0.005  # τ_ema: soft-update rate of the target critics
    expectile: float = 0.7  # τ: the expectile of min_j Q'_j(s, a) that V fits
    temperature: float = 3.0  # β
    max_weight: float = 100.0  # clip of exp(β·advantage)
    lr_decay_steps: int = 1_000_000  # cosine horizon of the actor lr; the official code keeps 10⁶ for any run length
    normalize_rewards: bool = True  # scale rewards by 1000 / target-domain return range


class Value(nn.Module):
    hidden: Sequence[int]

    @nn.compact
    def __call__(self, obs):
        return nets.MLP(self.hidden, 1)(obs)[..., 0]


# --- reward normalization: a zero-step phase whose `finish` measures the return range -------


@struct.dataclass
class RewardScale:
    scale: jax.Array


def trajectory_return_range(data) -> jax.Array:
    """max - min return over the target-domain trajectories of `data` (a trajectory ends at a
    terminal or where the next row does not start at this row's next state, as the official code
    splits them). Source rows are left out: resampled augmentation sources have no trajectories,
    and another domain's returns would rescale the target's rewards."""
    obs, nxt, rewards = data["observations"], data["next_observations"], data["rewards"]
    breaks = jnp.linalg.norm(obs[1:] - nxt[:-1], axis=-1) > 1e-6
    ends = jnp.concatenate([(data["terminals"][:-1] > 0) | breaks, jnp.ones(1, bool)])
    episode = jnp.concatenate([jnp.zeros(1, jnp.int32), jnp.cumsum(ends[:-1], dtype=jnp.int32)])
    n = rewards.shape[0]
    returns = jax.ops.segment_sum(rewards, episode, num_segments=n)
    used = jnp.arange(n) <= episode[-1]
    if "domain" in data:
        is_target = (data["domain"] == TARGET).astype(jnp.int32)
        all_target = jax.ops.segment_min(is_target, episode, num_segments=n) > 0
        used &= jnp.where(is_target.any(), all_target, True)  # no target rows: every trajectory
    return jnp.where(used, returns, -jnp.inf).max() - jnp.where(used, returns, jnp.inf).min()


def pretrain(config: Config):
    def init(key, spec, _):
        return RewardScale(jnp.ones((), jnp.float32))

    def finish(state, data, key):
        spread = trajectory_return_range(data)
        return RewardScale(jnp.where(spread > 0, 1000.0 / spread, 1.0)), {}

    if not config.normalize_rewards:
        return ()
    return (Phase("reward_scale", 0, init, lambda s, b, k: (s, {}), finish=finish),)


# --- the learner ---------------------------------------------------------------------------


@struct.dataclass
class State:
    actor: TrainState
    critic: TrainState  # twin critic: params stacked on a leading axis of 2
    critic_target: object
    value: TrainState
    obs_norm: nets.Normalizer
    reward_scale: jax.Array
    step: jax.Array
    config: Config = struct.field(pytree_node=False)

    def q(self, params, obs, act):
        """Both critics' values, shape [2, batch]."""
        return nets.apply_ensemble(nets.Critic(self.config.hidden), params, self.obs_norm(obs), act)

    def v(self, params, obs):
        return self.value.apply_fn(params, self.obs_norm(obs))


def init(key, spec: Spec, config: Config) -> State:
    k_actor, k_critic, k_value = jax.random.split(key, 3)
    obs, act = jnp.zeros((1, spec.obs_dim)), jnp.zeros((1, spec.act_dim))
    actor, value = nets.GaussianPolicy(spec.act_dim, config.hidden, LOG_STD_MIN, LOG_STD_MAX), Value(config.hidden)
    critic_params = nets.init_ensemble(nets.Critic(config.hidden), k_critic, 2, obs, act)
    schedule = optax.cosine_decay_schedule(config.actor_lr, config.lr_decay_steps)
    scale = spec.pretrained["reward_scale"].scale if config.normalize_rewards else jnp.ones((), jnp.float32)
    return State(
        actor=TrainState.create(apply_fn=actor.apply, params=actor.init(k_actor, obs), tx=optax.adam(schedule)),
        critic=TrainState.create(apply_fn=None, params=critic_params, tx=optax.adam(config.critic_lr)),
        critic_target=critic_params,
        value=TrainState.create(apply_fn=value.apply, params=value.init(k_value, obs), tx=optax.adam(config.value_lr)),
        obs_norm=nets.Normalizer.of(spec.obs_mean, spec.obs_std),
        reward_scale=jnp.asarray(scale, jnp.float32),
        step=jnp.zeros((), jnp.int32),
        config=config,
    )


def expectile_loss(u, expectile: float):
    return jnp.abs(expectile - (u < 0).astype(u.dtype)) * u**2


def value_loss(params, state: State, batch, q_target):
    v = state.v(params, batch["observations"])
    loss = expectile_loss(q_target - v, state.config.expectile).mean()
    return loss, {"value_loss": loss, "v": v.mean()}


def critic_loss(params, state: State, batch, target):
    q = state.q(params, batch["observations"], batch["actions"])
    loss = ((q - target) ** 2).mean(-1).sum()
    return loss, {"critic_loss": loss / 2, "q": q[0].mean()}


def actor_loss(params, state: State, batch, advantage):
    cfg = state.config
    weight = jnp.minimum(jnp.exp(cfg.temperature * advantage), cfg.max_weight)
    mean, log_std = state.actor.apply_fn(params, state.obs_norm(batch["observations"]))
    log_prob = (-0.5 * ((batch["actions"] - mean) / jnp.exp(log_std)) ** 2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
    loss = -(weight * log_prob).mean()
    return loss, {"actor_loss": loss, "adv_weight": weight.mean()}


def update(state: State, batch, key):
    """The official order: V on the target critics, the actor on the new V, Q on the new V, EMA."""
    cfg = state.config
    obs, act = batch["observations"], batch["actions"]
    q_target = state.q(state.critic_target, obs, act).min(0)

    grads, v_metrics = jax.grad(value_loss, has_aux=True)(state.value.params, state, batch, q_target)
    state = state.replace(value=state.value.apply_gradients(grads=grads))

    advantage = q_target - state.v(state.value.params, obs)
    grads, actor_metrics = jax.grad(actor_loss, has_aux=True)(state.actor.params, state, batch, advantage)
    state = state.replace(actor=state.actor.apply_gradients(grads=grads))

    next_v = state.v(state.value.params, batch["next_observations"])
    target = state.reward_scale * batch["rewards"] + cfg.discount * (1.0 - batch["terminals"]) * next_v
    grads, q_metrics = jax.grad(critic_loss, has_aux=True)(state.critic.params, state, batch, target)
    critic = state.critic.apply_gradients(grads=grads)
    state = state.replace(
        critic=critic, critic_target=common.ema(state.critic_target, critic.params, cfg.tau), step=state.step + 1
    )
    return state, {**v_metrics, **actor_metrics, **q_metrics, "reward_scale": state.reward_scale}


def act(state: State, obs):
    mean, _ = state.actor.apply_fn(state.actor.params, state.obs_norm(obs))
    return jnp.clip(mean, -1.0, 1.0)
