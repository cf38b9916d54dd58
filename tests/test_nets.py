import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from bosa import nets


def test_actor_is_bounded_and_dropout_only_in_training():
    actor = nets.Actor(3, (32, 32), dropout=0.1)
    obs = 10 * jax.random.normal(jax.random.PRNGKey(0), (64, 5))
    params = actor.init(jax.random.PRNGKey(1), obs)
    out = actor.apply(params, obs)
    assert out.shape == (64, 3) and float(jnp.abs(out).max()) <= 1.0
    np.testing.assert_array_equal(out, actor.apply(params, obs))
    trained = actor.apply(params, obs, True, rngs={"dropout": jax.random.PRNGKey(2)})
    assert not np.allclose(out, trained)


@pytest.mark.slow
def test_ensemble_members_are_independent_and_batched():
    critic = nets.Critic((16, 16))
    obs, act = jnp.ones((8, 4)), jnp.zeros((8, 2))
    params = nets.init_ensemble(critic, jax.random.PRNGKey(0), 3, obs, act)
    q = jax.jit(lambda p: nets.apply_ensemble(critic, p, obs, act))(params)
    assert q.shape == (3, 8)
    assert len({float(v) for v in q[:, 0]}) == 3  # different initializations
    for i in range(3):
        member = jax.tree.map(lambda p: p[i], params)
        np.testing.assert_allclose(q[i], jax.jit(critic.apply)(member, obs, act), rtol=1e-6)


def _fit(density, x, y, steps=1500, lr=3e-3):
    tx = optax.adam(lr)

    def step(carry, key):
        params, opt = carry
        k_idx, k_loss = jax.random.split(key)
        idx = jax.random.randint(k_idx, (128,), 0, len(x))
        loss = lambda p: density.replace(params=p).loss(x[idx], y[idx], k_loss).mean()
        updates, opt = tx.update(jax.grad(loss)(params), opt)
        return (optax.apply_updates(params, updates), opt), None

    run = jax.jit(lambda p: jax.lax.scan(step, (p, tx.init(p)), jax.random.split(jax.random.PRNGKey(0), steps))[0][0])
    return density.replace(params=run(density.params))


def _toy(n=2000, seed=0):
    """y = (sin x0, cos x1) + small noise, with x offset and scaled so normalization matters."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-2, 2, (n, 2)).astype(np.float32)
    y = np.stack([np.sin(x[:, 0]), np.cos(x[:, 1])], 1) + 0.05 * rng.normal(size=(n, 2))
    return 5 * x + 3, y.astype(np.float32)


@pytest.mark.slow
def test_cvae_log_likelihood_ranks_in_distribution_above_far_samples():
    x, y = _toy()
    norm_x = nets.Normalizer.of(x.mean(0), x.std(0))
    density = nets.make_density(jax.random.PRNGKey(0), norm_x, nets.Normalizer.identity(2), hidden=64)
    density = _fit(density, jnp.asarray(x), jnp.asarray(y))
    xt, yt = _toy(200, seed=1)
    key = jax.random.PRNGKey(7)
    log_prob = jax.jit(lambda x, y: density.log_prob(x, y, key, samples=20))
    near, far = log_prob(xt, yt), log_prob(xt, yt + 1.0)  # far: off the curve by a clear margin  # off the curve by a clear margin
    assert near.shape == (200,) and bool(jnp.isfinite(near).all())
    assert float(jnp.mean(near[:, None] > far[None, :])) > 0.97  # nearly every pair ranked right
    assert float(near.mean()) > float(far.mean()) + 5


@pytest.mark.slow
def test_elbo_is_an_affine_map_of_the_training_loss_and_a_lower_bound():
    x, y = _toy()
    norm_x = nets.Normalizer.of(x.mean(0), x.std(0))
    density = nets.make_density(jax.random.PRNGKey(0), norm_x, nets.Normalizer.identity(2), hidden=64)
    density = _fit(density, jnp.asarray(x), jnp.asarray(y), steps=500)
    xt, yt = map(jnp.asarray, _toy(500, seed=1))
    key = jax.random.PRNGKey(3)
    d, var = 2, density.kl_weight / 4  # the decoder variance log_prob also uses
    elbo, loss = density.elbo(xt, yt, key), density.loss(xt, yt, key)
    np.testing.assert_allclose(elbo, -d / (2 * var) * loss - d / 2 * np.log(2 * np.pi * var), rtol=1e-4, atol=1e-3)
    elbos = jax.vmap(lambda k: density.elbo(xt, yt, k))(jax.random.split(key, 50)).mean(0)
    iwae = density.log_prob(xt, yt, key, samples=200)
    assert float(elbos.mean()) < float(iwae.mean())  # E[ELBO] ≤ the importance-sampled bound


@pytest.mark.slow
def test_ensemble_density_is_one_vmapped_model():
    x, y = _toy(64)
    norm_x = nets.Normalizer.of(x.mean(0), x.std(0))
    ensemble = nets.make_density(jax.random.PRNGKey(0), norm_x, nets.Normalizer.identity(2), hidden=32, members=4)
    assert jax.tree.leaves(ensemble.params)[0].shape[0] == 4
    key = jax.random.PRNGKey(3)
    log_prob = jax.jit(lambda d: d.log_prob(x, y, key, samples=5))
    together = jax.jit(jax.vmap(log_prob))(ensemble)
    assert together.shape == (4, 64)
    for i in range(4):
        member = jax.tree.map(lambda p: p[i], ensemble)
        np.testing.assert_allclose(together[i], log_prob(member), rtol=1e-5, atol=1e-5)
    assert not np.allclose(together[0], together[1])


@pytest.mark.slow
def test_bounded_cvae_samples_actions_in_the_box():
    norm = nets.Normalizer.identity(3)
    density = nets.make_density(jax.random.PRNGKey(0), norm, nets.Normalizer.identity(2), hidden=16, bounded=True)
    a = density.sample(jnp.ones((10, 3)) * 100, jax.random.PRNGKey(1))
    assert a.shape == (10, 2) and float(jnp.abs(a).max()) <= 1.0


@pytest.mark.slow
def test_nll_of_loss_is_minus_the_elbo_on_the_same_latent():
    x_norm, y_norm = nets.Normalizer.of(jnp.zeros(3), jnp.ones(3)), nets.Normalizer.of(jnp.ones(2), 2 * jnp.ones(2))
    model = nets.make_density(jax.random.PRNGKey(0), x_norm, y_norm, hidden=16)
    x, y = jax.random.normal(jax.random.PRNGKey(1), (64, 3)), jax.random.normal(jax.random.PRNGKey(2), (64, 2))
    key = jax.random.PRNGKey(3)
    np.testing.assert_allclose(model.nll_of_loss(model.loss(x, y, key)), -model.elbo(x, y, key), rtol=1e-5, atol=1e-5)
