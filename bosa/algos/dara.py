"""DARA: a reward-modification wrapper around any base algorithm.

Jinxin Liu, Hongyin Zhang, Donglin Wang (2022), "DARA: Dynamics-Aware Reward Augmentation in
Offline Reinforcement Learning", ICLR 2022, arXiv:2203.06662. Its classifiers are DARC's
(Eysenbach et al. 2021, "Off-Dynamics Reinforcement Learning: Training for Transfer with Domain
Classifiers", arXiv:2006.13916).

1. Phase "dara": two domain classifiers, q_sa(domain | s, a) and q_sas(domain | s, a, s'), trained
   by cross-entropy to tell target rows from source rows (balanced batches: half of each).
   As in DARC (Eysenbach et al. 2021), whose classifiers DARA uses, the (s, a, s') classifier's
   logits are its own network's plus the (s, a) classifier's, and Gaussian noise
   (`classifier_noise`, in normalized units) is added to the inputs while training.
   When the phase ends every row gets the column
       dara_delta = clip(log q_sas(tgt|s,a,s') - log q_sas(src|s,a,s')
                         - log q_sa(tgt|s,a) + log q_sa(src|s,a), -δ, δ)
   (≈ log T_target(s'|s,a) - log T_source(s'|s,a)): computed once, stored with the run.
2. Every later phase of the base algorithm (its own pre-training, e.g. MOPO's reward model,
   and its main phase) sees source rewards r + η · dara_delta; target rewards are unchanged.

Defaults (`Options`): η = 0.1 (the reward-augmentation weight) and δ = 10 (the clip of Δ);
classifiers 256-256, Adam 3e-4, batch 256 (DARC's); input noise 0.1 and 10⁵ classifier steps,
this implementation's choices.

The base is chosen by name (`--algo dara --set base=mopo`; the run records `dara-mopo`) and
resolved lazily through the registry. Its `Config` fields stay top-level `--set` keys: the
wrapper's `Config` is a subclass of the base's with DARA's fields and `base` added. The default
base is BCQ, the first of the paper's DARA* candidates (BCQ, CQL, MOPO: DARA* is the best of
the three with DARA).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import optax
from flax import struct

from bosa import nets
from bosa.algos.api import Algorithm, Phase, Spec
from bosa.data.dataset import SOURCE, TARGET
from bosa.errors import UserError

DEFAULT_BASE = "bcq"
COLUMN = "dara_delta"


@dataclass(frozen=True)
class Options:
    """DARA's own settings (added to the base's `Config`)."""

    base: str = ""  # the wrapped algorithm, fixed by --algo's suffix (read-only)
    eta: float = 0.1  # η
    delta_clip: float = 10.0  # δ
    classifier_hidden: tuple[int, ...] = (256, 256)  # hidden widths of both classifiers
    classifier_lr: float = 3e-4  # Adam learning rate of both classifiers
    classifier_steps: int = 100_000  # updates of the classifiers (phase "dara")
    classifier_batch_size: int = 256  # rows per classifier update, half of them target
    classifier_noise: float = 0.1  # input noise std in training (normalized units)
    classifier_chunk: int = 4096  # rows per step when computing dara_delta once


# --- the two classifiers -------------------------------------------------------------------------


@struct.dataclass
class Classifiers:
    sa: dict
    sas: dict
    obs_norm: nets.Normalizer
    net: nets.MLP = struct.field(pytree_node=False)  # the same architecture for both

    def logits(self, obs, act, nxt, key=None, noise: float = 0.0, params=None):
        """(logits of q_sa, logits of q_sas), each [..., 2] (column TARGET, column SOURCE)."""
        sa_p, sas_p = (self.sa, self.sas) if params is None else params
        x_sa = jnp.concatenate([self.obs_norm(obs), act], -1)
        x_sas = jnp.concatenate([x_sa, self.obs_norm(nxt)], -1)
        if key is not None:
            k_sa, k_sas = jax.random.split(key)
            x_sa = x_sa + noise * jax.random.normal(k_sa, x_sa.shape)
            x_sas = x_sas + noise * jax.random.normal(k_sas, x_sas.shape)
        sa = self.net.apply(sa_p, x_sa)
        return sa, self.net.apply(sas_p, x_sas) + sa

    def delta(self, obs, act, nxt, clip: float):
        sa, sas = (jax.nn.log_softmax(l) for l in self.logits(obs, act, nxt))
        d = (sas[..., TARGET] - sas[..., SOURCE]) - (sa[..., TARGET] - sa[..., SOURCE])
        return jnp.clip(d, -clip, clip)


@struct.dataclass
class ClassifierState:
    model: Classifiers
    opt_state: object
    step: jax.Array


def classifier_phase(config: Options) -> Phase:
    tx = optax.adam(config.classifier_lr)
    net = nets.MLP(config.classifier_hidden, 2)

    def init(key, spec: Spec, _config):
        k_sa, k_sas = jax.random.split(key)
        sa = net.init(k_sa, jnp.zeros((1, spec.obs_dim + spec.act_dim)))
        sas = net.init(k_sas, jnp.zeros((1, 2 * spec.obs_dim + spec.act_dim)))
        model = Classifiers(sa, sas, nets.Normalizer.of(spec.obs_mean, spec.obs_std), net)
        return ClassifierState(model, tx.init((sa, sas)), jnp.zeros((), jnp.int32))

    def loss_fn(params, model: Classifiers, batch, key):
        sa, sas = model.logits(batch["observations"], batch["actions"], batch["next_observations"], key, config.classifier_noise, params)
        label = jax.nn.one_hot(batch["domain"], 2)
        ce = lambda logits: -(label * jax.nn.log_softmax(logits)).sum(-1).mean()
        correct = lambda logits: (logits.argmax(-1) == batch["domain"]).mean()
        return ce(sa) + ce(sas), {"sa_loss": ce(sa), "sas_loss": ce(sas), "sa_accuracy": correct(sa), "sas_accuracy": correct(sas)}

    def update(state: ClassifierState, batch, key):
        params = (state.model.sa, state.model.sas)
        grads, metrics = jax.grad(loss_fn, has_aux=True)(params, state.model, batch, key)
        updates, opt_state = tx.update(grads, state.opt_state)
        sa, sas = optax.apply_updates(params, updates)
        return ClassifierState(state.model.replace(sa=sa, sas=sas), opt_state, state.step + 1), metrics

    def finish(state: ClassifierState, data, key):
        n, chunk = data["observations"].shape[0], config.classifier_chunk
        pad = -n % chunk
        cols = [jnp.pad(data[k], ((0, pad), (0, 0))).reshape(-1, chunk, data[k].shape[-1]) for k in ("observations", "actions", "next_observations")]
        delta = jax.lax.map(lambda c: state.model.delta(*c, config.delta_clip), cols)
        return state, {COLUMN: delta.reshape(-1)[:n]}

    return Phase("dara", config.classifier_steps, init, update, config.classifier_batch_size, "all", target_ratio=0.5, finish=finish)


# --- the wrapper ---------------------------------------------------------------------------------


def augment(batch: dict, config: Options) -> dict:
    """Source rewards r + η·Δ; target rows unchanged."""
    is_source = (batch["domain"] == SOURCE).astype(jnp.float32)
    return {**batch, "rewards": batch["rewards"] + config.eta * is_source * batch[COLUMN]}


@struct.dataclass
class State:
    """The base algorithm's state, with the wrapper's config (for η in `update`)."""

    base: object
    config: object = struct.field(pytree_node=False)


def wrap(base: Algorithm) -> Algorithm:
    """DARA around `base`: the classifiers' phase, then the base's phases on augmented rewards."""
    if base.schedule is not None:
        raise UserError(f"dara cannot wrap '{base.name}', which rearranges the main phase")
    clash = {f.name for f in dataclasses.fields(Options)} & {f.name for f in dataclasses.fields(base.Config)}
    if clash:
        raise ValueError(f"{base.name}'s Config already has DARA's fields {sorted(clash)}")
    Config = dataclasses.make_dataclass(
        "Config", [("base", str, dataclasses.field(default=base.name))], bases=(Options, base.Config), frozen=True,
        namespace={"__module__": __name__},
    )
    Config.__doc__ = f"DARA's `Options` added to {base.name}'s Config."

    def check(config):
        if config.base != base.name:
            raise UserError(f"this DARA wraps '{base.name}', not base={config.base}; use --algo dara --set base={config.base}")

    def with_rewards(update, config):
        return lambda state, batch, key: update(state, augment(batch, config), key)

    def pretrain(config):
        check(config)
        def augmented(p):  # the base's own phases (e.g. MOPO's dynamics) see the modified rewards, finish included
            finish = None if p.finish is None else (lambda s, d, k, f=p.finish: f(s, augment(d, config), k))
            return dataclasses.replace(p, update=with_rewards(p.update, config), finish=finish)

        phases = tuple(augmented(p) for p in base.pretrain(config))
        return (classifier_phase(config), *phases)

    def init(key, spec, config):
        check(config)
        return State(base.init(key, spec, config), config)

    def update(state: State, batch, key):
        inner, metrics = base.update(state.base, augment(batch, state.config), key)
        is_source = batch["domain"] == SOURCE
        bonus = jnp.where(is_source, state.config.eta * batch[COLUMN], 0.0).sum() / jnp.maximum(is_source.sum(), 1)
        return state.replace(base=inner), {**metrics, "dara_bonus_source": bonus}

    def act(state: State, obs):
        return base.act(state.base, obs)

    return base.replace(name=f"dara-{base.name}", Config=Config, init=init, update=update, act=act, pretrain=pretrain)
