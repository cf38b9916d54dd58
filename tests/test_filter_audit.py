"""BOSA's filter audit on a real (tiny) BOSA run: every figure it promises is there, and each one
is what its definition says on the run's own rows."""

import json

import numpy as np
import pytest

from bosa import filter_audit, train
from bosa.results import suites, tables
from bosa.data import SOURCE, fingerprint, oracle
from bosa.zoo import collect, load_mix

TINY = [
    "hidden=8,8", "steps=20", "chunk=10", "eval_every=0", "eval_episodes=1", "vae_steps=20", "transition_steps=20",
    "vae_hidden=16", "ensemble=2", "filter_samples=2", "transition_holdout=0.2",
]  # fmt: skip


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("audit")
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("BOSA_DATA", str(root / "data"))
        target = collect.make("hopper-medium", size=3000)
        source = collect.make("hopper-mass-medium", size=3000)
        out = train.run("bosa", str(target), 0.5, [str(source)], sets=TINY, out=root / "run", progress=False)
        mixed = load_mix(collect._load(target), 0.5, [collect._load(source)])
        yield out, mixed, json.loads((out / "filter.json").read_text())


@pytest.mark.slow
def test_the_audit_is_written_with_every_figure(run):
    out, mixed, audit = run
    assert (out / "filter.png").stat().st_size > 10_000
    rates = audit["pass"]
    assert set(rates) == {"target_fitted", "target_holdout", "source", "target_outside"}
    assert all(0 <= v <= 1 for v in rates.values())
    assert len(audit["oracle"]["detection"]) == len(filter_audit.TAU_FRACTIONS)
    bins = audit["novelty"]["bins"]
    assert sum(b["rows"] for b in bins) == int((mixed.domain == SOURCE).sum())
    assert all(a["to"] == b["from"] for a, b in zip(bins, bins[1:]))


@pytest.mark.slow
def test_its_rates_and_detection_are_those_of_the_stored_column(run):
    out, mixed, audit = run
    with np.load(out / "columns-transition.npz") as f:
        passed = f["transition_logp"] > audit["threshold"]
    source = mixed.domain == SOURCE
    assert audit["pass"]["source"] == pytest.approx(passed[source].mean())
    truth = oracle.cached(mixed, "hopper", fingerprint(mixed))
    sq = oracle.squared_mismatch(mixed, truth, mixed.normalization()[1])
    known = source & truth.restorable
    for d in audit["oracle"]["detection"]:
        bad = sq[known] > d["tau"]
        assert d["positives"] == int(bad.sum())
        if bad.any() and (~passed[known]).any():
            assert d["recall"] == pytest.approx((~passed[known])[bad].mean())
            assert d["precision"] == pytest.approx(bad[~passed[known]].mean())


def test_auroc_is_the_probability_a_positive_outscores_a_negative():
    score = np.array([0.1, 0.4, 0.35, 0.8, 0.8])
    positive = np.array([False, False, True, True, False])
    pairs = [(p, n) for p in score[positive] for n in score[~positive]]
    expected = np.mean([1.0 if p > n else 0.5 if p == n else 0.0 for p, n in pairs])
    assert filter_audit.auroc(score, positive) == pytest.approx(expected)
    assert filter_audit.auroc(score, np.zeros(5, bool)) is None


def test_nearest_distance_is_brute_force():
    rng = np.random.default_rng(0)
    q, p = rng.normal(size=(300, 5)), rng.normal(size=(700, 5))
    brute = np.sqrt(((q[:, None] - p[None]) ** 2).sum(-1)).min(1)
    np.testing.assert_allclose(filter_audit.nearest_distance(q, p, block=64), brute, rtol=1e-4, atol=1e-4)


@pytest.mark.slow
def test_the_report_shows_each_audit_over_seeds(run):
    out, _, audit = run
    cell = lambda seed: suites.Cell("hopper", "bosa", seed, {"filter": audit}, out, "bosa", ("hopper-mass-medium",))
    (row,) = tables.filter_audits([cell(0), cell(1)])
    assert row["n"] == "2" and row["pass: fitted / held-out / outside / source, %"].endswith(f"{100 * audit['pass']['source']:.1f}")
    assert tables.filter_audits([suites.Cell("hopper", "spot-mix", 0, {}, out, "spot", ("s",))]) == []
