"""BOSA (Liu, Zhang et al., "Beyond OOD State Actions: Supported Cross-Domain Offline RL").

Two support constraints on top of TD3, trained on D_mix = D_target ∪ D_source:

1. Phase "behavior": a CVAE π̂_β_mix(a | s) on D_mix.
2. Phase "transition": an ensemble of 5 CVAEs T̂_target(s' | s, a) on **D_target only**. When
   it ends, every transition of D_mix gets the column `transition_logp` = min over the
   ensemble of the importance-sampled log T̂(s'|s,a) (L samples). The models and the data are
   fixed from here on, so the filter is a fixed property of each row: computed once, stored
   with the run (`columns-transition.npz`), never re-estimated per batch.
3. Supported policy optimization (Lagrangian relaxation):
       max_π min_{λ≥0}  E[Q(s,π(s))] / mean|Q| + λ (E[log π̂_β(π(s)|s)] - ε_th),
   λ by projected dual gradient steps. log π̂_β is the CVAE's one-sample Gaussian ELBO
   (`nets.Density.elbo`: SPOT's penalty, in log-density units), so ε_th = log exp(ε_th).
4. Supported value optimization:
       E_mix[δ(Q) · w · 1[transition_logp > ε'_th]] + w_cons · E_source[Q(s, a)],
   δ the TD3 squared TD error, w = 1 on target rows and `transition_weight` on source rows.

The paper's grid (appendix, "Hyper-parameters of our BOSA training"): λ_policy and
λ_transition ∈ {0.1, 0.01, 0.05, 0.5, 0.12, 0.15, 0.2}; exp(ε_th), exp(ε'_th) ∈ {0.01, 0.1,
0.08, 0.2}; ensemble size ∈ {5, 1}. λ_transition has no counterpart in the paper's equations:
here it weights the filtered TD term on source rows (default 1, i.e. the equation as written).
Our defaults: λ_policy = 0.1 as λ's initial value, exp(ε'_th) = 0.2 (the grid's strictest),
ensemble 5, w_cons = 0.1, and exp(ε_th) = 0.5, outside the grid: in our units (below) the grid's
thresholds let the dual step take the policy 4 to 10 times further from the behavior's modes than
SPOT's penalty keeps it, and on hopper-mass every batch-mean run at 0.1 failed (docs/validation.md). The paper
does not say in which units its log π̂_β is taken. The filter's log-likelihood is in
normalized-state units with SPOT's decoder std sqrt(kl_weight/4), so log T̂ ≤ 0.12 per state dim.

Units, for comparing with SPOT: with β = kl_weight = 0.5 and a latent of 2·d (d = dim a),
elbo = -4d · loss + 0.12d, where `loss` (MSE + β·KL, per-dim means) is SPOT's penalty. So a fixed
λ here weighs the constraint 4d times (12× on hopper) as much as SPOT's λ does, and the threshold
log 0.1 = -2.3 corresponds to SPOT's loss ≈ 0.22 on hopper. `lam_lr=0` keeps λ at λ_policy;
`lam_lr=0, lam_init=0.008333` is SPOT's fixed penalty (its λ / (4·dim A) on hopper and walker2d).

Ablations (the paper's appendix), each removing exactly one term:
`policy_reg=False` (no λ term), `filter=False` (TD on every D_mix row), `conservation=False`
(no w_cons term), `value_on_target=True` (TD on D_target rows only, no filter). The two that
drop the filter also skip fitting the transition ensemble, which nothing else reads.

Options that are not the paper's objective, each built to test a failure the validation found
(docs/validation.md holds the runs; none yet matches SPOT on the mix on both of its tasks):
- `keep_falls=K`: the last K rows of every source trajectory that ends in a fall pass the filter.
  On walker2d's joint-noise source the filter cuts 99.5% of the falls, so the critic never learns
  from the source what falling costs.
- `policy_constraint="every_state"`: the constraint at every state, as the paper's Eq. 3
  ((s, π(s)) ∈ D_mix for all s) asks, instead of on the batch mean (its Eq. 4, the default
  "mean"): λ weighs the mean shortfall E[min(0, log π̂_β(π(s)|s) - ε_th)], 0 only when no state is
  below ε_th, so support at most states cannot make up for leaving it at a few. Where the data's
  own actions fail ε_th at some states (3% on walker2d's mix at log 0.1) λ never stops rising.
  Every constraint logs `policy_shortfall` (that mean shortfall) beside `log_behavior` (the mean).
- `policy_constraint="like_data"`: every_state's shortfall minus the data's own actions' on the
  same batch and ELBO draw, a bar the behavior meets.
- `filter_target=False`: target rows pass whatever the ensemble says. They come from the target
  dynamics by construction, so the filter can only be wrong there. On walker2d (seed 0, session 25)
  a 20k-step ensemble cut 1.5% of the target rows and 29 of its 177 falls, SPEC's 10⁵-step one 0.1% and 5.
- `constrain_deployed=True`: the constraint on π with dropout off, as deployed and as the data's
  actions are (the Q term keeps the training-mode actor either way).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
from flax import struct

from bosa import nets
from bosa.algos import common
from bosa.algos.api import Spec
from bosa.algos.transition_filter import TransitionFilter
from bosa.data.dataset import SOURCE, TARGET


@dataclass(frozen=True)
class Config(common.TD3Config):
    """TD3 base of the BOSA table (actor dropout 0.1) plus BOSA's constraints; see module doc."""

    actor_dropout: float = 0.1
    # supported policy optimization
    lam_init: float = 0.1  # λ_policy: λ's starting value
    lam_lr: float = 1e-3  # dual step size of λ
    policy_threshold: float = math.log(0.5)  # ε_th (outside the paper's grid: module doc)
    policy_constraint: str = "mean"  # "mean": E[log π̂_β] ≥ ε_th (Eq. 4); "every_state": log π̂_β ≥ ε_th at each state (Eq. 3); "like_data": module doc
    constrain_deployed: bool = False  # the constraint on π with dropout off (as deployed), not the training-mode π: module doc
    # supported value optimization
    filter_threshold: float = math.log(0.2)  # ε'_th
    transition_weight: float = 1.0  # λ_transition: weight of the filtered TD term on source rows
    conservation_weight: float = 0.1  # w_cons
    keep_falls: int = 0  # a source fall's last this-many rows pass the filter (0: the paper's filter; module doc)
    filter_target: bool = True  # the filter judges target rows too (the paper's D_mix); False: they always pass (module doc)
    ensemble: int = 5
    filter_samples: int = 10  # L importance samples per row for the filter
    filter_chunk: int = 0  # rows per step of the one-time filter; 0: `transition_filter.auto_filter_chunk()`
    # ablations
    policy_reg: bool = True
    filter: bool = True
    conservation: bool = True
    value_on_target: bool = False
    # the two CVAEs (SPEC §5)
    vae_steps: int = 100_000
    transition_steps: int = 100_000
    vae_hidden: int = 750
    vae_lr: float = 1e-3
    vae_batch_size: int = 256
    kl_weight: float = 0.5


def pretrain(config: Config):
    cvae = dict(hidden=config.vae_hidden, lr=config.vae_lr, batch_size=config.vae_batch_size, kl_weight=config.kl_weight)
    behavior = common.cvae_phase("behavior", config.vae_steps, x=("observations",), y="actions", **cvae)
    transition = common.cvae_phase(
        "transition", config.transition_steps, x=("observations", "actions"), y="next_observations",
        rows="target", members=config.ensemble, finish=TransitionFilter(config.ensemble, config.filter_samples, config.filter_chunk), **cvae,
    )  # fmt: skip
    return (behavior, transition) if uses_filter(config) else (behavior,)


def uses_filter(config: Config) -> bool:
    """Whether the TD loss reads the filter column; when not, the ensemble (~4 h on a CPU) is not fitted."""
    return config.filter and not config.value_on_target


CONSTRAINTS = ("mean", "every_state", "like_data")


@struct.dataclass
class State:
    td3: common.TD3State
    behavior: nets.Density  # π̂_β_mix, frozen after pre-training
    lam: jax.Array  # the Lagrange multiplier λ ≥ 0


def init(key, spec: Spec, config: Config) -> State:
    if config.policy_constraint not in CONSTRAINTS:
        raise ValueError(f"policy_constraint must be one of {', '.join(CONSTRAINTS)}, got {config.policy_constraint!r}")
    td3 = common.init_td3(key, spec, config)
    return State(td3, spec.pretrained["behavior"].model, jnp.asarray(config.lam_init, jnp.float32))


def _masked_mean(x, mask):
    return (x * mask).sum() / jnp.maximum(mask.sum(), 1.0)


def columns(config: Config, data) -> dict:
    """`steps_before_fall` for `keep_falls` (`Dataset.steps_before_fall`)."""
    return {"steps_before_fall": data.steps_before_fall()} if config.keep_falls and uses_filter(config) else {}


def passes_filter(batch, config: Config):
    """1[transition_logp > ε'_th], or a source row at most `keep_falls - 1` steps before a fall,
    or (with `filter_target=False`) a target row."""
    passed = batch["transition_logp"] > config.filter_threshold
    if not config.filter_target:
        passed |= batch["domain"] == TARGET
    if config.keep_falls:
        to_fall = batch["steps_before_fall"]
        passed |= (batch["domain"] == SOURCE) & (to_fall >= 0) & (to_fall < config.keep_falls)
    return passed


def td_weights(batch, config: Config):
    """Per-row weight of the TD error: the supported value optimization's filter and λ_transition."""
    is_target = (batch["domain"] == TARGET).astype(jnp.float32)
    if config.value_on_target:
        return is_target
    weight = is_target + config.transition_weight * (1.0 - is_target)
    return weight * passes_filter(batch, config) if config.filter else weight


def critic_loss(params, td3: common.TD3State, batch, target):
    """Supported value optimization: filtered, weighted TD error plus w_cons · E_source[Q]."""
    config = td3.config
    is_source = (batch["domain"] == SOURCE).astype(jnp.float32)
    q = td3.q(params, batch["observations"], batch["actions"])  # [2, B]
    weighted = td_weights(batch, config) * (q - target) ** 2
    conservation = jax.vmap(lambda qi: _masked_mean(qi, is_source))(q).sum()
    loss = weighted.mean(-1).sum() + (config.conservation_weight * conservation if config.conservation else 0.0)
    # critic_loss: the TD part alone, averaged over both critics as SPOT's is (comparable runs)
    metrics = {"critic_loss": weighted.mean(), "q_target": _masked_mean(q[0], 1.0 - is_source), "q_source": _masked_mean(q[0], is_source)}
    return loss, metrics


def shortfall(log_beta, config: Config):
    """Mean shortfall under ε_th, E[min(0, log π̂_β - ε_th)]: 0 only when no state is below it."""
    return jnp.minimum(log_beta - config.policy_threshold, 0.0).mean()


def constraint(config: Config, metrics):
    """c ≥ 0 is the support constraint: E[log π̂_β(π(s)|s)] - ε_th for "mean" (the paper's Eq. 4);
    the mean shortfall for "every_state" (Eq. 3's "for all s": only states below the threshold are
    pulled back, and c = 0 only when none is); for "like_data", the policy's mean shortfall minus
    the data's own actions' on the same batch and ELBO draw (no worse than the behavior). π is the
    training-mode actor's, or the deployed one's with `constrain_deployed`."""
    log_beta, short = ("deployed_log_behavior", "deployed_shortfall") if config.constrain_deployed else ("log_behavior", "policy_shortfall")
    if config.policy_constraint == "every_state":
        return metrics[short]
    if config.policy_constraint == "like_data":
        return metrics[short] - metrics["data_shortfall"]
    return metrics[log_beta] - config.policy_threshold


def actor_loss(params, td3: common.TD3State, batch, key, behavior: nets.Density, lam):
    """Supported policy optimization: -Q/mean|Q| - λ·c (`constraint`)."""
    config = td3.config
    k_drop, k_density = jax.random.split(key)
    obs = batch["observations"]
    pi = td3.pi(params, obs, k_drop)
    q = td3.q1(td3.critic.params, obs, pi)
    q_term = -q.mean() / jax.lax.stop_gradient(abs(q).mean())
    log_beta = behavior.elbo(obs, pi, k_density)
    metrics = {"log_behavior": log_beta.mean(), "policy_shortfall": shortfall(log_beta, config), "q_policy": q.mean()}
    if config.constrain_deployed:  # dropout off, as deployed and as the data's actions are
        log_deployed = behavior.elbo(obs, td3.pi(params, obs), k_density)
        metrics |= {"deployed_log_behavior": log_deployed.mean(), "deployed_shortfall": shortfall(log_deployed, config)}
    if config.policy_constraint == "like_data":
        metrics["data_shortfall"] = shortfall(behavior.elbo(obs, batch["actions"], k_density), config)
    loss = q_term - (lam * constraint(config, metrics) if config.policy_reg else 0.0)
    return loss, {"actor_loss": loss, **metrics}


def update(state: State, batch, key):
    config = state.td3.config
    actor = lambda params, td3, batch, key: actor_loss(params, td3, batch, key, state.behavior, state.lam)
    td3, metrics = common.td3_update(state.td3, batch, key, actor, critic_loss)
    # Dual step on λ (min over λ ≥ 0 of λ·c), on the steps where the actor moved.
    c = constraint(config, metrics)
    step = config.lam_lr * jnp.nan_to_num(c)
    lam = jnp.where(jnp.isfinite(c) & config.policy_reg, jnp.maximum(state.lam - step, 0.0), state.lam)
    metrics = {**metrics, "lam": lam}
    if uses_filter(config):
        is_source = (batch["domain"] == SOURCE).astype(jnp.float32)
        passed = passes_filter(batch, config)
        metrics |= {"pass_source": _masked_mean(passed, is_source), "pass_target": _masked_mean(passed, 1.0 - is_source)}
    return state.replace(td3=td3, lam=lam), metrics


def act(state: State, obs):
    return common.act(state.td3, obs)
