"""The mismatch oracle against the simulator: a dataset collected in the target env itself is
reproduced row by row, a shifted source is not, and rows it cannot restore are marked."""

import numpy as np
import pytest

from bosa import envs
from bosa.data import fingerprint, oracle
from bosa.errors import UserError
from bosa.zoo import collect


@pytest.fixture(autouse=True)
def _data(tmp_path, monkeypatch):
    monkeypatch.setenv("BOSA_DATA", str(tmp_path / "data"))


@pytest.mark.parametrize("env", ["hopper", "walker2d", "halfcheetah"])
def test_a_dataset_of_the_target_env_is_reproduced(env):
    ds = collect.load_named(f"{env}-medium", size=3000)
    truth = oracle.true_next(ds, env)
    ok = truth.restorable
    assert ok.mean() > 0.5
    err = np.abs(ds.next_observations[ok] - truth.next_observations[ok])
    assert np.median(err) < 1e-6 and err.max() < 1e-3  # float32 rows and a cold solver start
    assert np.isnan(truth.next_observations[~ok]).all()
    clip = oracle.RESTORABLE[env]
    if clip is not None:  # exactly the rows whose observed velocity sits on the clip are marked
        on_clip = (np.abs(ds.observations[:, envs.make(env).unwrapped.model.nq - 1 :]) >= clip).any(1)
        np.testing.assert_array_equal(~ok, on_clip)


def test_a_shifted_source_is_not_and_the_cache_returns_the_same_rows():
    target = collect.load_named("hopper-medium", size=2000)
    source = collect.load_named("hopper-mass-medium", size=2000)
    std = target.normalization()[1]
    same = oracle.squared_mismatch(target, oracle.true_next(target, "hopper"), std)
    truth = oracle.cached(source, "hopper", fingerprint(source))
    shifted = oracle.squared_mismatch(source, truth, std)
    assert np.nanmedian(shifted) > 1e4 * np.nanmedian(same)
    again = oracle.cached(source, "hopper", fingerprint(source))
    np.testing.assert_array_equal(again.next_observations, truth.next_observations)
    s = oracle.summary(shifted, truth.restorable, tolerance=0.0)
    assert s["rows"] == 2000 and s["unrestorable"] == int((~truth.restorable).sum()) and s["above"] == 1.0


def test_the_filter_tolerance_matches_a_decoder_of_fixed_std():
    d, beta, eps = 11, 0.5, np.log(0.2)
    tol = oracle.filter_tolerance(d, beta, eps)
    sigma2 = beta / 4
    log_t = lambda sq: -0.5 * sq / sigma2 - d / 2 * np.log(2 * np.pi * sigma2)
    assert log_t(tol) == pytest.approx(eps)
    assert log_t(0.99 * tol) > eps > log_t(1.01 * tol)


def test_targets_it_cannot_step_exactly_are_refused():
    ds = collect.load_named("hopper-medium", size=500)
    with pytest.raises(UserError, match="action noise"):
        oracle.true_next(ds, "hopper-joint")
    with pytest.raises(UserError, match="restores"):
        oracle.true_next(ds, "ant")
    with pytest.raises(UserError, match="dims"):
        oracle.true_next(ds, "walker2d")


def test_the_filter_controls_change_only_which_source_rows_pass():
    from bosa.algos import bosa as bosa_algo
    from bosa.data import SOURCE
    from bosa.zoo import load_mix

    mixed = load_mix("hopper-medium", 0.5, ["hopper-mass-medium"])
    source = mixed.domain == SOURCE
    logp = np.random.default_rng(0).normal(-1.0, 1.0, len(mixed)).astype(np.float32)  # a stand-in for the ensemble's
    config = bosa_algo.Config()
    learned = logp > config.filter_threshold
    truth = oracle.cached(mixed, "hopper", fingerprint(mixed))
    sq = oracle.squared_mismatch(mixed, truth, mixed.normalization()[1])
    known = source & truth.restorable
    for mode in ("oracle", "oracle-tolerance", "random"):
        cfg = bosa_algo.Config(filter_by=mode)
        passed = bosa_algo.main_columns(cfg, {"transition_logp": logp}, mixed, "hopper", 0)["filter_pass"] > 0.5
        np.testing.assert_array_equal(passed[~source], learned[~source])
        if mode != "random":  # the rows the oracle cannot check keep the ensemble's verdict
            np.testing.assert_array_equal(passed[source & ~truth.restorable], learned[source & ~truth.restorable])
        if mode == "oracle-tolerance":
            tol = oracle.filter_tolerance(mixed.obs_dim, cfg.kl_weight, cfg.filter_threshold)
            np.testing.assert_array_equal(passed[known], sq[known] <= tol)
            continue
        assert passed[source].sum() == learned[source].sum()
        if mode == "oracle":
            assert sq[known & passed].max() <= sq[known & ~passed].min()
        else:
            assert 0 < (passed & ~learned & source).sum() < source.sum()
    assert bosa_algo.main_columns(config, {"transition_logp": logp}, mixed, "hopper", 0) == {}


def test_a_source_of_the_targets_behavior_builds_from_its_name_with_its_mismatch_on_the_card():
    name = "hopper-friction=2-medium@hopper"
    assert collect.parse_name(name) == ("hopper-friction=2", "medium") and collect.behavior_of(name) == "hopper"
    assert collect.name_tag(name) == collect.name_tag("hopper-medium")  # hopper's own medium policy
    ds = collect.load_named(name, size=1500)
    card = ds.metadata
    assert card["env"] == "hopper-friction=2" and card["behavior"] == "hopper"
    assert card["policy"][0]["file"] == "hopper/medium.npz"
    truth = oracle.true_next(ds, "hopper")
    sq = oracle.squared_mismatch(ds, truth, ds.normalization()[1])
    assert card["oracle"]["mean"] == pytest.approx(float(sq[truth.restorable].mean())) and card["oracle"]["mean"] > 1e-3
    with pytest.raises(UserError, match="another env"):
        collect.parse_name("hopper-medium@walker2d")
    assert "oracle" not in collect.load_named("hopper-medium", size=500).metadata  # its own env: nothing to measure
