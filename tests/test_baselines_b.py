"""MOPO, MABE and DARA (and the dynamics ensemble they share).

MOPO and MABE learn the known-good hopper controller's data (a small dataset, tiny networks, a
few thousand updates); MOPO's penalty grows off the data; DARA's Δ tells a toy pair of domains
apart and reaches every phase of its base.
"""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bosa import algos, checkpoint, engine
from bosa.algos import dara, dynamics, mopo, spot
from bosa.data import concat
from bosa.errors import UserError
from hopper_controller import rollouts
from windy_point import WIND, toy

RANDOM_SCORE = 1.5  # normalized score of uniform random actions in hopper
MODEL = ["model_hidden=64,64", "model_steps=1000", "retain_updates=500"]
TINY = ["hidden=64,64", "chunk=1000", "eval_episodes=3", *MODEL]


@pytest.fixture(scope="module")
def hopper_data():
    return rollouts(5000, noise=0.1, seed=0)


def _run(tmp_path, name, data, sets, env="hopper"):
    algo = algos.get(name, sets)
    config, train_cfg = engine.resolve(algo, sets, env=env, quality="medium")
    out = tmp_path / name
    state = engine.train(algo, data, env, out, config, train_cfg, seed=0)
    return state, out


def _metrics(path):
    return np.atleast_1d(np.genfromtxt(path, delimiter=",", names=True))


def _last_score(out):
    return float(np.loadtxt(out / "evals.csv", delimiter=",", skiprows=1, usecols=3, ndmin=1)[-1])


@pytest.fixture(scope="module")
def mopo_run(hopper_data, tmp_path_factory):
    # Half real rows and a low initial temperature: plain SAC on this narrow data set needs more
    # than a CI budget to find (and keep) the controller's behavior.
    sets = [*TINY, "steps=2000", "eval_every=2000", "alpha=0.1", "real_ratio=0.5"]
    return _run(tmp_path_factory.mktemp("mopo"), "mopo", hopper_data, sets)


# --- the dynamics ensemble -----------------------------------------------------------------------


def test_termination_functions():
    obs = jnp.zeros((3, 11))
    nxt = jnp.array([[1.25, 0.0, *[0.0] * 9], [0.6, 0.0, *[0.0] * 9], [1.25, 0.3, *[0.0] * 9]])
    assert dynamics.TERMINATIONS["hopper"](obs, None, nxt).tolist() == [False, True, True]
    walker = jnp.array([[1.25, 0.5, *[0.0] * 15], [2.1, 0.0, *[0.0] * 15], [1.0, -1.2, *[0.0] * 15]])
    assert dynamics.TERMINATIONS["walker2d"](None, None, walker).tolist() == [False, True, True]
    assert not dynamics.TERMINATIONS["halfcheetah"](None, None, jnp.full((2, 17), 50.0)).any()
    ant = jnp.array([[0.55, *[0.0] * 26], [1.2, *[0.0] * 26], [jnp.nan, *[0.0] * 26]])
    assert dynamics.TERMINATIONS["ant"](None, None, ant).tolist() == [False, True, True]


def test_held_out_rows_are_a_fixed_fraction():
    rng = np.random.default_rng(0)
    obs, act = jnp.asarray(rng.normal(size=(20000, 11)), jnp.float32), jnp.asarray(rng.uniform(-1, 1, (20000, 3)), jnp.float32)
    hold = np.asarray(dynamics.held_out(obs, act, 0.2))
    assert abs(hold.mean() - 0.2) < 0.01
    np.testing.assert_array_equal(hold[:100], np.asarray(dynamics.held_out(obs[:100], act[:100], 0.2)))


@pytest.mark.slow
def test_mopo_penalty_grows_with_model_disagreement(mopo_run, hopper_data):
    state, out = mopo_run
    model = state.model
    rows = np.random.default_rng(1).choice(len(hopper_data), 1000, replace=False)
    obs, act = jnp.asarray(hopper_data.observations[rows]), jnp.asarray(hopper_data.actions[rows])
    mean, std = hopper_data.observations.mean(0), hopper_data.observations.std(0)
    far = jnp.asarray(mean + 10 * std * np.random.default_rng(2).choice([-1.0, 1.0], obs.shape), jnp.float32)
    u_in, u_far = float(model.uncertainty(obs, act).mean()), float(model.uncertainty(far, act).mean())
    assert u_far > 3 * u_in, (u_in, u_far)
    # ... and so does the disagreement of the elites' means, which the learned σ tracks
    spread = lambda o: float(model.predict(o, act)[0].std(0).mean())
    assert spread(far) > 3 * spread(obs)
    # the elites are the members with the lowest held-out error, and the column logs u on the data
    assert len(set(np.asarray(model.elites).tolist())) == 5
    with np.load(out / "columns-dynamics.npz") as f:
        assert f["dynamics_uncertainty"].shape == (len(hopper_data),)
        assert abs(f["dynamics_uncertainty"].mean() - u_in) < 0.5 * u_in


# --- MOPO and MABE learn -------------------------------------------------------------------------


@pytest.mark.slow
def test_mopo_learns_from_a_known_good_policy(mopo_run):
    state, out = mopo_run
    assert _last_score(out) > 5 * RANDOM_SCORE, _last_score(out)  # stands ≥ 5× as long as random
    metrics = _metrics(out / "metrics.csv")
    assert metrics["model_penalty"][-1] > 0 and int(state.buffer.filled) == state.buffer.rows["rewards"].shape[0]


def test_mopo_task_defaults():
    algo = algos.get("mopo")
    config, _ = engine.resolve(algo, env="hopper-mass", quality="medium")
    assert (config.horizon, config.penalty, config.termination) == (5, 5.0, "hopper")
    config, _ = engine.resolve(algo, ["penalty=2"], env="halfcheetah", quality="medium")
    assert (config.horizon, config.penalty, config.termination) == (1, 2.0, "halfcheetah")
    assert engine.resolve(algo)[0].termination == "none"


@pytest.mark.slow
def test_mabe_learns_from_a_known_good_policy(tmp_path, hopper_data):
    sets = [*TINY, "steps=2000", "eval_every=2000", "prior_steps=1000", "prior_hidden=64,64"]
    sets += ["ensemble=3", "elites=2", "model_steps=500"]  # the prior carries most of it
    state, out = _run(tmp_path, "mabe", hopper_data, sets)
    assert _last_score(out) > 10 * RANDOM_SCORE, _last_score(out)
    # the prior imitates the data's actions (the controller's plus noise of std 0.1)
    prior = state.prior
    mean, log_std = prior.net.apply(prior.params, prior.obs_norm(jnp.asarray(hopper_data.observations)))
    assert float(jnp.sqrt(((mean - hopper_data.actions) ** 2).mean())) < 0.2 and float(jnp.exp(log_std).max()) < 0.9


# --- DARA ------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def toy_mix():
    return concat(toy(2000, 0.0, 0), toy(8000, WIND, 1))


@pytest.fixture(scope="module")
def dara_spot_run(toy_mix, tmp_path_factory):
    sets = ["classifier_hidden=64,64", "classifier_steps=1500", "chunk=500", "base=spot", "hidden=32,32"]
    sets += ["vae_hidden=32", "vae_steps=200", "steps=200"]
    state, out = _run(tmp_path_factory.mktemp("dara"), "dara", toy_mix, sets, env=None)
    return state, out, sets


@pytest.mark.slow
def test_dara_delta_is_positive_on_target_transitions_and_negative_on_shifted_ones(dara_spot_run, toy_mix):
    state, out, _ = dara_spot_run
    with np.load(out / "columns-dara.npz") as f:
        delta = f["dara_delta"]
    source = toy_mix.domain == 1
    assert delta[~source].mean() > 1.0 and delta[source].mean() < -1.0, (delta[~source].mean(), delta[source].mean())
    # fresh transitions away from the walls (where the clip does not hide the wind)
    same, windy = toy(1000, 0.0, 7), toy(1000, WIND, 7)
    inside = np.abs(same.observations[:, 0] + 0.5 * same.actions[:, 0]) < 0.35
    config = state.config
    phase = dara.classifier_phase(config)
    template = engine.init_state(phase.init, jax.random.PRNGKey(0), engine.make_spec(toy_mix), config)
    fitted, _ = checkpoint.load(out / "checkpoints" / "dara.ckpt", template)
    d = lambda x: np.asarray(fitted.model.delta(x.observations, x.actions, x.next_observations, 10.0))[inside]
    assert (d(same) > 0).mean() > 0.9 and (d(windy) < 0).mean() > 0.9


@pytest.mark.slow
def test_dara_with_spot_trains_end_to_end(dara_spot_run):
    state, out, _ = dara_spot_run
    metrics = _metrics(out / "metrics.csv")
    assert np.isfinite(metrics["critic_loss"]).all() and metrics["dara_bonus_source"][-1] < 0  # source rewards lowered
    assert isinstance(state, dara.State) and isinstance(state.base, spot.State)
    assert (out / "metrics-behavior.csv").exists() and json.loads((out / "config.json").read_text())["algo"] == "dara-spot"


def test_dara_wraps_any_base_and_keeps_its_settings():
    algo = algos.get("dara", ["base=mopo"])
    assert algo.name == "dara-mopo" and algos.get("dara-mopo").Config is not None
    config, _ = engine.resolve(algo, ["base=mopo", "penalty=2", "eta=0.3"], env="hopper", quality="medium")
    assert (config.penalty, config.horizon, config.eta, config.base) == (2.0, 5, 0.3, "mopo")  # base's task defaults kept
    assert isinstance(config, mopo.Config)
    assert [p.name for p in algo.pretrain(config)] == ["dara", "dynamics"]
    assert algos.get("dara", ["base=spot"]).name == "dara-spot"
    with pytest.raises(UserError, match="disagree"):
        algos.get("dara-spot", ["base=mopo"])
    for wrapper in ("dara", "finetune"):
        with pytest.raises(UserError, match="cannot wrap another wrapper"):
            algos.get("dara", [f"base={wrapper}"])
    with pytest.raises(UserError, match="unknown --set key"):
        engine.resolve(algos.get("dara", ["base=spot"]), ["penalty=2"])  # a MOPO key, not SPOT's


def _delta_batches(toy_mix, rows, config):
    """A batch with the DARA column set (Δ = -2 on source rows, 3 on target rows), the same batch
    with its source rewards already augmented by hand and Δ = 0, and the raw batch with Δ = 0."""
    data = engine.device_data(toy_mix)
    is_source = data["domain"] == 1
    zero = {**data, dara.COLUMN: jnp.zeros(len(toy_mix))}
    batches = (
        {**data, dara.COLUMN: jnp.where(is_source, -2.0, 3.0)},
        {**zero, "rewards": data["rewards"] + jnp.where(is_source, -2.0 * config.eta, 0.0)},
        zero,
    )
    return [{k: v[rows] for k, v in b.items()} for b in batches]


@pytest.mark.slow
def test_dara_augments_source_rewards_in_every_base_phase(toy_mix):
    """MOPO's dynamics phase (a base pre-training phase) trains on r + η·Δ for source rows."""
    sets = ["base=mopo", "model_hidden=16,16", "hidden=16,16"]
    algo = algos.get("dara", sets)
    config, _ = engine.resolve(algo, sets)
    with_delta, by_hand, raw = _delta_batches(toy_mix, jnp.array([[0, 1, 2000, 2001]] * config.ensemble), config)
    wrapped = algo.pretrain(config)[1]
    assert wrapped.name == "dynamics"
    state = engine.init_state(wrapped.init, jax.random.PRNGKey(0), engine.make_spec(toy_mix), config)
    update = jax.jit(wrapped.update)
    got, want, unmodified = (float(update(state, b, jax.random.PRNGKey(1))[1]["model_nll"]) for b in (with_delta, by_hand, raw))
    assert got == pytest.approx(want, rel=1e-6) and got != pytest.approx(unmodified, rel=1e-3)


@pytest.mark.slow
def test_dara_wraps_spot_updates_on_augmented_rewards(toy_mix, dara_spot_run):
    """SPOT's main update through the wrapper sees r + η·Δ on source rows, target rows unchanged."""
    state, _, sets = dara_spot_run
    algo = algos.get("dara", sets)
    config = state.config
    update = jax.jit(algo.update)
    (s1, got), (s2, want), (_, unmodified) = (update(state, b, jax.random.PRNGKey(1)) for b in _delta_batches(toy_mix, np.r_[0:64, 2000:2064], config))
    assert float(got["critic_loss"]) == pytest.approx(float(want["critic_loss"]), rel=1e-6)
    assert float(got["critic_loss"]) != pytest.approx(float(unmodified["critic_loss"]), rel=1e-3)
    assert float(got["dara_bonus_source"]) == pytest.approx(-2.0 * config.eta)
    same = jax.tree.map(lambda a, b: bool(jnp.allclose(a, b)), s1.base.td3.critic.params, s2.base.td3.critic.params)
    assert all(jax.tree.leaves(same))
