"""BOSA's core effect on a toy cross-domain problem (`windy_point`, a source 10× larger than
the target), its ablations, and the precomputed filter."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bosa import algos, train
from bosa.algos import bosa as bosa_algo
from bosa.algos import api, common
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
    config, train_cfg = train.resolve(algo, sets)
    out = tmp_path_factory.mktemp("bosa")
    state = train.train(algo, mix, None, out, config, train_cfg, seed=0)
    return algo, state, out, config


def test_naive_mix_fails_and_bosa_filter_fixes_it(mix, bosa_run, tmp_path):
    spot = algos.get("spot")
    config, train_cfg = train.resolve(spot, TINY)
    naive = distance_to_goal(spot, train.train(spot, mix, None, tmp_path, config, train_cfg, seed=0))
    algo, state, out, _ = bosa_run
    supported = distance_to_goal(algo, state)
    assert naive > 0.4, f"SPOT on the naive mix should be misled by the wind (got {naive:.3f})"
    assert supported < 0.15, f"BOSA should reach the goal (got {supported:.3f})"
    metrics = np.genfromtxt(out / "metrics.csv", delimiter=",", names=True)
    assert metrics["pass_target"][-1] > 0.95  # target transitions are kept
    assert metrics["pass_source"][-1] < 0.35  # most windy ones are rejected


def test_precomputed_filter_matches_direct_ensemble_evaluation(mix, bosa_run):
    algo, _, out, config = bosa_run
    spec = train.make_spec(mix)
    template = train.templates(algo, config, spec)["transition"]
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


def test_spot_and_bosa_at_one_seed_share_their_main_phase_random_stream(mix, tmp_path):
    """The main phase's key comes from its name, not from how many pre-training phases precede
    it: BOSA (less its value-side terms) and SPOT at one seed take the same first critic step."""
    tiny = ["vae_hidden=16", "hidden=16,16", "vae_steps=10", "steps=1", "chunk=1"]
    critics = {}
    for name, extra in (("spot", []), ("bosa", ["filter=false", "conservation=false"])):
        algo = algos.get(name)
        config, train_cfg = train.resolve(algo, tiny + extra)
        state = train.train(algo, mix, None, tmp_path / name, config, train_cfg, seed=3)
        critics[name] = jax.tree.leaves(getattr(state, "td3", state).critic.params)
    assert not (tmp_path / "bosa" / "checkpoints" / "transition.ckpt").exists()  # no filter: no ensemble
    for a, b in zip(critics["bosa"], critics["spot"], strict=True):
        np.testing.assert_array_equal(a, b)


# --- each ablation changes exactly the term it names -------------------------------------------


@pytest.fixture(scope="module")
def pieces(mix):
    config = bosa_algo.Config(hidden=(32, 32), vae_hidden=32)
    spec = train.make_spec(mix)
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
    w = np.asarray(bosa_algo.td_weights(batch, dataclasses.replace(config, filter=False, transition_weight=0.3)))
    assert np.allclose(w[source], 0.3)


def test_without_filter_and_conservation_and_with_lambda_fixed_bosa_steps_as_spot(pieces):
    """BOSA less its value-side terms, λ fixed at SPOT's λ / (4·dim A) (bosa.py's units), takes
    SPOT's update: the same critics from the same state, batch and key, and an actor penalty with
    SPOT's gradient (its one latent sample is drawn from another split of the key, so the actor
    steps agree in distribution). A run of it differs from a SPOT run in its random stream only."""
    from bosa.algos import spot

    state, batch, _ = pieces
    lam_spot, act_dim = 0.1, batch["actions"].shape[-1]
    td3 = state.td3.replace(config=dataclasses.replace(state.td3.config, filter=False, conservation=False, lam_lr=0.0))
    as_bosa = state.replace(td3=td3, lam=jnp.float32(lam_spot / (4 * act_dim)))
    spot_config = spot.Config(**{f.name: getattr(td3.config, f.name) for f in dataclasses.fields(common.TD3Config)}, lam=lam_spot)
    as_spot = spot.State(td3.replace(config=spot_config), state.behavior)
    for step in range(2):  # the second step updates the actor too (policy delay 2)
        key = jax.random.PRNGKey(10 + step)
        as_bosa, bosa_metrics = jax.jit(bosa_algo.update)(as_bosa, batch, key)
        as_spot, spot_metrics = jax.jit(spot.update)(as_spot, batch, key)
    for a, b in zip(jax.tree.leaves(as_bosa.td3.critic.params), jax.tree.leaves(as_spot.td3.critic.params)):
        np.testing.assert_array_equal(a, b)
    assert np.isfinite(bosa_metrics["log_behavior"]) and float(as_bosa.lam) == pytest.approx(lam_spot / (4 * act_dim))

    obs, pi = batch["observations"], td3.pi(td3.actor.params, batch["observations"])
    k = jax.random.PRNGKey(3)
    bosa_term = lambda a: -as_bosa.lam * (state.behavior.elbo(obs, a, k).mean() - td3.config.policy_threshold)
    spot_term = lambda a: lam_spot * state.behavior.loss(obs, a, k).mean()
    g_bosa, g_spot = jax.grad(bosa_term)(pi), jax.grad(spot_term)(pi)
    assert float(jnp.abs(g_spot).max()) > 0
    np.testing.assert_allclose(g_bosa, g_spot, rtol=1e-4, atol=1e-7 * float(jnp.abs(g_spot).max()))


def test_every_state_constraint_pulls_back_only_the_states_below_the_threshold(pieces):
    """policy_constraint="every_state" (Eq. 3's "for all s"): the constraint is the mean shortfall
    under ε_th, so states above it add nothing, and λ stops rising once no state is below it,
    where the batch-mean constraint (Eq. 4) would lower λ."""
    state, batch, _ = pieces
    obs, key, lam = batch["observations"], jax.random.PRNGKey(1), jnp.float32(0.5)
    k_drop, k_density = jax.random.split(key)
    log_beta = np.asarray(state.behavior.elbo(obs, state.td3.pi(state.td3.actor.params, obs, k_drop), k_density))
    threshold = float(np.median(log_beta))

    def actor(**changes):
        td3 = state.td3.replace(config=dataclasses.replace(state.td3.config, **changes))
        return bosa_algo.actor_loss(td3.actor.params, td3, batch, key, state.behavior, lam)

    (loss, metrics), (free, _) = actor(policy_constraint="every_state", policy_threshold=threshold), actor(policy_reg=False)
    shortfall = np.minimum(log_beta - threshold, 0.0).mean()
    assert shortfall < 0 and float(metrics["policy_shortfall"]) == pytest.approx(shortfall, rel=1e-4)
    assert float(loss - free) == pytest.approx(-0.5 * shortfall, rel=1e-4)

    def lam_after(constraint):
        td3 = state.td3.replace(config=dataclasses.replace(state.td3.config, policy_constraint=constraint, policy_threshold=float(log_beta.min()) - 50))
        moved = state.replace(td3=td3, lam=lam)
        for step in range(2):  # the second step updates the actor (policy delay 2)
            moved, _ = jax.jit(bosa_algo.update)(moved, batch, jax.random.PRNGKey(10 + step))
        return float(moved.lam)

    assert lam_after("every_state") == 0.5 and lam_after("mean") < 0.5
    with pytest.raises(ValueError, match="policy_constraint"):
        bosa_algo.init(key, None, bosa_algo.Config(policy_constraint="each"))


@pytest.mark.parametrize("deployed", [True, False])
def test_like_data_holds_the_policy_to_the_datas_own_shortfall(pieces, deployed):
    """policy_constraint="like_data": c is the policy's mean shortfall under ε_th (the dropout-free
    policy with constrain_deployed, the training-mode one without) minus the data's own actions'
    on the same batch and ELBO draw, and the dual step moves λ by -lr·c."""
    state, batch, _ = pieces
    obs, key, lam = batch["observations"], jax.random.PRNGKey(1), jnp.float32(0.5)
    k_drop, k_density = jax.random.split(key)
    elbo = lambda act: np.asarray(state.behavior.elbo(obs, act, k_density))
    params = state.td3.actor.params
    dropout_free, training_mode = elbo(state.td3.pi(params, obs)), elbo(state.td3.pi(params, obs, k_drop))
    policy, other = (dropout_free, training_mode) if deployed else (training_mode, dropout_free)
    data = elbo(batch["actions"])
    threshold = float(np.median(np.concatenate([policy, data])))
    expected = np.minimum(policy - threshold, 0.0).mean() - np.minimum(data - threshold, 0.0).mean()
    on_other_actor = np.minimum(other - threshold, 0.0).mean() - np.minimum(data - threshold, 0.0).mean()
    assert abs(expected - on_other_actor) > 1e-3  # the two actors give different constraints: the test can tell them apart
    config = dataclasses.replace(state.td3.config, policy_constraint="like_data", policy_threshold=threshold, constrain_deployed=deployed)
    td3 = state.td3.replace(config=config)
    free_td3 = td3.replace(config=dataclasses.replace(config, policy_reg=False))
    loss, metrics = bosa_algo.actor_loss(params, td3, batch, key, state.behavior, lam)
    free, _ = bosa_algo.actor_loss(params, free_td3, batch, key, state.behavior, lam)
    assert abs(expected) > 1e-3
    assert ("deployed_shortfall" in metrics) == deployed
    assert float(bosa_algo.constraint(config, metrics)) == pytest.approx(expected, rel=1e-4)
    assert float(loss - free) == pytest.approx(-0.5 * expected, rel=1e-4)
    moved = state.replace(td3=td3, lam=lam)
    for step in range(2):  # the second step updates the actor (policy delay 2)
        moved, logged = jax.jit(bosa_algo.update)(moved, batch, jax.random.PRNGKey(10 + step))
    c = float(bosa_algo.constraint(config, logged))
    assert c != 0 and float(moved.lam) == pytest.approx(0.5 - td3.config.lam_lr * c, rel=1e-5)


def test_keep_falls_passes_exactly_the_rows_just_before_a_fall(pieces):
    _, batch, _ = pieces
    to_fall = np.full(len(batch["domain"]), -1, np.int32)
    to_fall[-40:] = np.arange(40) % 8  # source rows 0..7 steps before a fall, the last 20 passing anyway
    to_fall[:10] = np.arange(10)  # target rows: left to the filter
    batch = {**batch, "steps_before_fall": jnp.asarray(to_fall), "transition_logp": batch["transition_logp"].at[:5].set(-5.0)}
    config = bosa_algo.Config()
    base = np.asarray(bosa_algo.td_weights(batch, config))
    kept = np.asarray(bosa_algo.td_weights(batch, dataclasses.replace(config, keep_falls=3)))
    near = (np.asarray(batch["domain"]) == 1) & (to_fall >= 0) & (to_fall < 3)
    np.testing.assert_array_equal(kept, np.where(near, 1.0, base))
    assert (base[near] == 0).sum() == 9  # cut source rows 0, 1 or 2 steps before a fall


def test_filter_target_false_passes_every_target_row_and_leaves_the_source_to_the_filter(pieces):
    _, batch, _ = pieces
    batch = {**batch, "transition_logp": batch["transition_logp"].at[:5].set(-5.0)}  # 5 target rows cut
    config = bosa_algo.Config()
    base = np.asarray(bosa_algo.td_weights(batch, config))
    passed = np.asarray(bosa_algo.td_weights(batch, dataclasses.replace(config, filter_target=False)))
    source = np.asarray(batch["domain"]) == 1
    assert (base[~source] == 0).sum() == 5 and np.all(passed[~source] == 1)
    np.testing.assert_array_equal(passed[source], base[source])


def test_keep_falls_reaches_the_batches_of_a_run(mix, tmp_path):
    """`bosa.columns` gives every batch `steps_before_fall`: with a filter that cuts every row,
    what passes is the source's falls (a third of the rows, each its own trajectory, fall in
    either domain; the target's stay cut)."""
    falls = np.arange(len(mix)) % 3 == 0
    data = mix.replace(terminals=falls, timeouts=~falls)
    algo = algos.get("bosa")
    tiny = ["vae_hidden=16", "hidden=16,16", "vae_steps=10", "transition_steps=10", "steps=1", "chunk=1", "filter_chunk=2048"]
    config, train_cfg = train.resolve(algo, [*tiny, "filter_threshold=1e9", "keep_falls=1"])
    train.train(algo, data, None, tmp_path, config, train_cfg, seed=0)
    metrics = np.genfromtxt(tmp_path / "metrics.csv", delimiter=",", names=True)
    assert metrics["pass_target"] == 0 and 0.2 < metrics["pass_source"] < 0.45


def test_phases_from_copies_the_finished_phases_a_run_shares_and_refuses_another_problem(mix, bosa_run, tmp_path):
    """`bosa train --phases-from RUN`: a variant of a run on its fitted ensemble, whatever code fitted it."""
    algo, _, out, _ = bosa_run
    sets = [*TINY, "transition_steps=1000", "filter_chunk=2048", "filter_threshold=-1.6"]
    config, train_cfg = train.resolve(algo, [*sets, "conservation=false", "steps=1000"])
    train.train(algo, mix, None, tmp_path / "variant", config, train_cfg, seed=0, reuse_phases=False, phases_from=out)
    result = json.loads((tmp_path / "variant" / "result.json").read_text())
    assert result["reused_phases"] == ["behavior", "transition"] and result["steps"] == 1000
    assert (tmp_path / "variant" / "columns-transition.npz").read_bytes() == (out / "columns-transition.npz").read_bytes()

    record = {"data": {"sha256": train.fingerprint(mix)}}
    main = api.Phase("main", 1, algo.init, algo.update)
    shares = lambda changes, seed=0: train._phases_from(out, algo, dataclasses.replace(config, **changes), train_cfg, seed, record, algo.phases(dataclasses.replace(config, **changes), main))
    assert shares({"filter_samples": 5}) == ("behavior",)  # another filter: the ensemble must be refitted
    with pytest.raises(train.UserError, match="seed 0 there, 1 here"):
        shares({}, seed=1)
    with pytest.raises(train.UserError, match="no pre-training phase"):
        shares({"vae_steps": 999})
