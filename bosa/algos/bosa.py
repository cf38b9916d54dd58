"""BOSA: supported policy and value optimization for cross-domain offline RL.

Jinxin Liu, Ziqi Zhang, Zhenyu Wei, Zifeng Zhuang, Yachen Kang, Sibo Gai, Donglin Wang (2023),
"Beyond OOD State Actions: Supported Cross-Domain Offline Reinforcement Learning",
arXiv:2306.12755. Built, as the paper's appendix ("Codebase") says, on SPOT (`spot`), on top of
TD3 (`common`), trained on D_mix = D_target ∪ D_source:

1. Phase "behavior": a CVAE π̂_β_mix(a | s) on D_mix.
2. Phase "transition": an ensemble of 5 CVAEs T̂_target(s' | s, a) on **D_target only**. When
   it ends, every transition of D_mix gets the column `transition_logp` = min over the
   ensemble of the importance-sampled log T̂(s'|s,a) (L samples). The models and the data are
   fixed from here on, so the filter is a fixed property of each row: computed once, stored
   with the run (`columns-transition.npz`), never re-estimated per batch.
3. Supported policy optimization (Eq. 4): max_π E[Q(s,π(s))] s.t. E[log π̂_β(π(s)|s)] > ε_th.
   `policy_term="spot"` (the default) is SPOT's actor loss (`spot.actor_loss`):
       min_π  -E[Q(s,π(s))] / mean|Q| + λ E[ℓ(s, π(s))],
   ℓ SPOT's penalty (`spot.neg_log_behavior`: per-dim mean squared reconstruction + β · mean KL,
   one latent sample), λ fixed per task from SPOT's configs (`spot.LAMBDA`, SPOT's units). The
   paper's grid for λ_policy holds every MuJoCo λ of those configs.
   `policy_term="lagrangian"` reads Eq. 4 through the appendix's "Lagrangian Relaxation":
       max_π min_{λ≥0}  E[Q(s,π(s))] / mean|Q| + λ c,
   λ from λ_policy by projected dual steps λ ← max(0, λ - η c), with log π̂_β the one-sample ELBO
   (`nets.Density.elbo`) and c by `policy_constraint`:
   - "mean" (Eq. 4): c = E[log π̂_β(π(s)|s)] - ε_th.
   - "every_state" (Eq. 3's "for all s"): c = E[min(0, log π̂_β(π(s)|s) - ε_th)] + ξ. Only the
     states under ε_th are pulled back; the slack ξ gives the constraint an interior (Slater's
     condition), so c turns positive and λ falls once the mean shortfall is under ξ.
4. Supported value optimization (Eq. 5):
       E_mix[1[transition_logp > ε'_th] · δ(Q)] + w_cons · B(Q),
   δ the TD3 squared TD error and the value bound B by `value_bound` (both critics, summed):
   - "literal" (Eq. 5 as written): B = E_source[Q(s, a)]. Linear in Q: on the source rows the
     filter cuts, no TD term holds Q up, so nothing bounds it there.
   - "passed": B = E_source[Q(s, a) | the row's TD term is kept], so every row pushed down is
     held by its TD term.
   - "cql": B = E_source[Q(s, π(s)) - Q(s, a)], π the deployed actor (no gradient). CQL's sign:
     the policy's action is pushed down and the data's up, so B is unchanged by a constant added
     to Q and vanishes where π(s) = a: it can rank actions at a source state but not sink Q's
     level. On every source row, Eq. 5's E_source, since the difference, not the rows, bounds it.
   The critic logs Q on the source rows whose TD term is kept and on those cut (`q_passed`, `q_cut`).

Defaults (`Config`; the appendix, "Dataset and Hyper-parameters"): the TD3 base with actor
dropout 0.1; SPOT's policy term with λ per task (0.1 otherwise); exp(ε'_th) = 0.2 (the grid's
strictest); the literal value bound with w_cons = 0.01; an ensemble of 5, L = 10; both CVAEs
750-750, latent 2·dim, β = kl_weight = 0.5, Adam 1e-3, batch 256, 10⁵ steps. The Lagrangian's:
λ_policy = 0.1, η = 1e-3, exp(ε_th) = 0.5 (outside the grid, loose in ELBO units: below), ξ = 0.05
(e.g. 5% of the states one nat under ε_th). The paper's grid: λ_policy and λ_transition ∈ {0.1,
0.01, 0.05, 0.5, 0.12, 0.15, 0.2}; exp(ε_th), exp(ε'_th) ∈ {0.01, 0.1, 0.08, 0.2}; ensemble size
∈ {5, 1}; w_cons ∈ {0, 0.1, 0.01}. λ_transition has no counterpart in the paper's equations, so
the filtered TD term is unweighted, as written. The filter's log-likelihood is in normalized-state
units with SPOT's decoder std sqrt(kl_weight/4), so log T̂ ≤ 0.12 per state dim.

The filter's controls (`filter_by`, `main_columns`) replace the ensemble's choice of source rows
by the true mismatch of each row in the target simulator (`bosa.data.oracle`) or by chance, so a
run says whether the filter keeps the right rows: "oracle" and "random" keep as many as the
ensemble, "oracle-tolerance" those a filter with an exact decoder mean would keep.

Why w_cons = 0.01 and exp(ε'_th) = 0.2, both in the paper's grid: among the grid's weights and
thresholds and the two bounded forms above, they are what the development tasks
(`sweeps/development.toml`) pick; docs/validation.md gives the ledger cells behind the choice.

Units of the Lagrangian: with β = 0.5 and a latent of 2·d (d = dim a), elbo = -4d · ℓ + 0.12d.
So its λ weighs the constraint 4d times (12× on hopper) as much as SPOT's λ weighs ℓ (λ fixed at
SPOT's λ / (4d), `lam_lr=0`, has SPOT's gradient), and log 0.1 = -2.3 is ℓ ≈ 0.22 on hopper.

Ablations (the paper's appendix, "Ablation Study"), each removing exactly one term:
`policy_reg=False` (no policy term), `filter=False` (TD on every D_mix row), `conservation=False`
(no w_cons term), `value_on_target=True` (TD on D_target rows only, no filter). The two that
drop the filter also skip fitting the transition ensemble, which nothing else reads.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from bosa import nets
from bosa.algos import common, spot
from bosa.algos.api import Spec
from bosa.algos.transition_filter import TransitionFilter
from bosa.data import fingerprint, oracle
from bosa.data.dataset import SOURCE, TARGET

POLICY_TERMS = ("spot", "lagrangian")
CONSTRAINTS = ("mean", "every_state")
VALUE_BOUNDS = ("literal", "passed", "cql")
FILTERS = ("learned", "oracle", "oracle-tolerance", "random")  # `main_columns`


@dataclass(frozen=True)
class Config(common.TD3Config):
    """TD3 base of the BOSA table (actor dropout 0.1) plus BOSA's constraints; see module doc."""

    actor_dropout: float = 0.1  # dropout rate of actor and target actor in training
    # supported policy optimization
    policy_term: str = "spot"  # "spot": SPOT's fixed penalty; "lagrangian": dual steps on λ
    lam: float = 0.1  # "spot": SPOT's λ, per task from spot.LAMBDA (`task_defaults`)
    lam_init: float = 0.1  # "lagrangian": λ_policy, λ's starting value
    lam_lr: float = 1e-3  # "lagrangian": η, the dual step size
    policy_threshold: float = math.log(0.5)  # "lagrangian": ε_th (outside the paper's grid: module doc)
    policy_constraint: str = "mean"  # "lagrangian": "mean" (Eq. 4) or "every_state" (Eq. 3)
    policy_slack: float = 0.05  # "every_state": ξ, the mean shortfall under ε_th the constraint allows
    # supported value optimization
    filter_threshold: float = math.log(0.2)  # ε'_th
    filter_by: str = "learned"  # the source rows the filter keeps: the ensemble's, or a control (`main_columns`)
    value_bound: str = "literal"  # B: "literal" (Eq. 5), "passed" or "cql" (module doc)
    conservation_weight: float = 0.01  # w_cons (module doc: why not 0.1)
    ensemble: int = 5  # transition CVAEs T̂_target; the filter takes their min
    filter_samples: int = 10  # L importance samples per row for the filter
    filter_chunk: int = 0  # rows per step of the one-time filter; 0: `transition_filter.auto_filter_chunk()`
    # ablations
    policy_reg: bool = True  # ablation: False drops the supported policy term
    filter: bool = True  # ablation: False keeps the TD term on every D_mix row
    conservation: bool = True  # ablation: False drops the w_cons · B(Q) term
    value_on_target: bool = False  # ablation: True: TD on D_target rows only, no filter
    # the two CVAEs (the paper's appendix, "Dataset and Hyper-parameters": its two CVAE tables)
    vae_steps: int = 100_000  # updates of the behavior CVAE π̂_β_mix
    transition_steps: int = 100_000  # updates of the transition ensemble T̂_target (its cap with a patience)
    transition_holdout: float = 0.0  # fraction of D_target left out of the ensemble's loss, to stop it on
    transition_patience: int = 0  # steps without a 0.01-nat gain in held-out log-likelihood that end its fit; 0: never
    vae_hidden: int = 750  # width of both CVAEs' encoder and decoder layers (two each)
    vae_lr: float = 1e-3  # Adam learning rate of both CVAEs
    vae_batch_size: int = 256  # rows per CVAE update (per member for the ensemble)
    kl_weight: float = 0.5  # β: KL weight of both CVAEs' losses; decoder std sqrt(β/4)


task_defaults = spot.task_defaults  # SPOT's λ per env and quality: one table for both


def pretrain(config: Config):
    cvae = dict(hidden=config.vae_hidden, lr=config.vae_lr, batch_size=config.vae_batch_size, kl_weight=config.kl_weight)
    behavior = common.cvae_phase("behavior", config.vae_steps, x=("observations",), y="actions", **cvae)
    transition = common.cvae_phase(
        "transition", config.transition_steps, x=("observations", "actions"), y="next_observations",
        rows="target", members=config.ensemble, finish=TransitionFilter(config.ensemble, config.filter_samples, config.filter_chunk),
        holdout=config.transition_holdout, patience=config.transition_patience, **cvae,
    )  # fmt: skip
    return (behavior, transition) if uses_filter(config) else (behavior,)


def uses_filter(config: Config) -> bool:
    """Whether the TD loss reads the filter column; when not, the ensemble (~4 h on a CPU) is not fitted."""
    return config.filter and not config.value_on_target


@struct.dataclass
class State:
    td3: common.TD3State
    behavior: nets.Density  # π̂_β_mix, frozen after pre-training
    lam: jax.Array  # λ ≥ 0: SPOT's, fixed, or the Lagrange multiplier


def init(key, spec: Spec, config: Config) -> State:
    for name, allowed in (("policy_term", POLICY_TERMS), ("policy_constraint", CONSTRAINTS), ("value_bound", VALUE_BOUNDS), ("filter_by", FILTERS)):
        if getattr(config, name) not in allowed:
            raise ValueError(f"{name} must be one of {', '.join(allowed)}, got {getattr(config, name)!r}")
    lam = config.lam if config.policy_term == "spot" else config.lam_init
    return State(common.init_td3(key, spec, config), spec.pretrained["behavior"].model, jnp.asarray(lam, jnp.float32))


def _masked_mean(x, mask):
    """Mean of x over its last axis where mask is 1 (0 where mask is empty)."""
    return (x * mask).sum(-1) / jnp.maximum(mask.sum(-1), 1.0)


def passes_filter(batch, config: Config):
    """1[transition_logp > ε'_th], or a control's choice of rows (`main_columns`)."""
    if config.filter_by != "learned":
        return batch["filter_pass"] > 0.5
    return batch["transition_logp"] > config.filter_threshold


def td_weights(batch, config: Config):
    """Per-row weight of the TD error: the supported value optimization's filter."""
    if config.value_on_target:
        return (batch["domain"] == TARGET).astype(jnp.float32)
    return passes_filter(batch, config).astype(jnp.float32) if config.filter else jnp.ones(batch["domain"].shape, jnp.float32)


def main_columns(config: Config, rows, data, env, seed) -> dict:
    """`filter_pass` for the filter's controls, which change only which source rows pass; target
    rows keep the ensemble's verdict:

    - "oracle": the source rows with the smallest true mismatch (`bosa.data.oracle`, in D_mix std
      units), as many as the ensemble passes, so both cut the same share;
    - "oracle-tolerance": the source rows whose mismatch is within the filter's tolerance with an
      exact decoder mean (`oracle.filter_tolerance`): the best any learned filter could do;
    - "random": as many source rows as the ensemble passes, drawn at random (seeded by the run).

    A source row whose state the oracle cannot restore keeps the ensemble's verdict, so "oracle"
    and "learned" differ only on rows whose truth is known."""
    if not uses_filter(config) or config.filter_by == "learned":
        return {}
    passed = np.asarray(rows["transition_logp"]) > config.filter_threshold
    source = data.domain == SOURCE
    if config.filter_by == "random":
        chosen = np.random.default_rng([seed, 0xF17E]).permutation(np.flatnonzero(source))[: passed[source].sum()]
        return {"filter_pass": _rows(len(data), ~source & passed, chosen)}
    truth = oracle.cached(data, env, fingerprint(data))
    mismatch = oracle.squared_mismatch(data, truth, data.normalization()[1])
    known = source & truth.restorable
    keep = ~known & passed
    if config.filter_by == "oracle-tolerance":
        tolerance = oracle.filter_tolerance(data.obs_dim, config.kl_weight, config.filter_threshold)
        return {"filter_pass": _rows(len(data), keep, np.flatnonzero(known & (mismatch <= tolerance)))}
    ranked = np.flatnonzero(known)[np.argsort(mismatch[known], kind="stable")]
    return {"filter_pass": _rows(len(data), keep, ranked[: passed[known].sum()])}


def _rows(n: int, mask: np.ndarray, index: np.ndarray) -> np.ndarray:
    """float32 [n]: 1 where `mask` or at `index`."""
    out = mask.astype(np.float32)
    out[index] = 1.0
    return out


def value_bound(params, td3: common.TD3State, batch, q, kept):
    """B(Q) per critic (`Config.value_bound`, module doc); `kept` marks the rows whose TD term counts."""
    config = td3.config
    is_source = (batch["domain"] == SOURCE).astype(jnp.float32)
    if config.value_bound == "passed":
        return _masked_mean(q, is_source * kept)
    if config.value_bound == "cql":
        pi = jax.lax.stop_gradient(td3.pi(td3.actor.params, batch["observations"]))
        return _masked_mean(td3.q(params, batch["observations"], pi) - q, is_source)
    return _masked_mean(q, is_source)


def critic_loss(params, td3: common.TD3State, batch, target):
    """Supported value optimization: filtered, weighted TD error plus w_cons · B(Q)."""
    config = td3.config
    is_source = (batch["domain"] == SOURCE).astype(jnp.float32)
    w = td_weights(batch, config)
    kept = (w > 0).astype(jnp.float32)
    q = td3.q(params, batch["observations"], batch["actions"])  # [2, B]
    weighted = w * (q - target) ** 2
    bound = config.conservation_weight * value_bound(params, td3, batch, q, kept).sum() if config.conservation else 0.0
    loss = weighted.mean(-1).sum() + bound
    on = lambda mask: jnp.where(mask.sum() > 0, _masked_mean(q[0], mask), jnp.nan)  # NaN: no such row in the batch
    # critic_loss: the TD part alone, averaged over both critics as SPOT's is (comparable runs)
    metrics = {
        "critic_loss": weighted.mean(), "q_target": _masked_mean(q[0], 1.0 - is_source), "q_source": _masked_mean(q[0], is_source),
        "q_passed": on(is_source * kept), "q_cut": on(is_source * (1.0 - kept)),
    }  # fmt: skip
    return loss, metrics


def constraint(log_beta, config: Config):
    """c ≥ 0 is the support constraint (module doc): the batch mean's margin over ε_th ("mean"), or
    the mean shortfall under ε_th plus the slack ξ ("every_state")."""
    if config.policy_constraint == "every_state":
        return jnp.minimum(log_beta - config.policy_threshold, 0.0).mean() + config.policy_slack
    return log_beta.mean() - config.policy_threshold


def actor_loss(params, td3: common.TD3State, batch, key, behavior: nets.Density, lam):
    """Supported policy optimization: SPOT's actor loss, or -Q/mean|Q| - λ·c (`constraint`)."""
    config = td3.config
    lam = lam if config.policy_reg else 0.0
    if config.policy_term == "spot":
        return spot.actor_loss(params, td3, batch, key, behavior, lam)
    k_drop, k_density = jax.random.split(key)
    obs = batch["observations"]
    pi, q, q_term = spot.policy_q(params, td3, obs, k_drop)
    log_beta = behavior.elbo(obs, pi, k_density)
    c = constraint(log_beta, config)
    loss = q_term - lam * c
    shortfall = jnp.minimum(log_beta - config.policy_threshold, 0.0).mean()
    return loss, {"actor_loss": loss, "log_behavior": log_beta.mean(), "policy_shortfall": shortfall, "constraint": c, "q_policy": q.mean()}


def update(state: State, batch, key):
    config = state.td3.config
    actor = lambda params, td3, batch, key: actor_loss(params, td3, batch, key, state.behavior, state.lam)
    td3, metrics = common.td3_update(state.td3, batch, key, actor, critic_loss)
    lam = state.lam
    if config.policy_term == "lagrangian" and config.policy_reg:  # dual step (min over λ ≥ 0 of λ·c) where the actor moved
        c = metrics["constraint"]
        lam = jnp.where(jnp.isfinite(c), jnp.maximum(lam - config.lam_lr * jnp.nan_to_num(c), 0.0), lam)
    metrics = {**metrics, "lam": lam}
    if uses_filter(config):
        is_source = (batch["domain"] == SOURCE).astype(jnp.float32)
        passed = passes_filter(batch, config)
        metrics |= {"pass_source": _masked_mean(passed, is_source), "pass_target": _masked_mean(passed, 1.0 - is_source)}
    return state.replace(td3=td3, lam=lam), metrics


def act(state: State, obs):
    return common.act(state.td3, obs)
