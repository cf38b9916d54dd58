"""Every algorithm's short run gives the numbers recorded in `golden.json`.

The record pins what a refactor must not change: a tiny `bosa train` of each algorithm (every
pre-training phase and the main phase, a target and a source file) ends with the same
parameters (sum of absolute values per phase checkpoint), the same last logged metrics and the
same evaluation. The tolerance absorbs the last-bit differences between CPUs (FMA, libm), not
a change of arithmetic. `BOSA_WRITE_GOLDEN=1 pytest tests/test_golden.py` rewrites the record.
"""

import csv
import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest
from flax import serialization

from bosa import cli
from bosa.data import save
from hopper_controller import rollouts

GOLDEN = Path(__file__).parent / "golden.json"
ENGINE = ["steps=40", "chunk=20", "batch_size=16", "eval_every=0", "eval_episodes=1", "checkpoint_every=0"]
TINY = {
    "bc": ["hidden=16,16"],
    "td3bc": ["hidden=16,16"],
    "spot": ["hidden=16,16", "vae_hidden=16", "vae_steps=40", "vae_batch_size=16"],
    "bosa": ["hidden=16,16", "vae_hidden=16", "vae_steps=40", "vae_batch_size=16", "transition_steps=40", "ensemble=2", "filter_samples=2"],
    "bcq": ["hidden=16,16", "vae_hidden=16"],
    "cql": ["hidden=16,16", "bc_steps=20", "n_actions=2"],
    "iql": ["hidden=16,16"],
    "finetune": ["hidden=16,16"],
    "mopo": ["hidden=16,16", "model_hidden=16,16", "model_steps=40", "model_batch_size=16", "ensemble=3", "elites=2", "rollout_batch=8", "retain_updates=40"],
    "mabe": ["hidden=16,16", "model_hidden=16,16", "model_steps=40", "model_batch_size=16", "ensemble=3", "elites=2", "rollout_batch=8", "retain_updates=40", "prior_hidden=16,16", "prior_steps=40", "prior_batch_size=16"],
    "dara": ["hidden=16,16", "vae_hidden=16", "classifier_hidden=16,16", "classifier_steps=40", "classifier_batch_size=16", "classifier_chunk=256"],
}


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    root = tmp_path_factory.mktemp("golden-data")
    save(rollouts(600, seed=0), root / "target.npz")
    save(rollouts(600, noise=0.2, seed=1), root / "source.npz")
    return root


def _float_sum(tree) -> float:
    leaves = [np.asarray(x) for x in _leaves(tree)]
    return float(sum(np.abs(x.astype(np.float64)).sum() for x in leaves if np.issubdtype(x.dtype, np.floating)))


def _leaves(tree):
    if isinstance(tree, dict):
        for v in tree.values():
            yield from _leaves(v)
    elif isinstance(tree, (list, tuple)):
        for v in tree:
            yield from _leaves(v)
    else:
        yield tree


def _last_row(path: Path) -> dict:
    rows = list(csv.DictReader(path.open()))
    return {k: float(v) for k, v in rows[-1].items() if k != "updates_per_s"}


def _digest(run: Path) -> dict:
    out = {}
    for ckpt in sorted((run / "checkpoints").glob("*.ckpt")):
        state = serialization.msgpack_restore(ckpt.read_bytes())["state"]
        out[f"params:{ckpt.stem}"] = _float_sum(state)
    for log in sorted(run.glob("metrics*.csv")) + [run / "evals.csv"]:
        for k, v in _last_row(log).items():
            out[f"{log.stem}:{k}"] = v
    return out


FAST = ("bc", "iql", "td3bc")  # the quickest to compile, in the fast tier; the full suite checks every algorithm


@pytest.mark.parametrize("algo", [a if a in FAST else pytest.param(a, marks=pytest.mark.slow) for a in sorted(TINY)])
def test_a_short_run_gives_the_recorded_numbers(algo, files, tmp_path, monkeypatch):
    run = tmp_path / algo
    argv = ["bosa", "train", "--algo", algo, "--target", str(files / "target.npz"), "--source", str(files / "source.npz"), "--out", str(run), "--no-reuse"]
    for item in ENGINE + TINY[algo]:
        argv += ["--set", item]
    monkeypatch.setattr(sys, "argv", argv)
    try:
        cli.main()
    except SystemExit as exit:
        assert exit.code in (0, None)
    got = _digest(run)
    record = json.loads(GOLDEN.read_text()) if GOLDEN.exists() else {}
    if os.environ.get("BOSA_WRITE_GOLDEN"):
        record[algo] = got
        GOLDEN.write_text(json.dumps(record, indent=1, sort_keys=True) + "\n")
        return
    want = record[algo]
    assert sorted(got) == sorted(want)
    for key in want:
        np.testing.assert_allclose(got[key], want[key], rtol=1e-4, atol=1e-6, err_msg=f"{algo} {key}", equal_nan=True)


@pytest.mark.slow
def test_a_short_zoo_sac_run_gives_the_recorded_numbers(tmp_path):
    from bosa.zoo import sac

    config = sac.Config(hidden=32, batch=32, start_steps=200, chunk=100, snapshot_every=300, checkpoint_every=300, eval_episodes=1)
    sac.train("hopper", 300, config, out=tmp_path / "zoo", progress=False, log=lambda msg: None)
    state = serialization.msgpack_restore((tmp_path / "zoo" / "state.msgpack").read_bytes())["state"]
    got = {"params": _float_sum(state)}
    record = json.loads(GOLDEN.read_text())
    if os.environ.get("BOSA_WRITE_GOLDEN"):
        record["zoo-sac"] = got
        GOLDEN.write_text(json.dumps(record, indent=1, sort_keys=True) + "\n")
        return
    np.testing.assert_allclose(got["params"], record["zoo-sac"]["params"], rtol=1e-4)
