"""Networks: MLPs, the TD3 actor and critic, ensembles, and the CVAE density model.

An *ensemble* is a pytree of parameters with a leading member axis, built and
applied with `jax.vmap` (`init_ensemble`, `apply_ensemble`): the members run
as one batched computation, never a Python loop. The twin critic is an
ensemble of two critics; BOSA's transition models are an ensemble of CVAEs.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
from flax import struct


class MLP(nn.Module):
    """ReLU MLP; `dropout` after each hidden activation when `train` (and a 'dropout' rng) is given."""

    hidden: Sequence[int]
    out: int
    dropout: float = 0.0

    @nn.compact
    def __call__(self, x, train: bool = False):
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
            if self.dropout > 0:
                x = nn.Dropout(self.dropout, deterministic=not train)(x)
        return nn.Dense(self.out)(x)


class GaussianPolicy(nn.Module):
    """obs -> (tanh(MLP(obs)), log std) of a diagonal Gaussian over actions, the log std one learned
    vector clipped to [log_std_min, log_std_max] rather than a function of the state: fitted per
    state, it collapses onto the single action a dataset holds for most states (IQL's actor, MABE's
    behavioral prior)."""

    act_dim: int
    hidden: Sequence[int] = (256, 256)
    log_std_min: float = -5.0
    log_std_max: float = 2.0

    @nn.compact
    def __call__(self, obs):
        mean = jnp.tanh(MLP(self.hidden, self.act_dim)(obs))
        log_std = self.param("log_std", nn.initializers.zeros, (self.act_dim,))
        return mean, jnp.clip(log_std, self.log_std_min, self.log_std_max)


class Actor(nn.Module):
    """Deterministic policy obs -> tanh action in [-1, 1] (every base env's action box)."""

    act_dim: int
    hidden: Sequence[int] = (256, 256)
    dropout: float = 0.0

    @nn.compact
    def __call__(self, obs, train: bool = False):
        return jnp.tanh(MLP(self.hidden, self.act_dim, self.dropout)(obs, train))


class Critic(nn.Module):
    """Q(s, a) -> scalar per row."""

    hidden: Sequence[int] = (256, 256)

    @nn.compact
    def __call__(self, obs, act):
        return MLP(self.hidden, 1)(jnp.concatenate([obs, act], -1))[..., 0]


def init_ensemble(module: nn.Module, key, members: int, *args):
    """Independent parameters for `members` copies of `module`, stacked on axis 0."""
    return jax.vmap(lambda k: module.init(k, *args))(jax.random.split(key, members))


def apply_ensemble(module: nn.Module, params, *args, **kwargs):
    """Every member on the same inputs: outputs stacked on axis 0, one batched computation."""
    return jax.vmap(lambda p: module.apply(p, *args, **kwargs))(params)


@struct.dataclass
class Normalizer:
    """x -> (x - mean) / std, stored with the model so it is applied to raw inputs."""

    mean: jax.Array
    std: jax.Array

    def __call__(self, x):
        return (x - self.mean) / self.std

    @classmethod
    def identity(cls, dim: int) -> Normalizer:
        return cls(jnp.zeros(dim, jnp.float32), jnp.ones(dim, jnp.float32))

    @classmethod
    def of(cls, mean, std) -> Normalizer:
        return cls(jnp.asarray(mean, jnp.float32), jnp.asarray(std, jnp.float32))

    @classmethod
    def concat(cls, *parts: Normalizer) -> Normalizer:
        return cls(jnp.concatenate([p.mean for p in parts]), jnp.concatenate([p.std for p in parts]))


class CVAE(nn.Module):
    """Conditional VAE for p(y | x) (the paper's appendix, "CVAE Implementation"): encoder
    q(z | x, y), decoder p(y | x, z), prior N(0, I).

    Encoder (x, y) -> 750 -> 750 -> (mean, log std) and decoder (x, z) -> 750 -> 750 -> y, as in
    SPOT/BCQ; `bounded` squashes the decoder output with tanh (for actions in [-1, 1]).
    """

    y_dim: int
    latent_dim: int
    hidden: int = 750
    bounded: bool = False

    def setup(self):
        self.encoder = MLP((self.hidden, self.hidden), 2 * self.latent_dim)
        self.decoder = MLP((self.hidden, self.hidden), self.y_dim)

    def encode(self, x, y):
        mean, log_std = jnp.split(self.encoder(jnp.concatenate([x, y], -1)), 2, -1)
        return mean, jnp.exp(jnp.clip(log_std, -4.0, 15.0))  # SPOT's clamp

    def decode(self, x, z):
        y = self.decoder(jnp.concatenate([x, z], -1))
        return jnp.tanh(y) if self.bounded else y

    def __call__(self, x, y):
        mean, _ = self.encode(x, y)
        return self.decode(x, mean)


_LOG_2PI = math.log(2 * math.pi)


def _normal_log_prob(x, mean, std):
    return -0.5 * ((x - mean) / std) ** 2 - jnp.log(std) - 0.5 * _LOG_2PI


@struct.dataclass
class Density:
    """A CVAE density model p(y | x): parameters plus the normalization of x and y.

    Losses and log-likelihoods are in normalized-y units (no Jacobian term), as in SPOT, where
    the CVAE sees normalized states. A stack of `Density` along axis 0 (`make_density(...,
    members=n)`) is an ensemble: `jax.vmap` over it.
    """

    params: Any
    x_norm: Normalizer
    y_norm: Normalizer
    net: CVAE = struct.field(pytree_node=False)
    kl_weight: float = struct.field(pytree_node=False, default=0.5)

    def _reconstruct(self, x, y, key):
        """(normalized y, its one-sample reconstruction, KL(q(z|x,y) || N(0, I)) per latent dim)."""
        x, y = self.x_norm(x), self.y_norm(y)
        mean, std = self.net.apply(self.params, x, y, method=CVAE.encode)
        z = mean + std * jax.random.normal(key, mean.shape)
        kl = -0.5 * (1 + 2 * jnp.log(std) - mean**2 - std**2)
        return y, self.net.apply(self.params, x, z, method=CVAE.decode), kl

    def loss(self, x, y, key):
        """Per-row negative ELBO as SPOT/BCQ train it: mean squared reconstruction + kl_weight * KL
        (both averaged over their dims)."""
        y, recon, kl = self._reconstruct(x, y, key)
        return ((recon - y) ** 2).mean(-1) + self.kl_weight * kl.mean(-1)

    def elbo(self, x, y, key):
        """One-sample ELBO ≤ log p(y | x): log N(y; ŷ, kl_weight/4) - KL, with SPOT's decoder std
        sqrt(kl_weight / 4) (the one `log_prob` uses). With the latent of 2·dim(y), this is an
        affine map of `loss` (the same cost, in log-density units, where thresholds such as BOSA's
        exp(ε_th) ∈ {0.01, 0.1, 0.08, 0.2} live)."""
        y, recon, kl = self._reconstruct(x, y, key)
        return _normal_log_prob(y, recon, math.sqrt(self.kl_weight / 4)).sum(-1) - kl.sum(-1)

    def nll_of_loss(self, loss):
        """-`elbo` in nats per row from the value of `loss` (affine in each other with the default
        latent of 2·dim(y)), e.g. to report a held-out loss in the units of BOSA's thresholds."""
        dim = self.net.y_dim
        assert self.net.latent_dim == 2 * dim, "loss and ELBO are affine only with a latent of 2·dim(y)"
        return 2 * dim / self.kl_weight * loss + 0.5 * dim * math.log(2 * math.pi * self.kl_weight / 4)

    def log_prob(self, x, y, key, samples: int = 10, decoder_std: float | None = None):
        """Importance-sampled log p(y | x) with `samples` latents per row, decoded in one pass.

        log p ≈ logsumexp_l [log p(y|x,z_l) + log p(z_l) - log q(z_l|x,y)] - log L, z_l ~ q, with
        a fixed decoder std (SPOT's sqrt(kl_weight / 4) by default).
        """
        std_dec = math.sqrt(self.kl_weight / 4) if decoder_std is None else decoder_std
        x, y = self.x_norm(x), self.y_norm(y)
        mean, std = self.net.apply(self.params, x, y, method=CVAE.encode)
        eps = jax.random.normal(key, (samples, *mean.shape))
        z = mean + std * eps  # [L, B, latent]
        recon = self.net.apply(self.params, jnp.broadcast_to(x, (samples, *x.shape)), z, method=CVAE.decode)
        log_pyz = _normal_log_prob(y, recon, std_dec).sum(-1)
        log_pz = _normal_log_prob(z, 0.0, 1.0).sum(-1)
        log_qz = (-0.5 * eps**2 - jnp.log(std) - 0.5 * _LOG_2PI).sum(-1)
        return jax.nn.logsumexp(log_pyz + log_pz - log_qz, axis=0) - math.log(samples)

    def sample(self, x, key, clip: float = 0.5):
        """y ~ p(y | x) in raw units, with the latent clipped to [-clip, clip] as BCQ/SPOT decode."""
        z = jnp.clip(jax.random.normal(key, (*x.shape[:-1], self.net.latent_dim)), -clip, clip)
        y = self.net.apply(self.params, self.x_norm(x), z, method=CVAE.decode)
        return y * self.y_norm.std + self.y_norm.mean


def make_density(
    key,
    x_norm: Normalizer,
    y_norm: Normalizer,
    hidden: int = 750,
    latent_dim: int | None = None,
    bounded: bool = False,
    kl_weight: float = 0.5,
    members: int | None = None,
) -> Density:
    """A fresh CVAE density for (x, y) of the normalizers' dims; latent 2·dim(y) by default.

    With `members`, an ensemble: every leaf gets a leading axis of that size.
    """
    x_dim, y_dim = x_norm.mean.shape[-1], y_norm.mean.shape[-1]
    net = CVAE(y_dim, latent_dim or 2 * y_dim, hidden, bounded)

    def one(k):
        params = net.init(k, jnp.zeros((1, x_dim)), jnp.zeros((1, y_dim)))
        return Density(params, x_norm, y_norm, net, kl_weight)

    if members is None:
        return jax.jit(one)(key)
    return jax.jit(jax.vmap(one))(jax.random.split(key, members))
