"""Every bad input to the CLI ends in one `error:` line and exit 2, and leaves nothing on disk.

The table runs `bosa` in-process (`cli.main()`, as the console script does). Almost every case
fails before anything is compiled, so the whole table takes seconds, not minutes.
"""

import errno
import json
import os
import shutil
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from bosa import atomic, cli
from bosa.data import Dataset, save, validate
from bosa.engine import rundir
from hopper_controller import rollouts

TINY = ["--set", "hidden=8,8", "--set", "steps=20", "--set", "chunk=10", "--set", "eval_every=0", "--set", "eval_episodes=1"]


def _edit_minari(root: Path, name: str, change) -> None:
    """A copy of the good Minari dataset with its metadata.json edited by `change`."""
    shutil.copytree(root / "good-v0", root / name)
    path = root / name / "data" / "metadata.json"
    meta = json.loads(path.read_text())
    change(meta)
    path.write_text(json.dumps(meta))


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("inputs")
    good = rollouts(200)
    save(good, root / "good.npz")
    save(good, root / "good-v0")
    arrays = good.arrays()

    def variant(name, metadata=good.metadata, **changes):
        save(Dataset(**{**arrays, **changes}, metadata=metadata), root / name)

    big = arrays["observations"].copy()
    big[3, 2] = 1e30
    variant("big-obs.npz", observations=big)
    variant("big-reward.npz", rewards=np.where(np.arange(200) == 5, 1e30, arrays["rewards"]))
    variant("nan-reward.npz", rewards=np.where(np.arange(200) == 5, np.nan, arrays["rewards"]))
    variant("meta-list.npz", metadata=[1, 2])
    variant("meta-int.npz", metadata=7)
    variant("env-7.npz", metadata={"env": 7})
    variant("no-env.npz", metadata={})
    np.savez(root / "scalar-obs.npz", **{**arrays, "observations": np.float32(1.0)})
    rng = np.random.default_rng(0)
    other = {k: rng.uniform(-1, 1, (200, 17 if "obs" in k else 6)).astype(np.float32) for k in ("observations", "next_observations", "actions")}
    save(Dataset(**{**arrays, **other}, metadata={"env": "walker2d"}), root / "walker.npz")
    _edit_minari(root, "not-json-v0", lambda m: m.update(bosa_metadata="{not json"))
    _edit_minari(root, "episodes-v0", lambda m: m.update(total_episodes=5))
    _edit_minari(root, "arrow-v0", lambda m: m.update(data_format="arrow"))
    (root / "latin1.toml").write_bytes('out = "caf\xe9"\n'.encode("latin-1"))
    (root / "a-file").write_text("not a folder\n")
    (root / "taken.npz").mkdir()
    return root


def _read_only(monkeypatch, where: Path):
    """Folders below `where` cannot be made, as on a read-only filesystem."""
    real = Path.mkdir

    def mkdir(self, *args, **kwargs):
        if self.is_relative_to(where):
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(self))
        return real(self, *args, **kwargs)

    monkeypatch.setattr(Path, "mkdir", mkdir)


def _full_disk(monkeypatch, where: Path):
    monkeypatch.setattr(shutil, "disk_usage", lambda path: SimpleNamespace(total=10**9, used=10**9 - 4096, free=4096))


def _train(*args, target="good.npz"):
    return ["train", "--algo", "bc", "--target", f"{{d}}/{target}", "--out", "{out}", *TINY, *args]


CASES = {  # name -> (argv with {d} the inputs folder and {out} a path that must stay absent, setup)
    # settings the CLI cannot parse
    "steps-not-a-number": _train("--steps", "abc"),
    "unknown-option": _train("--stpes", "5"),
    "unknown-set-key": _train("--set", "alhpa=3"),
    "set-without-value": _train("--set", "chunk"),
    "set-int-as-float": _train("--set", "chunk=1.5"),
    "unknown-algo": ["train", "--algo", "nope", "--target", "{d}/good.npz", "--out", "{out}"],
    "no-target": ["train", "--algo", "bc", "--out", "{out}"],
    # settings out of range
    "steps-0": _train("--steps", "0"),
    "steps-negative": _train("--steps", "-5"),
    "batch-size-0": _train("--set", "batch_size=0"),
    "chunk-0": _train("--set", "chunk=0"),
    "chunk-negative": _train("--set", "chunk=-3"),
    "eval-episodes-0": _train("--set", "eval_episodes=0"),
    "eval-every-negative": _train("--set", "eval_every=-1"),
    "checkpoint-every-negative": _train("--set", "checkpoint_every=-1"),
    "target-ratio-2": _train("--set", "target_ratio=2"),
    "seed-huge": _train("--seed", "99999999999999999999"),
    "seed-negative": _train("--seed", "-1"),
    "lr-negative": _train("--set", "lr=-1"),
    "lr-nan": _train("--set", "lr=nan"),
    "hidden-0": _train("--set", "hidden=0,8"),
    "dropout-1": _train("--set", "dropout=1"),
    "discount-above-1": ["train", "--algo", "td3bc", "--target", "{d}/good.npz", "--out", "{out}", *TINY, "--set", "discount=1.5"],
    "target-fraction-0": _train("--target-fraction", "0"),
    "unknown-env": _train("--env", "nope"),
    # settings that only the data can refute (the run folder is made, then removed)
    "target-ratio-without-source": _train("--set", "target_ratio=0.5"),
    # datasets
    "missing-target": _train(target="missing.npz"),
    "huge-observation": _train(target="big-obs.npz"),
    "huge-reward": _train(target="big-reward.npz"),
    "nan-reward": _train(target="nan-reward.npz"),
    "metadata-list": _train(target="meta-list.npz"),
    "metadata-int": _train(target="meta-int.npz"),
    "metadata-env-7": _train(target="env-7.npz"),
    "metadata-without-env": _train(target="no-env.npz"),
    "scalar-observations": _train(target="scalar-obs.npz"),
    "source-other-dims": _train("--source", "{d}/walker.npz"),
    "validate-metadata-list": ["data", "validate", "{d}/meta-list.npz"],
    "validate-env-7": ["data", "validate", "{d}/env-7.npz"],
    "info-metadata-list": ["data", "info", "{d}/meta-list.npz"],
    "info-minari-metadata-not-json": ["data", "info", "{d}/not-json-v0"],
    "info-minari-wrong-episode-count": ["data", "info", "{d}/episodes-v0"],
    "info-minari-arrow": ["data", "info", "{d}/arrow-v0"],
    "convert-metadata-list-to-minari": ["data", "convert", "{d}/meta-list.npz", "{out}-v0"],
    # output paths
    "out-is-a-file": ["train", "--algo", "bc", "--target", "{d}/good.npz", "--out", "{d}/a-file", *TINY],
    "out-is-dev-null": ["train", "--algo", "bc", "--target", "{d}/good.npz", "--out", "/dev/null", *TINY],
    "out-read-only": (_train(), _read_only),
    "convert-into-a-folder": ["data", "convert", "{d}/good.npz", "{d}/taken.npz"],
    "convert-read-only": (["data", "convert", "{d}/good.npz", "{out}/d.npz"], _read_only),
    "convert-hdf5-full-disk": (["data", "convert", "{d}/good.npz", "{out}.hdf5"], _full_disk),
    "convert-minari-full-disk": (["data", "convert", "{d}/good.npz", "{out}-v0"], _full_disk),
    # sweeps
    "sweep-not-utf8": ["sweep", "{d}/latin1.toml"],
    "sweep-workers-0": ["sweep", "{d}/latin1.toml", "--workers", "0"],
}


def _leftovers(*roots: Path) -> list[Path]:
    return [p for root in roots for p in root.rglob("*") if p.name.endswith(".tmp") or p.name.startswith(".bosa-")]


@pytest.mark.parametrize("case", CASES)
def test_a_bad_input_is_one_error_line_exit_2_and_nothing_on_disk(case, files, tmp_path, monkeypatch, capsys):
    argv, setup = CASES[case] if isinstance(CASES[case], tuple) else (CASES[case], None)
    out = tmp_path / "out"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    if setup:
        setup(monkeypatch, tmp_path)
    before = sorted(files.iterdir())
    monkeypatch.setattr(sys, "argv", ["bosa", *(a.format(d=files, out=out) for a in argv)])
    with pytest.raises(SystemExit) as exit_:
        cli.main()
    err = capsys.readouterr().err
    lines = err.splitlines()  # a run's plan may come first: what it will do, before data is mixed
    assert exit_.value.code == 2, err
    assert [line for line in lines if line.startswith("error: ")] == lines[-1:], err
    assert lines[0].startswith(("error: ", "plan: ")), err
    assert "Traceback" not in err and ".tmp" not in err, err
    assert not any(p.name.startswith("out") for p in tmp_path.iterdir()), sorted(tmp_path.iterdir())
    assert sorted(files.iterdir()) == before and _leftovers(files, tmp_path) == []


def test_the_table_is_large():
    assert len(CASES) >= 30


def test_every_problem_of_a_dataset_is_its_own_error_line(files, tmp_path, monkeypatch, capsys):
    arrays = rollouts(200).arrays()
    arrays["rewards"][4], arrays["actions"][2, 1] = np.nan, 1.5
    np.savez(tmp_path / "two.npz", **arrays)
    monkeypatch.setattr(sys, "argv", ["bosa", "train", "--algo", "bc", "--target", str(tmp_path / "two.npz"), "--out", str(tmp_path / "run")])
    with pytest.raises(SystemExit) as exit_:
        cli.main()
    lines = capsys.readouterr().err.splitlines()
    assert exit_.value.code == 2 and len(lines) == 2 and all(line.startswith(f"error: {tmp_path / 'two.npz'}: ") for line in lines)


def test_messages_name_what_is_wrong(files, tmp_path, monkeypatch, capsys):
    def error(*argv):
        monkeypatch.setattr(sys, "argv", ["bosa", *(str(a).format(d=files, out=tmp_path / "run") for a in argv)])
        with pytest.raises(SystemExit):
            cli.main()
        return capsys.readouterr().err

    assert "obs/act dims 17/6, the target 11/3" in error(*_train("--source", "{d}/walker.npz"))
    assert str(files / "taken.npz") in error("data", "convert", files / "good.npz", files / "taken.npz")
    assert "batch_size must be at least 1, got 0" in error("train", "--algo", "bc", "--target", files / "good.npz", "--set", "batch_size=0")
    assert "--steps" in error("train", "--algo", "bc", "--target", files / "good.npz", "--steps", "abc")


def test_huge_magnitudes_and_scalars_are_named_plainly():
    data = rollouts(50)
    data.observations[7, 1] = -3e7
    data.rewards[9] = 2e6
    assert validate(data) == [
        "'observations' has 1 values beyond ±1e+06 (first at row 7: -3e+07); no MuJoCo env here produces such magnitudes",
        "'rewards' has 1 values beyond ±1e+06 (first at row 9: 2e+06); no MuJoCo env here produces such magnitudes",
    ]
    assert validate({**rollouts(50).arrays(), "observations": np.float32(1.0)}) == ["'observations' should be 2-D, got a scalar"]
    assert validate(rollouts(50).replace(metadata=[1])) == ["metadata should be a JSON object, got list"]
    assert validate(rollouts(50).replace(metadata={"env": 7})) == ["metadata 'env' should be a string, got 7"]


def test_a_failed_checkpoint_write_leaves_no_temp_file(tmp_path, monkeypatch):
    def full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(OSError, match="No space left"):
        atomic.write_bytes(tmp_path / "checkpoints" / "main.ckpt", b"x" * 100)
    assert list((tmp_path / "checkpoints").iterdir()) == []


def test_a_run_starts_by_removing_stale_temp_files(tmp_path):
    record = {"algo": "bc", "config": {}, "train": {"steps": 10, "chunk": 10}, "data": {}}
    assert rundir.prepare_dir(tmp_path, record, False, {}) is False
    (tmp_path / "checkpoints").mkdir()
    stale = [tmp_path / "checkpoints" / ".main.ckpt.tmp", tmp_path / ".metrics.csv.tmp"]
    for path in stale:
        path.write_bytes(b"half a checkpoint")
    assert rundir.prepare_dir(tmp_path, record, True, {}) is True
    assert not any(p.exists() for p in stale)
