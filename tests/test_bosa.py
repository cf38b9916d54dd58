"""BOSA's core effect on a toy cross-domain problem (`windy_point`, a source 10× larger than
the target), its ablations, and the precomputed filter."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bosa import algos, engine
from bosa.data import fingerprint
from bosa.algos import bosa as bosa_algo
from bosa.algos import api, common
from bosa.errors import UserError
from bosa.data import concat
from windy_point import WIND, toy

TINY = ["vae_hidden=64", "hidden=64,64", "vae_steps=1000", "steps=3000", "chunk=1000", "discount=0.9"]


def distance_to_goal(algo, state):
    """Mean |s| after 10 target-dynamics steps from 41 starts: 0 is perfect, ~1 pushed to a wall."""
    act = jax.jit(algo.act)
    s = np.linspace(-1, 1, 41, dtype=np.float32)[:, None]
    for _ in range(10):
        s = np.clip(s + 0.5 * np.asarray(act(state, s)), -1, 1)
    return float(np.abs(s).mean())


@pytest.fixture(scope="module")
def mix():
    return concat(toy(2000, 0.0, 0), toy(20000, WIND, 1))


@pytest.fixture(scope="module")
def bosa_run(mix, tmp_path_factory):
    algo = algos.get("bosa")
    sets = [*TINY, "transition_steps=1000", "filter_chunk=2048", "filter_threshold=-1.6"]
    config, train_cfg = engine.resolve(algo, sets)
    out = tmp_path_factory.mktemp("bosa")
    state = engine.train(algo, mix, None, out, config, train_cfg, seed=0)
    return algo, state, out, config


@pytest.mark.slow
def test_naive_mix_fails_and_bosa_filter_fixes_it(mix, bosa_run, tmp_path):
    spot = algos.get("spot")
    config, train_cfg = engine.resolve(spot, TINY)
    naive = distance_to_goal(spot, engine.train(spot, mix, None, tmp_path, config, train_cfg, seed=0))
    algo, state, out, _ = bosa_run
    supported = distance_to_goal(algo, state)
    assert naive > 0.4, f"SPOT on the naive mix should be misled by the wind (got {naive:.3f})"
    assert supported < 0.15, f"BOSA should reach the goal (got {supported:.3f})"
    metrics = np.genfromtxt(out / "metrics.csv", delimiter=",", names=True)
    assert metrics["pass_target"][-1] > 0.95  # target transitions are kept
    assert metrics["pass_source"][-1] < 0.35  # most windy ones are rejected


@pytest.mark.slow
def test_precomputed_filter_matches_direct_ensemble_evaluation(mix, bosa_run):
    algo, _, out, config = bosa_run
    spec = engine.make_spec(mix)
    template = engine.templates(algo, config, spec)["transition"]
    from bosa import checkpoint

    fitted, _ = checkpoint.load(out / "checkpoints" / "transition.ckpt", template)
    with np.load(out / "columns-transition.npz") as f:
        stored = f["transition_logp"]
    rows = np.random.default_rng(0).choice(len(mix), 512, replace=False)
    x = jnp.concatenate([mix.observations[rows], mix.actions[rows]], -1)
    keys = jax.random.split(jax.random.PRNGKey(123), config.ensemble)
    direct = jax.vmap(lambda m, k: m.log_prob(x, mix.next_observations[rows], k, 64))(fitted.model, keys).min(0)
    direct = np.asarray(direct)
    assert np.corrcoef(direct, stored[rows])[0, 1] > 0.99
    agree = (direct > config.filter_threshold) == (stored[rows] > config.filter_threshold)
    assert agree.mean() > 0.95


@pytest.mark.slow
def test_spot_and_bosa_at_one_seed_share_their_main_phase_random_stream(mix, tmp_path):
    """The main phase's key comes from its name, not from how many pre-training phases precede
    it: BOSA (less its value-side terms) and SPOT at one seed take the same first critic step."""
    tiny = ["vae_hidden=16", "hidden=16,16", "vae_steps=10", "steps=1", "chunk=1"]
    critics = {}
    for name, extra in (("spot", []), ("bosa", ["filter=false", "conservation=false"])):
        algo = algos.get(name)
        config, train_cfg = engine.resolve(algo, tiny + extra)
        state = engine.train(algo, mix, None, tmp_path / name, config, train_cfg, seed=3)
        critics[name] = jax.tree.leaves(getattr(state, "td3", state).critic.params)
    assert not (tmp_path / "bosa" / "checkpoints" / "transition.ckpt").exists()  # no filter: no ensemble
    for a, b in zip(critics["bosa"], critics["spot"], strict=True):
        np.testing.assert_array_equal(a, b)


# --- each ablation changes exactly the term it names -------------------------------------------


@pytest.fixture(scope="module")
def pieces(mix):
    config = bosa_algo.Config(hidden=(32, 32), vae_hidden=32)
    spec = engine.make_spec(mix)
    key = jax.random.PRNGKey(0)
    behavior = common.cvae_phase("behavior", 1, ("observations",), "actions", hidden=32).init(key, spec, config)
    spec = dataclasses.replace(spec, pretrained={"behavior": behavior})
    state = bosa_algo.init(key, spec, config)
    rows = np.concatenate([np.arange(64), np.arange(2000, 2192)])  # target and source rows
    batch = {k: jnp.asarray(v[rows]) for k, v in mix.arrays().items() if k != "timeouts"}
    batch["terminals"] = batch["terminals"].astype(jnp.float32)
    batch["domain"] = batch["domain"].astype(jnp.int32)
    batch["transition_logp"] = jnp.where(batch["domain"] == 0, 0.0, -5.0).at[-20:].set(0.0)
    target = jnp.zeros(len(rows)) - 1.0
    return state, batch, target


def losses(state, batch, target, **changes):
    td3 = state.td3.replace(config=dataclasses.replace(state.td3.config, **changes))
    critic, _ = bosa_algo.critic_loss(td3.critic.params, td3, batch, target)
    actor, _ = bosa_algo.actor_loss(td3.actor.params, td3, batch, jax.random.PRNGKey(1), state.behavior, jnp.float32(0.5))
    return float(critic), float(actor)


@pytest.mark.slow
def test_no_policy_reg_changes_only_the_actor_loss(pieces):
    base, off = losses(*pieces), losses(*pieces, policy_reg=False)
    assert off[0] == base[0] and off[1] != base[1]


@pytest.mark.parametrize("flag", [{"filter": False}, {"conservation": False}, {"value_on_target": True}])
def test_value_ablations_change_only_the_critic_loss(pieces, flag):
    base, off = losses(*pieces), losses(*pieces, **flag)
    assert off[1] == base[1] and off[0] != base[0]


def test_no_conservation_removes_exactly_the_source_q_term(pieces):
    state, batch, target = pieces
    q = state.td3.q(state.td3.critic.params, batch["observations"], batch["actions"])
    source = np.asarray(batch["domain"]) == 1
    term = state.td3.config.conservation_weight * float(np.asarray(q)[:, source].mean(1).sum())
    assert losses(*pieces)[0] - losses(*pieces, conservation=False)[0] == pytest.approx(term, rel=1e-5)


def test_filter_weights(pieces):
    _, batch, _ = pieces
    config = bosa_algo.Config()
    w = np.asarray(bosa_algo.td_weights(batch, config))
    source = np.asarray(batch["domain"]) == 1
    assert np.all(w[~source] == 1) and np.all(w[source][:-20] == 0) and np.all(w[source][-20:] == 1)
    w = np.asarray(bosa_algo.td_weights(batch, dataclasses.replace(config, value_on_target=True)))
    assert np.all(w[source] == 0) and np.all(w[~source] == 1)
    w = np.asarray(bosa_algo.td_weights(batch, dataclasses.replace(config, filter=False)))
    assert np.all(w == 1)
    pass_column = np.zeros(len(source), np.float32)
    pass_column[:5] = 1.0
    w = np.asarray(bosa_algo.td_weights({**batch, "filter_pass": pass_column}, dataclasses.replace(config, filter_by="random")))
    np.testing.assert_array_equal(w, pass_column)


def test_spot_policy_term_is_spots_actor_loss(pieces):
    """The default policy term is SPOT's actor loss, -Q1(s, π(s)) / mean|Q1| + λ · E[ℓ(s, π(s))]
    with ℓ the CVAE loss at one latent sample: the same as `spot.actor_loss` on the same state,
    batch, key and λ, and as that formula written out."""
    from bosa.algos import spot

    state, batch, _ = pieces
    key, lam, params, obs = jax.random.PRNGKey(1), jnp.float32(0.2), state.td3.actor.params, batch["observations"]
    loss, metrics = bosa_algo.actor_loss(params, state.td3, batch, key, state.behavior, lam)
    want, want_metrics = spot.actor_loss(params, state.td3, batch, key, state.behavior, lam)
    assert float(loss) == float(want) and metrics.keys() == want_metrics.keys()
    k_drop, k_density = jax.random.split(key)
    pi = state.td3.pi(params, obs, k_drop)
    q = np.asarray(state.td3.q1(state.td3.critic.params, obs, pi))
    ell = np.asarray(state.behavior.loss(obs, pi, jax.random.split(k_density, 1)[0]))
    assert float(loss) == pytest.approx(-q.mean() / np.abs(q).mean() + 0.2 * ell.mean(), rel=1e-5)


@pytest.mark.slow
def test_without_filter_and_conservation_bosa_steps_as_spot(pieces):
    """BOSA less its value-side terms takes SPOT's update bit for bit (critics and actor, the
    second step updating the actor: policy delay 2) from the same state, batch, key and λ."""
    from bosa.algos import spot

    state, batch, _ = pieces
    td3 = state.td3.replace(config=dataclasses.replace(state.td3.config, filter=False, conservation=False))
    as_bosa = state.replace(td3=td3, lam=jnp.float32(0.2))
    spot_config = spot.Config(**{f.name: getattr(td3.config, f.name) for f in dataclasses.fields(common.TD3Config)}, lam=0.2)
    as_spot = spot.State(td3.replace(config=spot_config), state.behavior)
    for step in range(2):
        key = jax.random.PRNGKey(10 + step)
        as_bosa, bosa_metrics = jax.jit(bosa_algo.update)(as_bosa, batch, key)
        as_spot, spot_metrics = jax.jit(spot.update)(as_spot, batch, key)
    for a, b in zip(jax.tree.leaves((as_bosa.td3.critic.params, as_bosa.td3.actor.params)), jax.tree.leaves((as_spot.td3.critic.params, as_spot.td3.actor.params)), strict=True):
        np.testing.assert_array_equal(a, b)
    assert float(bosa_metrics["neg_log_beta"]) == float(spot_metrics["neg_log_beta"]) and float(as_bosa.lam) == pytest.approx(0.2)


def test_lambda_is_spots_per_task_value():
    """`bosa train` picks λ by env and quality from SPOT's table, as `spot` does."""
    from bosa.algos import spot

    for algo in ("bosa", "spot"):
        config, _ = engine.resolve(algos.get(algo), env="hopper", quality="medium-expert")
        assert config.lam == 0.2
    assert engine.resolve(algos.get("bosa"), env="walker2d", quality="medium")[0].lam == spot.LAMBDA["walker2d", "medium"] == 0.2
    assert engine.resolve(algos.get("bosa"), env="hopper", quality=None)[0].lam == bosa_algo.Config().lam == 0.1


@pytest.mark.slow
def test_lagrangian_with_lambda_fixed_at_spots_over_4d_has_spots_gradient(pieces):
    """The units of the module doc: elbo = -4d · ℓ + const, so the Lagrangian's term at λ = SPOT's
    λ / (4·dim A) has the gradient of SPOT's penalty."""
    state, batch, _ = pieces
    lam_spot, act_dim = 0.1, batch["actions"].shape[-1]
    obs, pi = batch["observations"], state.td3.pi(state.td3.actor.params, batch["observations"])
    k = jax.random.PRNGKey(3)
    config = dataclasses.replace(state.td3.config, policy_term="lagrangian")
    bosa_term = lambda a: -(lam_spot / (4 * act_dim)) * bosa_algo.constraint(state.behavior.elbo(obs, a, k), config)
    spot_term = lambda a: lam_spot * state.behavior.loss(obs, a, k).mean()
    g_bosa, g_spot = jax.grad(bosa_term)(pi), jax.grad(spot_term)(pi)
    assert float(jnp.abs(g_spot).max()) > 0
    np.testing.assert_allclose(g_bosa, g_spot, rtol=1e-4, atol=1e-7 * float(jnp.abs(g_spot).max()))


@pytest.mark.slow
def test_every_state_constraint_pulls_back_only_the_states_below_the_threshold_and_lets_lambda_fall(pieces):
    """policy_constraint="every_state" (Eq. 3's "for all s"): c is the mean shortfall under ε_th
    plus the slack ξ, so states above ε_th add nothing to the actor's loss, and once no state is
    below it c = ξ > 0 and the dual step lowers λ, as the batch mean's does."""
    state, batch, _ = pieces
    obs, key, lam = batch["observations"], jax.random.PRNGKey(1), jnp.float32(0.5)
    k_drop, k_density = jax.random.split(key)
    log_beta = np.asarray(state.behavior.elbo(obs, state.td3.pi(state.td3.actor.params, obs, k_drop), k_density))
    threshold, slack = float(np.median(log_beta)), 0.05

    def actor(**changes):
        td3 = state.td3.replace(config=dataclasses.replace(state.td3.config, policy_term="lagrangian", **changes))
        return bosa_algo.actor_loss(td3.actor.params, td3, batch, key, state.behavior, lam)

    (loss, metrics), (free, _) = actor(policy_constraint="every_state", policy_threshold=threshold, policy_slack=slack), actor(policy_reg=False)
    shortfall = np.minimum(log_beta - threshold, 0.0).mean()
    assert shortfall < 0 and float(metrics["policy_shortfall"]) == pytest.approx(shortfall, rel=1e-4)
    assert float(metrics["constraint"]) == pytest.approx(shortfall + slack, rel=1e-4)
    assert float(loss - free) == pytest.approx(-0.5 * (shortfall + slack), rel=1e-4)

    def lam_after(**changes):
        config = dataclasses.replace(state.td3.config, policy_term="lagrangian", policy_threshold=float(log_beta.min()) - 50, **changes)
        moved = state.replace(td3=state.td3.replace(config=config), lam=lam)
        for step in range(2):  # the second step updates the actor (policy delay 2)
            moved, _ = jax.jit(bosa_algo.update)(moved, batch, jax.random.PRNGKey(10 + step))
        return float(moved.lam)

    lr = state.td3.config.lam_lr
    assert lam_after(policy_constraint="every_state", policy_slack=slack) == pytest.approx(0.5 - lr * slack, rel=1e-6)
    assert lam_after(policy_constraint="mean") < 0.5
    assert lam_after(policy_constraint="every_state", policy_slack=0.0) == 0.5  # without slack c ≤ 0: λ could only rise
    with pytest.raises(ValueError, match="policy_constraint"):
        bosa_algo.init(key, None, bosa_algo.Config(policy_constraint="each"))


@pytest.mark.slow
def test_the_spot_term_keeps_lambda_fixed(pieces):
    state, batch, _ = pieces
    moved = state
    for step in range(2):
        moved, metrics = jax.jit(bosa_algo.update)(moved, batch, jax.random.PRNGKey(10 + step))
    assert float(moved.lam) == float(state.lam) == float(metrics["lam"]) == pytest.approx(state.td3.config.lam)


@pytest.mark.parametrize("bound", bosa_algo.VALUE_BOUNDS)
def test_each_value_bound_is_its_formula(pieces, bound):
    """B(Q) on a made-up Q (distinct values per row and critic) and the batch's filter column (every
    target row passes, 20 of 192 source rows pass), and in the critic's loss: w_cons · (B(Q1) + B(Q2))."""
    state, batch, target = pieces
    config = dataclasses.replace(state.td3.config, value_bound=bound)
    td3 = state.td3.replace(config=config)
    source, passed = np.asarray(batch["domain"]) == 1, np.asarray(batch["transition_logp"]) > config.filter_threshold
    assert passed[source].sum() == 20 and passed[~source].all()
    obs, params = batch["observations"], td3.critic.params
    q_pi = np.asarray(td3.q(params, obs, td3.pi(td3.actor.params, obs)))
    formula = {
        "literal": lambda q: q[:, source].mean(1),
        "passed": lambda q: q[:, source & passed].mean(1),
        "cql": lambda q: (q_pi - q)[:, source].mean(1),
    }[bound]  # fmt: skip
    made_up = np.stack([np.linspace(-3, 5, len(source)), np.linspace(7, 1, len(source))]).astype(np.float32)
    kept = jnp.asarray(passed, jnp.float32)
    np.testing.assert_allclose(bosa_algo.value_bound(params, td3, batch, jnp.asarray(made_up), kept), formula(made_up), rtol=1e-5)

    q = np.asarray(td3.q(params, obs, batch["actions"]))
    loss, metrics = bosa_algo.critic_loss(params, td3, batch, target)
    td_only, _ = bosa_algo.critic_loss(params, td3.replace(config=dataclasses.replace(config, conservation=False)), batch, target)
    assert float(loss - td_only) == pytest.approx(config.conservation_weight * formula(q).sum(), rel=1e-4, abs=1e-6)
    assert float(metrics["q_passed"]) == pytest.approx(q[0, source & passed].mean(), rel=1e-5)
    assert float(metrics["q_cut"]) == pytest.approx(q[0, source & ~passed].mean(), rel=1e-5)


def test_value_bounds_are_checked(pieces):
    with pytest.raises(ValueError, match="value_bound"):
        bosa_algo.init(jax.random.PRNGKey(0), None, bosa_algo.Config(value_bound="cut"))
    with pytest.raises(ValueError, match="policy_term"):
        bosa_algo.init(jax.random.PRNGKey(0), None, bosa_algo.Config(policy_term="dual"))


@pytest.mark.slow
def test_phases_from_copies_the_finished_phases_a_run_shares_and_refuses_another_problem(mix, bosa_run, tmp_path):
    """`bosa train --phases-from RUN`: a variant of a run on its fitted ensemble, whatever code fitted it."""
    algo, _, out, _ = bosa_run
    sets = [*TINY, "transition_steps=1000", "filter_chunk=2048", "filter_threshold=-1.6"]
    config, train_cfg = engine.resolve(algo, [*sets, "conservation=false", "steps=1000"])
    engine.train(algo, mix, None, tmp_path / "variant", config, train_cfg, seed=0, reuse_phases=False, phases_from=out)
    result = json.loads((tmp_path / "variant" / "result.json").read_text())
    assert result["reused_phases"] == ["behavior", "transition"] and result["steps"] == 1000
    assert (tmp_path / "variant" / "columns-transition.npz").read_bytes() == (out / "columns-transition.npz").read_bytes()

    record = {"data": {"sha256": fingerprint(mix)}}
    main = api.Phase("main", 1, algo.init, algo.update)
    shares = lambda changes, seed=0: engine.loop.phases_from_run(out, algo, dataclasses.replace(config, **changes), train_cfg, seed, record, algo.phases(dataclasses.replace(config, **changes), main))
    assert shares({"filter_samples": 5}) == ("behavior",)  # another filter: the ensemble must be refitted
    with pytest.raises(UserError, match="seed 0 there, 1 here"):
        shares({}, seed=1)
    with pytest.raises(UserError, match="no pre-training phase"):
        shares({"vae_steps": 999})
