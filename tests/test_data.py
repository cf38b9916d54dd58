"""Datasets: formats round-trip bit-exactly, validation messages, subsets, mixing, the data CLI."""

import os
import re
import subprocess
import sys

import gymnasium as gym
import h5py
import minari
import numpy as np
import pytest
from typer.testing import CliRunner

from bosa.cli import app, main
from bosa.data import FIELDS, Dataset, ValidationError, check, concat, load, save, validate
from bosa.data.formats import complete


def trajectories(lengths, ends, seed=0, obs_dim=11, act_dim=3, metadata=None) -> Dataset:
    """Chained trajectories (next_obs[i] == obs[i+1] inside each), ending in 'terminal', 'timeout' or 'none'."""
    rng = np.random.default_rng(seed)
    parts = []
    for length, end in zip(lengths, ends):
        states = rng.normal(size=(length + 1, obs_dim)).astype(np.float32)
        flags = np.zeros((2, length), bool)
        flags[0, -1], flags[1, -1] = end == "terminal", end == "timeout"
        parts.append((states[:-1], states[1:], flags[0], flags[1]))
    n = sum(lengths)
    return Dataset(
        observations=np.concatenate([p[0] for p in parts]),
        actions=rng.uniform(-1, 1, (n, act_dim)),
        rewards=rng.normal(size=n),
        next_observations=np.concatenate([p[1] for p in parts]),
        terminals=np.concatenate([p[2] for p in parts]),
        timeouts=np.concatenate([p[3] for p in parts]),
        metadata=metadata if metadata is not None else {"env": "hopper", "quality": "medium", "seed": 3},
    )


def toy(seed=0, **kw) -> Dataset:
    """Terminal and timeout ends, a cut-off last trajectory, a -0.0 and a next_obs that breaks the chain."""
    ds = trajectories((7, 5, 9, 4), ("terminal", "timeout", "terminal", "none"), seed=seed, **kw)
    ds.observations[3, 0] = -0.0
    ds.next_observations[2, 0] = 0.0  # observations[3, 0] is -0.0: equal as floats, different bits
    ds.next_observations[10] += 1.0  # as if two pieces were joined inside an episode
    return ds


def assert_same(a: Dataset, b: Dataset):
    """Bit-exact equality of every array (and domain labels) and equal metadata."""
    for k in (*FIELDS, "domain"):
        x, y = getattr(a, k), getattr(b, k)
        if x is None or y is None:
            assert x is None and y is None, k
            continue
        assert x.dtype == y.dtype and x.shape == y.shape, k
        assert x.tobytes() == y.tobytes(), k
    assert a.metadata == b.metadata


@pytest.fixture
def minari_root(tmp_path, monkeypatch):
    root = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    return root


TARGETS = ["d.hdf5", "d.h5", "d.npz", "PATH/ds-v0", "test/ds-v0"]


def resolve(target, tmp_path):
    """File and Minari-path targets live in tmp_path; a Minari id is used as is."""
    if target.startswith("PATH/"):
        return str(tmp_path / target[5:])
    return target if "/" in target else str(tmp_path / target)


@pytest.mark.parametrize("target", TARGETS)
@pytest.mark.parametrize("mixed", [False, True], ids=["plain", "mixed"])
def test_round_trip_bit_exact(target, mixed, tmp_path, minari_root):
    ds = concat(toy(0), toy(1, metadata={"env": "hopper-mass"})) if mixed else toy(0)
    path = resolve(target, tmp_path)
    save(ds, path)
    assert_same(ds, load(path))
    if target.startswith("test/"):
        assert (minari_root / "test" / "ds-v0" / "data" / "metadata.json").is_file()


def test_round_trip_through_every_format(tmp_path, minari_root):
    ds = concat(toy(0), toy(1))
    chain = [tmp_path / "a.npz", "bosa/a-v0", tmp_path / "a.hdf5", tmp_path / "b-v0", tmp_path / "b.npz"]
    current = ds
    for target in chain:
        save(current, target)
        current = load(target)
    assert_same(ds, current)


def test_minari_episodes_are_cut_where_next_obs_breaks_the_chain(tmp_path):
    save(toy(0), tmp_path / "ds-v0")
    mds = minari.MinariDataset(tmp_path / "ds-v0" / "data")
    # ends at 2 (0.0 vs -0.0), 6 (terminal), 10 (chain break), 11 (timeout), 20 (terminal), 24 (end)
    assert [len(ep) for ep in mds.iterate_episodes()] == [3, 4, 4, 1, 9, 4]


def test_minari_records_the_env(tmp_path, minari_root):
    save(toy(0, metadata={"env": "hopper-mass"}), "test/hm-v0")
    mds = minari.load_dataset("test/hm-v0")
    assert mds.env_spec.id == "bosa/Shifted-v0" and mds.env_spec.kwargs == {"variant": "hopper-mass"}
    assert mds.action_space == gym.spaces.Box(-1, 1, (3,), np.float32)


def test_minari_never_overwrites(tmp_path):
    save(toy(0), tmp_path / "ds-v0")
    with pytest.raises(ValueError, match="already exists"):
        save(toy(1), tmp_path / "ds-v0")
    assert_same(toy(0), load(tmp_path / "ds-v0"))


@pytest.mark.parametrize("target", ["d.hdf5", "d.npz", "PATH/ds-v0"])
def test_failed_write_leaves_nothing(target, tmp_path):
    ds = toy(0, metadata={"env": "hopper", "bad": object()})  # not JSON-serializable
    with pytest.raises(TypeError):
        save(ds, resolve(target, tmp_path))
    assert list(tmp_path.iterdir()) == []


def write_h5(path, arrays, **attrs):
    with h5py.File(path, "w") as f:
        for k, v in arrays.items():
            f.create_dataset(k, data=v)
        f.attrs.update(attrs)


def test_d4rl_file_written_with_h5py(tmp_path):
    ref = toy(0, metadata={})
    path = tmp_path / "hopper-medium-v2.hdf5"
    with h5py.File(path, "w") as f:
        for k in FIELDS:
            f.create_dataset(k, data=getattr(ref, k), compression="gzip")
        f.create_dataset("infos/qpos", data=np.zeros((len(ref), 6)))
        f.create_dataset("metadata/algorithm", data=b"SAC")
        f.create_dataset("metadata/iteration", data=np.int64(5))
        f.create_dataset("metadata/policy/fc0/weight", data=np.ones((4, 4)))
        f["metadata"].attrs["seed"] = 7
    ds = load(path)
    assert_same(ref.replace(metadata={"d4rl": {"algorithm": "SAC", "iteration": 5, "seed": 7}}), ds)
    for target in ("copy.npz", "copy.hdf5", "PATH/copy-v0"):
        save(ds, resolve(target, tmp_path))
        assert_same(ds, load(resolve(target, tmp_path)))


# Rows 0-2: an episode ending in a terminal; 3-5: one cut at 3 steps; 6-7: cut off by the end of the file.
LAYOUT = trajectories((3, 3, 2), ("terminal", "timeout", "none"), seed=5, metadata={})
O = LAYOUT.observations


def expected(rows, next_obs, timeout_rows):
    """The completed arrays: `rows` kept, with these next observations and timeouts (new indices)."""
    d = LAYOUT
    return {
        "observations": O[rows],
        "actions": d.actions[rows],
        "rewards": d.rewards[rows],
        "next_observations": next_obs,
        "terminals": d.terminals[rows],
        "timeouts": np.isin(np.arange(len(rows)), timeout_rows),
    }


BASIC = ("observations", "actions", "rewards", "terminals")
INCOMPLETE = {  # keys in the file, max_episode_steps, what completion must give
    # episodes end only at the terminal: 3-7 is one episode, and its last row has no successor
    "no-next-no-timeouts": (BASIC, None, expected([0, 1, 2, 3, 4, 5, 6], O[[1, 2, 2, 4, 5, 6, 7]], [6])),
    "no-next-no-timeouts-max-steps": (BASIC, 3, expected([0, 1, 2, 3, 4, 6], O[[1, 2, 2, 4, 5, 7]], [4, 5])),
    "no-next": ((*BASIC, "timeouts"), None, expected([0, 1, 2, 3, 4, 6], O[[1, 2, 2, 4, 5, 7]], [4, 5])),
    # timeouts where next_obs[i] != obs[i+1] (row 5) and at the end of the data (row 7)
    "no-timeouts": ((*BASIC, "next_observations"), None, {**LAYOUT.arrays(), "timeouts": np.isin(np.arange(8), [5, 7])}),
}


@pytest.mark.parametrize("case", INCOMPLETE)
def test_d4rl_file_without_next_obs_or_timeouts(case, tmp_path):
    keys, max_steps, want = INCOMPLETE[case]
    path = tmp_path / "old.hdf5"
    write_h5(path, {k: getattr(LAYOUT, k) for k in keys})
    ds = load(path, max_episode_steps=max_steps)
    for k in FIELDS:
        np.testing.assert_array_equal(getattr(ds, k), want[k], err_msg=k)
    assert set(ds.metadata["completed"]) == {"timeouts", "next_observations"} - set(keys)
    save(ds, tmp_path / "completed.npz")
    assert_same(ds, load(tmp_path / "completed.npz"))


def test_complete_leaves_complete_arrays_alone():
    arrays = toy(0).arrays()
    assert complete(arrays) == (arrays, {})


def test_minari_dataset_made_by_data_collector(minari_root, tmp_path):
    env = minari.DataCollector(gym.make("Hopper-v5", max_episode_steps=25))
    env.action_space.seed(0)
    for seed in range(3):
        env.reset(seed=seed)
        done = False
        while not done:
            _, _, terminated, truncated, _ = env.step(env.action_space.sample())
            done = terminated or truncated
    with pytest.warns(UserWarning):  # minari asks for author, code permalink, ...
        env.create_dataset("test/hopper-random-v0", algorithm_name="random", description="test")
    env.close()

    ds = load("test/hopper-random-v0")
    episodes = list(minari.load_dataset("test/hopper-random-v0").iterate_episodes())
    f32 = lambda parts: np.concatenate(parts).astype(np.float32)  # noqa: E731
    np.testing.assert_array_equal(ds.observations, f32([ep.observations[:-1] for ep in episodes]))
    np.testing.assert_array_equal(ds.next_observations, f32([ep.observations[1:] for ep in episodes]))
    np.testing.assert_array_equal(ds.actions, f32([ep.actions for ep in episodes]))
    np.testing.assert_array_equal(ds.rewards, f32([ep.rewards for ep in episodes]))
    np.testing.assert_array_equal(ds.terminals, np.concatenate([ep.terminations for ep in episodes]))
    np.testing.assert_array_equal(ds.timeouts, np.concatenate([ep.truncations for ep in episodes]))
    assert len(ds.episode_bounds()) == 3 and ds.metadata["minari"]["dataset_id"] == "test/hopper-random-v0"
    assert validate(ds, "hopper") == []
    assert_same(ds, load(minari_root / "test" / "hopper-random-v0"))
    for target in ("m.hdf5", "m.npz", "PATH/m-v0", "test/copy-v0"):
        save(ds, resolve(target, tmp_path))
        assert_same(ds, load(resolve(target, tmp_path)))


def broken(change):
    arrays = {k: v.copy() for k, v in toy(0).arrays().items()}
    change(arrays)
    return arrays


def _set(key, index, value):
    def change(a):
        a[key][index] = value

    return change


PROBLEMS = {  # arrays, env variant, the one problem reported
    "missing key": (lambda: {k: v for k, v in toy(0).arrays().items() if k != "actions"}, None, "missing key 'actions'"),
    "length mismatch": (
        lambda: {**toy(0).arrays(), "rewards": np.zeros(24, np.float32)},
        None,
        "length mismatch: 'rewards' has 24 rows but 'observations' has 25",
    ),
    "shape": (
        lambda: {**toy(0).arrays(), "rewards": np.zeros((25, 1), np.float32)},
        None,
        "'rewards' should be 1-D, got shape (25, 1)",
    ),
    "nan": (lambda: broken(_set("rewards", 4, np.nan)), None, "'rewards' has 1 NaN/inf values (first at row 4)"),
    "inf": (
        lambda: broken(_set("next_observations", (6, 2), np.inf)),
        None,
        "'next_observations' has 1 NaN/inf values (first at row 6)",
    ),
    "action bounds": (
        lambda: broken(_set("actions", (2, 1), 1.5)),
        None,
        "actions out of bounds [-1, 1]: 1 values (first at row 2, dim 1: 1.5)",
    ),
    "action bounds of env": (
        lambda: broken(_set("actions", (9, 0), -1.25)),
        "hopper-mass",
        "actions out of bounds [-1, 1]: 1 values (first at row 9, dim 0: -1.25)",
    ),
    "flags": (
        lambda: {**toy(0).arrays(), "terminals": np.full(25, 0.5)},
        None,
        "'terminals' has values other than 0/1 (first at row 0: 0.5)",
    ),
    "obs dim": (
        lambda: toy(0, obs_dim=10).arrays(),
        "hopper",
        "observation dim 10 does not match env 'hopper' (expects 11)",
    ),
    "action dim": (lambda: toy(0, act_dim=6).arrays(), "hopper", "action dim 6 does not match env 'hopper' (expects 3)"),
    "empty": (
        lambda: {k: np.zeros((0, 3) if k in ("observations", "next_observations", "actions") else 0) for k in FIELDS},
        None,
        "dataset is empty (0 transitions)",
    ),
}


@pytest.mark.parametrize("case", PROBLEMS)
def test_each_validation_error(case):
    make, variant, message = PROBLEMS[case]
    assert validate(make(), variant) == [message]
    with pytest.raises(ValidationError, match=re.escape(message)) as err:
        check(make(), variant, source="x.npz")
    assert err.value.problems == [f"x.npz: {message}"]


def test_valid_data_has_no_problems():
    assert validate(toy(0)) == [] and validate(toy(0), "hopper") == []
    assert validate(toy(0, obs_dim=17, act_dim=6), "walker2d-joint") == []


def test_every_problem_is_listed_and_file_problems_too(tmp_path):
    arrays = broken(lambda a: (_set("rewards", 0, np.nan)(a), _set("actions", (1, 1), 2.0)(a)))
    np.savez(tmp_path / "bad.npz", **{k: v for k, v in arrays.items() if k != "terminals"})
    with pytest.raises(ValidationError) as err:
        load(tmp_path / "bad.npz")
    assert [p.split(": ", 1)[1] for p in err.value.problems] == [
        "missing key 'terminals'",
        "'rewards' has 1 NaN/inf values (first at row 0)",
        "actions out of bounds [-1, 1]: 1 values (first at row 1, dim 1: 2)",
    ]


def many_trajectories(n=300, seed=0) -> Dataset:
    lengths = np.random.default_rng(seed).integers(5, 60, n)
    ends = ["terminal" if i % 3 else "timeout" for i in range(n)]
    return trajectories(lengths, ends, seed=seed, obs_dim=2, act_dim=1)


def test_subset_is_seeded_whole_trajectories_and_about_the_fraction():
    ds = many_trajectories()
    episodes = {ds.observations[a].tobytes(): (a, b) for a, b in ds.episode_bounds()}
    for fraction in (0.05, 0.1, 0.3, 0.5):
        sub = ds.subset(fraction, seed=1)
        assert_same(sub, ds.subset(fraction, seed=1))
        other = ds.subset(fraction, seed=2)
        assert not (len(other) == len(sub) and np.array_equal(other.observations, sub.observations))
        assert fraction * len(ds) <= len(sub) < fraction * len(ds) + 60
        for a, b in sub.episode_bounds():
            start, end = episodes[sub.observations[a].tobytes()]
            assert end - start == b - a
            np.testing.assert_array_equal(sub.observations[a:b], ds.observations[start:end])
            np.testing.assert_array_equal(sub.rewards[a:b], ds.rewards[start:end])
        assert sub.metadata["subset"] == {"fraction": fraction, "seed": 1}


def test_steps_before_fall_counts_down_to_terminals_only():
    falls = [6, 5, 4, 3, 2, 1, 0]  # toy trajectories of 7 (falls), 5 (times out), 9 (falls), 4 (cut off)
    expected = np.array(falls + [-1] * 5 + list(range(8, -1, -1)) + [-1] * 4)
    np.testing.assert_array_equal(toy(0).steps_before_fall(), expected)
    cut_off = toy(0).take(np.arange(20))  # a trajectory cut off just before its terminal row never falls
    np.testing.assert_array_equal(cut_off.steps_before_fall(), np.r_[expected[:12], [-1] * 8])
    mix = concat(cut_off, toy(1))  # the target's cut-off end must not count down to the source's fall
    np.testing.assert_array_equal(mix.steps_before_fall(), np.r_[cut_off.steps_before_fall(), expected])


def test_concat_labels_domains_and_keeps_trajectories_apart():
    target, source = toy(0), toy(1)  # target's last trajectory is cut off (no terminal, no timeout)
    mix = concat(target, source)
    np.testing.assert_array_equal(mix.domain, np.r_[np.zeros(len(target)), np.ones(len(source))].astype(np.int8))
    np.testing.assert_array_equal(mix.observations, np.concatenate([target.observations, source.observations]))
    assert mix.episode_bounds() == target.episode_bounds() + [
        (a + len(target), b + len(target)) for a, b in source.episode_bounds()
    ]
    assert mix.metadata["mix"]["target"] == target.metadata
    with pytest.raises(ValueError, match="dims"):
        concat(target, toy(1, obs_dim=5))


def test_normalization_statistics():
    ds = toy(0)
    mean, std = ds.normalization()
    np.testing.assert_allclose(mean, ds.observations.mean(0))
    np.testing.assert_allclose(std, ds.observations.std(0) + 1e-3)


def test_cli_info_validate_convert(tmp_path):
    runner = CliRunner()
    src = tmp_path / "d.hdf5"
    save(concat(toy(0), toy(1)), src)
    result = runner.invoke(app, ["data", "info", str(src)])
    assert result.exit_code == 0, result.output
    assert "transitions" in result.output and "25 target / 25 source" in result.output
    result = runner.invoke(app, ["data", "validate", str(src), "--env", "hopper"])
    assert result.exit_code == 0 and result.output.startswith("ok:"), result.output
    for out in ("d.npz", "d-v0", "e.h5"):
        result = runner.invoke(app, ["data", "convert", str(src), str(tmp_path / out)])
        assert result.exit_code == 0, result.output
        assert_same(load(src), load(tmp_path / out))


def cli(*args):
    return subprocess.run([sys.executable, "-m", "bosa.cli", *map(str, args)], capture_output=True, text=True)


@pytest.mark.slow
def test_cli_lists_every_problem_and_writes_nothing(tmp_path):
    bad = broken(lambda a: (_set("rewards", 0, np.nan)(a), _set("actions", (1, 1), 2.0)(a)))
    np.savez(tmp_path / "bad.npz", **bad)
    for command in (("validate", tmp_path / "bad.npz"), ("convert", tmp_path / "bad.npz", tmp_path / "out.hdf5")):
        proc = cli("data", *command)
        assert proc.returncode == 2
        lines = proc.stderr.splitlines()
        assert len(lines) == 2 and all(line.startswith(f"error: {tmp_path / 'bad.npz'}: ") for line in lines)
    assert sorted(os.listdir(tmp_path)) == ["bad.npz"]


@pytest.mark.parametrize("case", ["missing", "not-hdf5", "existing-minari", "bad-id"])
def test_cli_bad_input_is_one_line_and_no_output(case, tmp_path, monkeypatch, capsys):
    save(toy(0), tmp_path / "good.npz")
    (tmp_path / "junk.hdf5").write_bytes(b"not an hdf5 file")
    save(toy(0), tmp_path / "taken-v0")
    src, dst = {
        "missing": ("nope.npz", "out.npz"),
        "not-hdf5": ("junk.hdf5", "out.npz"),
        "existing-minari": ("good.npz", "taken-v0"),
        "bad-id": ("good.npz", "no-version"),  # not a path, so a Minari id, which needs -v<N>
    }[case]
    before = sorted(os.listdir(tmp_path))
    dst = dst if case == "bad-id" else tmp_path / dst
    monkeypatch.setattr(sys, "argv", ["bosa", "data", "convert", str(tmp_path / src), str(dst)])
    with pytest.raises(SystemExit) as exit_:
        main()  # the console script's entry point, as `bosa` runs it
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and err.startswith("error: "), err
    assert sorted(os.listdir(tmp_path)) == before
    assert_same(toy(0), load(tmp_path / "taken-v0"))
