"""BCQ, CQL, IQL learn the hopper controller task from a small dataset; Finetune trains on
source rows, then continues from that state on target rows."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bosa import algos, checkpoint, engine
from bosa.data import mix
from bosa.algos import bcq, cql, iql, spot
from bosa.errors import UserError
from hopper_controller import rollouts

RANDOM_SCORE = 1.5  # normalized score of uniform random actions in hopper (about 25 steps)
TINY = ["hidden=64,64", "eval_episodes=3"]


@pytest.fixture(scope="module")
def hopper_data():
    return rollouts(5000, noise=0.1, seed=0)


def _train(tmp_path, name, data, sets, env="hopper"):
    algo = algos.get(name)
    config, train_cfg = engine.resolve(algo, sets, env=env, quality="medium")
    out = tmp_path / name
    state = engine.train(algo, data, env, out, config, train_cfg, seed=0)
    score = float(np.loadtxt(out / "evals.csv", delimiter=",", skiprows=1, usecols=3, ndmin=1)[-1])
    return algo, state, score, out


def _deterministic_and_row_independent(algo, state, obs):
    act = jax.jit(algo.act)
    batch = np.asarray(act(state, obs[:8]))
    np.testing.assert_array_equal(batch, np.asarray(act(state, obs[:8])))
    np.testing.assert_allclose(np.asarray(act(state, obs[3:4]))[0], batch[3], atol=1e-6)
    assert batch.shape == (8, 3) and np.all(np.abs(batch) <= 1)


@pytest.mark.slow
def test_bcq_learns_from_a_known_good_policy(tmp_path, hopper_data):
    sets = [*TINY, "vae_hidden=64", "steps=1000", "chunk=1000", "eval_every=1000"]
    algo, state, score, _ = _train(tmp_path, "bcq", hopper_data, sets)
    assert score > 10 * RANDOM_SCORE, score  # the controller itself scores about 33
    _deterministic_and_row_independent(algo, state, hopper_data.observations)


@pytest.mark.slow
def test_cql_learns_from_a_known_good_policy(tmp_path, hopper_data):
    # No behavior-cloning warm-up: the CQL penalty alone must keep SAC on the data. At 500 steps
    # seeds 0-3 scored 4 to 32 (a coin flip); at 1000 all four scored 28 to 34.
    sets = [*TINY, "batch_size=64", "bc_steps=0", "steps=1000", "chunk=1000", "eval_every=1000"]
    algo, state, score, out = _train(tmp_path, "cql", hopper_data, sets)
    assert score > 10 * RANDOM_SCORE, score
    metrics = np.genfromtxt(out / "metrics.csv", delimiter=",", names=True)
    assert np.all(metrics["alpha_prime"] == 1.0)  # fixed α' (= min_q_weight · 1) without Lagrange
    _deterministic_and_row_independent(algo, state, hopper_data.observations)


@pytest.mark.slow
def test_iql_learns_from_a_known_good_policy(tmp_path, hopper_data):
    sets = [*TINY, "steps=500", "chunk=500", "eval_every=500"]
    algo, state, score, out = _train(tmp_path, "iql", hopper_data, sets)
    assert score > 10 * RANDOM_SCORE, score
    columns = {k: jnp.asarray(getattr(hopper_data, k)) for k in ("observations", "next_observations", "rewards")}
    spread = iql.trajectory_return_range({**columns, "terminals": jnp.asarray(hopper_data.terminals, jnp.float32)})
    assert float(state.reward_scale) == pytest.approx(1000 / float(spread), rel=1e-5)
    _deterministic_and_row_independent(algo, state, hopper_data.observations)


def test_iql_return_range_splits_trajectories_at_terminals_and_breaks():
    obs = np.arange(6, dtype=np.float32)[:, None]
    nxt = obs + 1
    nxt[3] = 9.0  # a break: row 4 does not start where row 3 ended
    data = {
        "observations": obs, "next_observations": nxt, "rewards": np.array([1, 2, 3, 4, 5, 6], np.float32),
        "terminals": np.array([0, 1, 0, 0, 0, 0], np.float32),
    }  # fmt: skip
    # trajectories: rows 0-1 (terminal), rows 2-3 (break), rows 4-5 (end): returns 3, 7, 11
    assert float(iql.trajectory_return_range({k: jnp.asarray(v) for k, v in data.items()})) == 8.0
    # rows 4-5 from the source domain: only the target trajectories (3, 7) set the range
    with_domain = {**data, "domain": np.array([0, 0, 0, 0, 1, 1], np.int32)}
    assert float(iql.trajectory_return_range({k: jnp.asarray(v) for k, v in with_domain.items()})) == 4.0


@pytest.mark.slow
def test_cql_lagrange_lowers_alpha_prime_when_the_gap_is_below_the_threshold(hopper_data):
    data = mix(hopper_data)
    config = cql.Config(hidden=(16, 16), lagrange_threshold=1e3, critic_lr=0.1)
    state = cql.init(jax.random.PRNGKey(0), engine.make_spec(data), config)
    batch = {k: jnp.asarray(v[:32]) for k, v in data.arrays().items() if k != "timeouts"}
    batch = {**batch, "terminals": batch["terminals"].astype(jnp.float32), "domain": batch["domain"].astype(jnp.int32)}
    after, metrics = jax.jit(cql.update)(state, batch, jax.random.PRNGKey(1))
    assert float(metrics["alpha_prime"]) == 1.0
    assert float(after.log_alpha_prime.params["log"]) < 0.0  # α' = exp(log α') fell below 1


# --- Finetune --------------------------------------------------------------------------------


def test_finetune_config_is_the_bases_plus_its_own_options():
    assert algos.get("finetune").name == "finetune-td3bc"
    algo = algos.get("finetune", ["base=spot"])
    config, _ = engine.resolve(algo, ["base=spot", "lam=0.3", "hidden=32,32"])
    assert algo.name == "finetune-spot" and isinstance(config, spot.Config)
    assert config.lam == 0.3 and config.hidden == (32, 32) and config.actor_dropout == 0.1 and config.source_fraction == 0.5
    # the base's per-task defaults apply unless set explicitly
    assert engine.resolve(algo, [], env="hopper-mass", quality="medium-expert")[0].lam == 0.2
    config, _ = engine.resolve(algos.get("finetune-bcq"), ["phi=0.1"], env="hopper", quality="medium")
    own = {"base": "bcq", "source_fraction": 0.5, "pretrain_rows": "source"}
    assert dataclasses.asdict(config) == {**dataclasses.asdict(bcq.Config(phi=0.1)), **own}
    with pytest.raises(UserError, match="unknown --set key 'lam' for finetune-cql"):
        engine.resolve(algos.get("finetune-cql"), ["lam=0.3"])
    with pytest.raises(UserError, match="source_fraction=1.5"):
        engine.resolve(algo, ["source_fraction=1.5"])
    for name, sets, message in [("finetune", ["base=nope"], "unknown algorithm 'nope'"), ("finetune-mopo", [], "must be one of"),
                                ("finetune-bcq", ["base=spot"], "disagree"), ("finetune", ["base=dara"], "cannot wrap")]:  # fmt: skip
        with pytest.raises(UserError, match=message):
            algos.get(name, sets)


@pytest.mark.slow
def test_finetune_trains_on_source_rows_then_continues_on_target_rows(tmp_path):
    target, source = rollouts(1000, 0.1, seed=1), rollouts(3000, 0.1, seed=2, variant="hopper-mass")
    data = mix(target, [source])
    algo = algos.get("finetune")
    config, train_cfg = engine.resolve(algo, ["hidden=16,16", "steps=300", "source_fraction=0.6", "chunk=60"])
    state = engine.train(algo, data, None, tmp_path, config, train_cfg, seed=0)  # no env: no evaluation
    first = np.genfromtxt(tmp_path / "metrics-source.csv", delimiter=",", names=True)
    second = np.genfromtxt(tmp_path / "metrics.csv", delimiter=",", names=True)
    assert first["step"][-1] == 180 and second["step"][-1] == 120
    assert np.all(first["source_rows"] == 1.0)  # the first stage never saw a target row
    assert np.all(second["source_rows"] == 0.0)  # the second never saw a source row
    assert checkpoint.load_meta(tmp_path / "checkpoints" / "source.ckpt")["step"] == 180
    # the target stage continued the source stage's state: its update counter runs on from 180
    assert int(state.step) == 300
