"""Zoo: SAC learns and resumes exactly; datasets are deterministic, carded, and hash-checked."""

import json
import os
import subprocess
import sys

import mujoco
import numpy as np
import pytest
from flax import serialization

from bosa import runlock
from bosa.errors import UserError
from bosa.zoo import collect, provenance, sac

TINY = sac.Config(hidden=64, batch=64, start_steps=1000, chunk=500, snapshot_every=1000, checkpoint_every=1000)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """3000 steps of SAC in hopper with a small net (seconds), its snapshots exported."""
    root = tmp_path_factory.mktemp("zoo")
    summary = sac.train("hopper", 3000, TINY, out=root / "run", progress=False, log=lambda m: None)
    collect.export("hopper", run_dir=root / "run", out_dir=root / "policies", k=2, log=lambda m: None)
    return root, summary


@pytest.fixture
def zoo_env(tiny_run, tmp_path, monkeypatch):
    root, _ = tiny_run
    monkeypatch.setenv("BOSA_ZOO_POLICIES", str(root / "policies"))
    monkeypatch.setenv("BOSA_DATA", str(tmp_path / "data"))
    return root


@pytest.mark.slow
def test_tiny_sac_improves_return(tiny_run):
    root, summary = tiny_run
    curve = sac.load_curve(root / "run")
    assert [c["step"] for c in curve] == [0, 1000, 2000, 3000]
    assert curve[0]["return_mean"] < 60  # the initial policy falls over at once
    assert max(c["return_mean"] for c in curve[1:]) > curve[0]["return_mean"] + 80
    assert (root / "run" / "curve.png").stat().st_size > 1000


@pytest.mark.slow
def test_resume_reaches_same_params(tmp_path):
    cfg = sac.Config(hidden=16, batch=32, start_steps=500, chunk=500, snapshot_every=500, checkpoint_every=500)
    quiet = lambda m: None
    sac.train("hopper-joint", 1500, cfg, out=tmp_path / "a", progress=False, log=quiet)
    sac.train("hopper-joint", 1000, cfg, out=tmp_path / "b", progress=False, log=quiet)
    with pytest.raises(UserError, match="--resume"):
        sac.train("hopper-joint", 1500, cfg, out=tmp_path / "b", progress=False, log=quiet)
    state_path = tmp_path / "b/state.msgpack"  # an older run, whose config lacks a later field, resumes with its default
    raw = serialization.msgpack_restore(state_path.read_bytes())
    meta = json.loads(raw["meta"])
    del meta["config"]["target_entropy"]
    state_path.write_bytes(serialization.msgpack_serialize({"state": raw["state"], "meta": json.dumps(meta)}))  # and no checksum yet
    sac.train("hopper-joint", 1500, cfg, out=tmp_path / "b", resume=True, progress=False, log=quiet)
    a = np.load(tmp_path / "a/snapshots/step0001500.npz")
    b = np.load(tmp_path / "b/snapshots/step0001500.npz")
    assert a.files == b.files
    for k in a.files:
        np.testing.assert_array_equal(a[k], b[k])


@pytest.mark.slow
def test_target_entropy_steers_the_temperature(tmp_path):
    """Above what a 3-dim squashed Gaussian can reach (3·log 2), the temperature rises; at -dim(A) it falls."""
    quiet = lambda m: None
    alphas = {}
    for target in (None, 6.0):
        cfg = sac.Config(hidden=16, batch=32, start_steps=500, chunk=500, snapshot_every=500,
                         checkpoint_every=500, target_entropy=target)
        sac.train("hopper", 1500, cfg, out=tmp_path / str(target), progress=False, log=quiet)
        alphas[target] = sac.load_curve(tmp_path / str(target))[-1]["metrics"]["alpha"]
    assert alphas[None] < 1.0 < alphas[6.0]  # log α starts at 0


@pytest.mark.slow
def test_manifest_lists_hashes_and_returns(zoo_env):
    man = collect.manifest("hopper")
    assert {"medium.npz", "expert.npz"} <= set(man["files"])
    for f, digest in man["files"].items():
        assert collect.sha256(zoo_env / "policies" / "hopper" / f) == digest
        assert np.load(zoo_env / "policies" / "hopper" / f)["params/Dense_0/kernel"].dtype == np.float16
    assert man["medium"]["step"] <= man["expert"]["step"]
    assert man["medium_matched"]["d4rl_mean_length"] == 457.25  # hopper-medium-v2: 10^6 rows in 2187 episodes
    assert man["steps"] == 3000 and man["training_seed"] == 0


def _curve(*returns):
    return [{"step": 10 * (i + 1), "return_mean": r} for i, r in enumerate(returns)]


def test_medium_matches_d4rl_lengths_returns_or_the_base_env_fraction(monkeypatch):
    """The export rule on a synthetic curve: `sampled(step, episodes)` stands for rollouts."""
    curve = _curve(100, 500, 900, 1200, 3000, 2900)
    fake = {10: (100, 30), 20: (500, 120), 30: (900, 450), 40: (1200, 700), 50: (3000, 1000), 60: (2800, 990)}
    sampled = lambda step, episodes=10: {"return_mean": fake[step][0], "length_mean": fake[step][1]}
    medium, expert, how = collect._pick("hopper", curve, sampled)
    assert expert["step"] == 50 and medium["step"] == 30 and how["d4rl_mean_length"] == 457.25  # 450 is closest
    medium, _, how = collect._pick("walker2d", curve, sampled)
    assert medium["step"] == 40 and how["d4rl_mean_length"] == 839.63  # 700 is closest to 840
    medium, _, how = collect._pick("halfcheetah", curve, sampled)  # every D4RL episode lasts 1000 steps
    assert medium["step"] == 40 and how == {"fraction_of_expert_training_return": 1 / 3}  # first >= 1000
    base = {"medium": {"stochastic_return_mean": 1000.0}, "expert": {"stochastic_return_mean": 2500.0}}
    monkeypatch.setattr(collect, "_require_manifest", lambda variant: base)
    medium, _, how = collect._pick("hopper-mass", curve, sampled)
    assert how["base_env_fraction_of_expert"] == 0.4 and medium["step"] == 40  # 0.4 * 3000 = 1200


def test_replay_ends_at_d4rls_episode_count_or_the_base_env_return_fraction(tmp_path, monkeypatch):
    """The medium-replay rule on a synthetic buffer: 10-step episodes whose return grows with time."""
    n = 30_000
    t = np.arange(n)
    ends = (t + 1) % 10 == 0
    np.savez(tmp_path / f"buffer-{n}.npz", obs=np.zeros((n, 1), np.float32), rew=(t / 3000).astype(np.float32), terminal=ends, timeout=np.zeros(n, bool))
    curve = [{"step": s, "return_mean": 0.0} for s in range(1000, n + 1, 1000)]
    end, how = collect._replay_end("hopper", tmp_path, curve, 25_000, 30_000, 100.0)
    assert end == 20_000 and how == {"d4rl_episodes": 2041, "buffer_episodes": 2000}  # hopper-medium-replay-v2: 2041
    end, _ = collect._replay_end("hopper", tmp_path, curve, 25_000, 12_000, 100.0)
    assert end == 12_000  # no later than the expert
    base = {"replay": {"episode_return_mean": 250.0}, "expert": {"stochastic_return_mean": 1000.0}}
    monkeypatch.setattr(collect, "_require_manifest", lambda variant: base)
    mean_return = lambda s: (t[:s] / 3000).reshape(-1, 10).sum(1).mean()  # the prefix's mean episode return
    end, how = collect._replay_end("hopper-mass", tmp_path, curve, 25_000, 30_000, 120.0)
    assert how["base_env_fraction_of_expert"] == 0.25 and end == min((c["step"] for c in curve), key=lambda s: abs(mean_return(s) - 30.0))
    assert 17_000 <= end <= 19_000  # a prefix whose mean return is 30 = 0.25 * 120
    base["replay"]["episode_return_mean"] = None  # a base export without the figure: the medium step
    assert collect._replay_end("hopper-mass", tmp_path, curve, 25_000, 30_000, 120.0) == (25_000, {"medium_step": 25_000})


@pytest.mark.slow
def test_data_make_is_deterministic_with_complete_card(zoo_env, tmp_path, monkeypatch, capsys):
    path = collect.make("hopper-medium", size=1500, seed=3)
    first = collect.load_named("hopper-medium", size=1500, seed=3)
    assert capsys.readouterr().err == ""  # cached: loaded silently
    monkeypatch.setenv("BOSA_DATA", str(tmp_path / "other"))
    again = collect.load_named("hopper-medium", size=1500, seed=3)
    assert "materializing hopper-medium: 1500 transitions, seed 3" in capsys.readouterr().err
    other_seed = collect.load_named("hopper-medium", size=1500, seed=4)
    for k, v in first.arrays().items():
        np.testing.assert_array_equal(v, again.arrays()[k])
    assert not np.array_equal(first.observations, other_seed.observations)
    card = json.loads(path.with_suffix(".json").read_text())
    for key in ("env", "shift", "quality", "policy", "returns", "size", "seed", "bosa_version", "machine", "sha256"):
        assert key in card, key
    assert card["machine"] == json.loads(json.dumps(provenance.machine())) and card["machine"]["mujoco"] == mujoco.__version__
    assert card["size"] == len(first) == 1500 and card["quality"] == "medium" and card["seed"] == 3
    assert card["policy"][0]["sha256"] == collect.manifest("hopper")["files"]["medium.npz"]
    assert first.timeouts[-1] or first.terminals[-1]  # ends at a trajectory boundary
    assert np.abs(first.actions).max() <= 1.0


@pytest.mark.slow
def test_medium_replay_and_medium_expert_layout(zoo_env):
    me = collect.load_named("hopper-medium-expert", size=2000)
    assert len(me) == 2000 and (me.timeouts[999] or me.terminals[999])
    medium, expert = collect.build("hopper-medium", 1000), collect.build("hopper-expert", 1000)
    np.testing.assert_array_equal(me.observations, np.concatenate([medium.observations, expert.observations]))
    mr = collect.load_named("hopper-medium-replay")  # default size: the true buffer's
    assert len(mr) == collect.manifest("hopper")["replay"]["size"]
    rnd = collect.load_named("hopper-random", size=1000)
    assert rnd.metadata["policy"] == "uniform random actions"


@pytest.mark.slow
def test_reexported_policies_are_not_served_stale_datasets(zoo_env, tmp_path, monkeypatch):
    first = collect.make("hopper-medium", size=300)
    policies = tmp_path / "policies"
    subprocess.run(["cp", "-r", str(zoo_env / "policies"), str(policies)], check=True)
    man = json.loads((policies / "hopper" / "manifest.json").read_text())
    man["steps"] += 1  # as a re-export after more training would change it
    (policies / "hopper" / "manifest.json").write_text(json.dumps(man))
    monkeypatch.setenv("BOSA_ZOO_POLICIES", str(policies))
    second = collect.make("hopper-medium", size=300)
    assert first.exists() and second.exists() and first != second
    row = next(r for r in collect.list_names() if r["name"] == "hopper-medium")
    assert row["cached"] == "size300-seed0"  # the stale file is not listed


@pytest.mark.slow
def test_corrupted_policy_is_refused(zoo_env, tmp_path, monkeypatch):
    policies = tmp_path / "policies"
    subprocess.run(["cp", "-r", str(zoo_env / "policies"), str(policies)], check=True)
    f = policies / "hopper" / "expert.npz"
    raw = bytearray(f.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    f.write_bytes(bytes(raw))
    monkeypatch.setenv("BOSA_ZOO_POLICIES", str(policies))
    with pytest.raises(UserError, match="sha256"):
        collect.load_named("hopper-expert", size=100)
    proc = subprocess.run(
        [sys.executable, "-m", "bosa.cli", "data", "make", "hopper-expert", "--size", "100"],
        capture_output=True, text=True, env={**os.environ},
    )
    assert proc.returncode == 2
    assert "sha256" in proc.stderr and "Traceback" not in proc.stderr
    assert not (collect.datasets_dir() / "hopper-expert").exists()


def test_names():
    names = {r["name"] for r in collect.list_names()}
    assert {"hopper-medium", "hopper-mass-medium-replay", "walker2d-joint-medium-expert", "halfcheetah-random"} <= names
    assert collect.parse_name("hopper-mass-medium-replay") == ("hopper-mass", "medium-replay")
    with pytest.raises(UserError):
        collect.parse_name("hopper-great")


def test_collection_does_not_depend_on_worker_processes():
    one = collect.collect("hopper-joint", None, 600, seed=5, n_envs=4, workers=1)
    two = collect.collect("hopper-joint", None, 600, seed=5, n_envs=4, workers=2)
    for k, v in one["arrays"].items():
        np.testing.assert_array_equal(v, two["arrays"][k])
    ends = one["arrays"]["terminals"] | one["arrays"]["timeouts"]
    assert ends[-1] and len(one["episode_returns"]) == ends.sum()


def test_episode_returns_are_those_of_the_kept_rows():
    """halfcheetah's envs all end at the time limit together: the step that crosses `size` ends
    episodes that the cut leaves out, and the card's counts must not include them."""
    got = collect.collect("halfcheetah", None, 5000, seed=0, n_envs=2, workers=1)
    ends = got["arrays"]["terminals"] | got["arrays"]["timeouts"]
    assert ends.sum() == 5 and len(got["episode_returns"]) == 5  # 3 steps of 2 envs end 6 episodes
    np.testing.assert_allclose(got["episode_returns"], got["arrays"]["rewards"].reshape(5, 1000).sum(1), rtol=1e-5)


def test_one_trainer_per_run_folder(tmp_path):
    with runlock.hold(tmp_path / "run"), pytest.raises(UserError, match="is being trained by"):
        sac.train("hopper", 500, TINY, out=tmp_path / "run", progress=False, log=lambda m: None)
