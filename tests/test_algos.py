import jax
import numpy as np
import pytest

from bosa import algos, engine
from bosa.data import mix
from bosa.algos import api, common, spot
from bosa.errors import UserError
from hopper_controller import rollouts

RANDOM_SCORE = 1.5  # normalized score of uniform random actions in hopper (about 25 steps)


@pytest.fixture(scope="module")
def hopper_data():
    return rollouts(5000, noise=0.1, seed=0)


def test_registry():
    assert {"bc", "td3bc", "spot"} <= set(algos.NAMES)
    assert algos.get("spot").pretrain(spot.Config())[0].name == "behavior"
    with pytest.raises(UserError, match="unknown algorithm"):
        algos.get("nope")


@pytest.mark.slow
def test_td3_updates_actor_and_targets_every_policy_delay_steps(hopper_data):
    algo = algos.get("td3bc")
    config = algo.Config(hidden=(16, 16))
    spec = engine.make_spec(mix(hopper_data))
    state = algo.init(jax.random.PRNGKey(0), spec, config)
    batch = {k: v[:32] for k, v in engine.device_data(mix(hopper_data)).items()}
    update = jax.jit(algo.update)
    same = lambda a, b: all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))

    s1, m1 = update(state, batch, jax.random.PRNGKey(1))
    assert not same(s1.critic.params, state.critic.params)
    assert same(s1.actor.params, state.actor.params) and same(s1.critic_target, state.critic_target)
    assert np.isnan(m1["actor_loss"]) and np.isnan(m1["q_policy"]) and np.isfinite(m1["critic_loss"])
    s2, m2 = update(s1, batch, jax.random.PRNGKey(2))
    assert not same(s2.actor.params, s1.actor.params) and not same(s2.critic_target, s1.critic_target)
    assert np.isfinite(m2["actor_loss"])
    # q_policy: Q1 after this step's critic update at the actor's actions before its own
    pi = s1.pi(s1.actor.params, batch["observations"])  # TD3+BC's actor has no dropout
    np.testing.assert_allclose(m2["q_policy"], s2.q1(s2.critic.params, batch["observations"], pi).mean(), rtol=1e-5)
    # targets moved by an EMA with rate tau toward the online critic
    t0, t2, online = (jax.tree.leaves(x)[0] for x in (state.critic_target, s2.critic_target, s2.critic.params))
    np.testing.assert_allclose(t2, (1 - config.tau) * t0 + config.tau * online, rtol=1e-5, atol=1e-7)


@pytest.mark.slow
def test_the_target_actor_keeps_dropout_on_as_in_spots_code(hopper_data):
    spec = engine.make_spec(mix(hopper_data))
    batch = {k: v[:64] for k, v in engine.device_data(mix(hopper_data)).items()}
    targets = {}
    for dropout in (0.0, 0.5):
        config = spot.Config(hidden=(16, 16), policy_noise=0.0, actor_dropout=dropout)  # no smoothing noise
        state = common.init_td3(jax.random.PRNGKey(0), spec, config)
        targets[dropout] = [np.asarray(common.td_target(state, batch, jax.random.PRNGKey(k))) for k in (1, 2)]
    np.testing.assert_array_equal(*targets[0.0])  # without dropout the target is deterministic
    assert not np.allclose(*targets[0.5])  # with it, each key drops other units of the target actor


def test_spot_lambda_per_task_and_overrides():
    algo = algos.get("spot")
    assert engine.resolve(algo, env="hopper-mass", quality="medium-expert")[0].lam == 0.2
    assert engine.resolve(algo, env="halfcheetah", quality="medium")[0].lam == 0.05
    assert engine.resolve(algo, ["lam=0.7"], env="walker2d", quality="medium")[0].lam == 0.7
    assert engine.resolve(algo)[0].lam == spot.Config().lam


def _score(tmp_path, name, data, sets):
    algo = algos.get(name)
    config, train_cfg = engine.resolve(algo, sets, env="hopper", quality="medium")
    engine.train(algo, data, "hopper", tmp_path / name, config, train_cfg, seed=0)
    return float(np.loadtxt(tmp_path / name / "evals.csv", delimiter=",", skiprows=1, usecols=3, ndmin=1)[-1])


TINY = ["hidden=64,64", "chunk=2000", "eval_episodes=3"]


@pytest.mark.slow
def test_td3bc_learns_from_a_known_good_policy(tmp_path, hopper_data):
    score = _score(tmp_path, "td3bc", hopper_data, [*TINY, "steps=10000", "eval_every=10000"])
    assert score > 10 * RANDOM_SCORE, score  # the controller itself scores about 33


@pytest.mark.slow
def test_spot_learns_from_a_known_good_policy(tmp_path, hopper_data):
    # SPOT's hopper-medium lambda (0.1) is too weak a constraint for this narrow dataset and a
    # short budget; lambda = 1 keeps the policy on the data's support.
    sets = [*TINY, "steps=1500", "eval_every=1500", "lam=1.0", "vae_steps=1000", "vae_hidden=64"]
    score = _score(tmp_path, "spot", hopper_data, sets)
    assert score > 10 * RANDOM_SCORE, score
    assert (tmp_path / "spot" / "metrics-behavior.csv").exists()


@pytest.mark.slow
def test_cvae_phase_fits_an_ensemble_with_one_batch_per_member(hopper_data):
    data = mix(hopper_data)
    spec = engine.make_spec(data)
    phase = common.cvae_phase("dyn", 1, ("observations", "actions"), "next_observations", members=3, hidden=16, batch_size=64)
    state = phase.init(jax.random.PRNGKey(0), spec, None)
    batch = jax.eval_shape(engine.sampler(phase, spec), engine.device_data(data), jax.random.PRNGKey(1))
    assert batch["observations"].shape == (3, 64, spec.obs_dim)
    run = engine.chunk_fn(phase.update, engine.sampler(phase, spec))
    after, metrics, ok = run(state, engine.device_data(data), jax.random.PRNGKey(2), 200)
    assert bool(ok) and metrics["cvae_loss"][-20:].mean() < metrics["cvae_loss"][:20].mean()
    assert isinstance(after, common.FitState) and isinstance(phase, api.Phase)
