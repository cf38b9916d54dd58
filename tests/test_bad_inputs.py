"""Every bad input to the CLI ends in one `error:` line and exit 2, and leaves nothing on disk.

The table runs `bosa` in-process (`cli.main()`, as the console script does). Almost every case
fails before anything is compiled, so the whole table takes seconds, not minutes.
"""

import errno
import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import h5py
import jax
import numpy as np
import pytest
from flax import serialization

from bosa import atomic, checkpoint, cli, files as bosa_files, schema, train
from bosa.results import ledger
from bosa.data import Dataset, save, validate
from bosa.engine import rundir
from hopper_controller import rollouts

TINY = ["--set", "hidden=8,8", "--set", "batch_size=16", "--set", "steps=20", "--set", "chunk=10", "--set", "eval_every=0", "--set", "eval_episodes=1"]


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
    (root / "loop.npz").symlink_to(root / "loop.npz")
    (root / "dangling.npz").symlink_to(root / "gone.npz")
    _bad_values(root, arrays)
    _runs(root)
    _sweeps(root)
    return root


def _bad_values(root: Path, arrays: dict):
    """Datasets whose values are wrong whatever their dtype: integer and float16 arrays too."""
    n = len(arrays["rewards"])
    ints = {"actions": np.full((n, 3), 5, np.int64), "observations": np.full((n, 11), 10**12, np.int64)}
    for key, value in ints.items():
        np.savez(root / f"int-{key}.npz", **{**arrays, key: value})
        with h5py.File(root / f"int-{key}.hdf5", "w") as f:
            for k, v in {**arrays, key: value}.items():
                f[k] = v
    np.savez(root / "f16-actions.npz", **{**arrays, "actions": np.full((n, 3), 5, np.float16)})
    np.savez(root / "f16-inf-obs.npz", **{**arrays, "observations": np.full((n, 11), np.inf, np.float16)})
    np.savez(root / "int-rewards.npz", **{**arrays, "rewards": np.full(n, 10**9, np.int64)})
    for key, value in ints.items():
        shutil.copytree(root / "good-v0", root / f"int-{key}-v0")
        with h5py.File(root / f"int-{key}-v0" / "data" / "main_data.hdf5", "r+") as f:
            for episode in f.values():  # observations: rounded, the last (a next observation only) huge
                new = np.full(episode[key].shape, 5, np.int64) if key == "actions" else np.round(episode[key][()]).astype(np.int64)
                new[-1] = new[-1] if key == "actions" else 10**12
                del episode[key]
                episode[key] = new
    with h5py.File(root / "meta-7.hdf5", "w") as f:
        for k, v in arrays.items():
            f[k] = v
        f.attrs["metadata"] = 7


RUN_SETS = ["hidden=8,8", "batch_size=16", "steps=20", "chunk=10", "checkpoint_every=10", "eval_every=0", "eval_episodes=1"]


def _runs(root: Path):
    """A finished tiny run, and copies damaged as a disk, a crash or a hand edit would."""
    train.run("bc", str(root / "good.npz"), out=root / "run", sets=RUN_SETS, progress=False)
    ckpt = Path("checkpoints") / "main.ckpt"

    def variant(name, change, drop_previous=False):
        shutil.copytree(root / "run", root / name)
        change(root / name)
        if drop_previous:
            checkpoint.previous(root / name / ckpt).unlink()

    def flip(run):
        raw = bytearray((run / ckpt).read_bytes())
        raw[len(raw) // 2] ^= 0x40
        (run / ckpt).write_bytes(bytes(raw))

    def cut(run, name=ckpt):
        raw = (run / name).read_bytes()
        (run / name).write_bytes(raw[: len(raw) // 2])

    def config(change):
        def edit(run):
            record = json.loads((run / "config.json").read_text())
            change(record)
            (run / "config.json").write_text(json.dumps(record))
        return edit

    variant("run-flipped", flip)
    variant("run-flipped-alone", flip, drop_previous=True)
    variant("run-truncated", cut)
    variant("run-truncated-alone", cut, drop_previous=True)
    variant("run-config-truncated", lambda run: cut(run, "config.json"))
    variant("run-config-list", lambda run: (run / "config.json").write_text("[1, 2]"))
    variant("run-config-no-obs-dim", config(lambda r: r["data"].pop("obs_dim")))
    variant("run-config-no-algo", config(lambda r: r.pop("algo")))
    variant("run-config-seed-text", config(lambda r: r.update(seed="zero")))
    variant("run-config-unknown-key", config(lambda r: r.update(colour="blue")))
    variant("run-config-unknown-algo", config(lambda r: r.update(algo="nope")))
    variant("run-config-hidden-text", config(lambda r: r["config"].update(hidden="8,8")))
    variant("run-config-unknown-field", config(lambda r: r["config"].update(alhpa=3)))
    variant("run-config-steps-negative", config(lambda r: r["train"].update(steps=-5)))
    variant("run-config-shape", config(lambda r: r["config"].update(hidden=[8, 16])))
    variant("run-config-no-target", config(lambda r: r["data"].pop("target")))
    for name in ("good", "config-truncated", "result-truncated"):
        (root / f"reports-{name}").mkdir()
        shutil.copytree(root / ("run-config-truncated" if name == "config-truncated" else "run"), root / f"reports-{name}" / "seed0")
    cut(root / "reports-result-truncated" / "seed0", "result.json")
    _ledger(root)


def _ledger(root: Path):
    """Ledger cells whose summary.json or request.json was cut short or edited."""
    request = ledger.request("bc", str(root / "good.npz"), 1.0, [], RUN_SETS, "paper", 0, None)
    summary = {"final_score": 1.0, "last_k_mean": 1.0, "k": 3, "evaluations": 1, "steps": 20}
    for name, damage in {
        "edited-score": lambda cell: _replace(cell / "summary.json", '"final_score": ', '"final_score": 1'),
        "damaged-evals": lambda cell: _replace(cell / "evals.csv", "\n", "\n9"),
        "edited-request": lambda cell: _replace(cell / "request.json", '"seed": 0', '"seed": 1'),
    }.items():
        cell = root / f"ledger-{name}" / "paper" / "suite" / "task" / "bc" / "seed0"
        ledger.write(root / "run", cell, request, commit="0" * 40)
        schema.check_cell(cell)  # as written: intact
        damage(cell)
    for name, files in {
        "truncated-summary": {"summary.json": '{"final_score": 1', "request.json": json.dumps(request)},
        "summary-text-score": {"summary.json": json.dumps({**summary, "final_score": "high"}), "request.json": json.dumps(request)},
        "truncated-request": {"summary.json": json.dumps(summary), "request.json": '{"algo": "bc"'},
        "request-no-set": {"summary.json": json.dumps(summary), "request.json": json.dumps({k: v for k, v in request.items() if k != "set"})},
    }.items():
        cell = root / f"ledger-{name}" / "paper" / "suite" / "task" / "bc" / "seed0"
        shutil.copytree(root / "run", cell, ignore=shutil.ignore_patterns("checkpoints", "tb", "*.json"))
        shutil.copy(root / "run" / "config.json", cell / "config.json")
        for file, text in files.items():
            (cell / file).write_text(text)


def _replace(path: Path, old: str, new: str):
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new, 1))


SWEEPS = {  # name -> a sweep spec with one wrong value
    "runs-5": "runs = 5",
    "tasks-5": 'tasks = 5\n[runs.a]\nalgo = "bc"\ntarget = "x"',
    "defaults-5": 'defaults = 5\n[runs.a]\nalgo = "bc"\ntarget = "x"',
    "out-5": 'out = 5\n[runs.a]\nalgo = "bc"\ntarget = "x"',
    "seeds-text": 'seeds = "0"\n[runs.a]\nalgo = "bc"\ntarget = "x"',
    "run-not-a-table": "[runs]\na = 5",
    "algo-5": "[runs.a]\nalgo = 5\ntarget = \"x\"",
    "fraction-text": '[runs.a]\nalgo = "bc"\ntarget = "x"\ntarget_fraction = "abc"',
    "steps-float": '[runs.a]\nalgo = "bc"\ntarget = "x"\nsteps = 1.5',
    "set-a-string": '[runs.a]\nalgo = "bc"\ntarget = "x"\nset = "chunk=10"',
    "sources-a-string": '[runs.a]\nalgo = "bc"\ntarget = "x"\nsources = "x.npz"',
    "defaults-set-a-string": '[defaults]\nset = "chunk=10"\n[runs.a]\nalgo = "bc"\ntarget = "x"',
    "grid-without-shifts": '[task_grid]\nenvs = ["hopper"]\nqualities = ["medium"]\n[runs.a]\nalgo = "bc"',
    "grid-envs-a-string": '[task_grid]\nenvs = "hopper"\nshifts = ["mass"]\nqualities = ["medium"]\n[runs.a]\nalgo = "bc"',
    "task-target-5": '[tasks.t]\ntarget = 5\n[runs.a]\nalgo = "bc"',
}


def _sweeps(root: Path):
    for name, text in SWEEPS.items():
        (root / f"sweep-{name}.toml").write_text(text + "\n")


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


def _read_only_mount(monkeypatch, where: Path):
    """A small read-only mount: no folder can be written, and little space is free."""
    _full_disk(monkeypatch, where)
    real = os.access
    monkeypatch.setattr(os, "access", lambda path, mode, **kw: False if Path(path).is_relative_to(where) and mode & os.W_OK else real(path, mode, **kw))


def _train(*args, target="good.npz", algo="bc"):
    return ["train", "--algo", algo, "--target", f"{{d}}/{target}", "--out", "{out}", *TINY, *args]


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
    **{f"sweep-{name}": ["sweep", f"{{d}}/sweep-{name}.toml"] for name in SWEEPS},
    **{f"sweep-{name}-dry-run": ["sweep", f"{{d}}/sweep-{name}.toml", "--dry-run"] for name in SWEEPS},
    # text settings, checked with the others before any phase trains (or a plan is shown)
    "spot-density-foo": _train("--set", "density=foo", algo="spot"),
    "spot-density-foo-show-plan": _train("--set", "density=foo", "--show-plan", algo="spot"),
    "bosa-policy-term-show-plan": _train("--set", "policy_term=lagrangain", "--show-plan", algo="bosa"),
    "bosa-value-bound": _train("--set", "value_bound=nope", algo="bosa"),
    "mopo-termination-show-plan": _train("--set", "termination=hoper", "--show-plan", algo="mopo"),
    "mabe-prior-rows": _train("--set", "prior_rows=some", algo="mabe"),
    # questionable numbers
    "hidden-empty": _train("--set", "hidden="),
    "spot-lam-negative": _train("--set", "lam=-5", algo="spot"),
    "td3bc-noise-clip-negative": _train("--set", "noise_clip=-1", algo="td3bc"),
    "cql-min-q-weight-negative": _train("--set", "min_q_weight=-1", algo="cql"),
    "batch-size-huge": _train("--set", "batch_size=1000000000000"),
    "batch-larger-than-the-data": _train("--set", "batch_size=100000"),
    "spot-vae-batch-larger-than-the-data": _train("--set", "vae_batch_size=1000", algo="spot"),
    # augmentations
    "noise-nan": _train("--source", "noise:nan"),
    "noise-negative": _train("--source", "noise:-1"),
    "noise-inf": _train("--source", "noise:inf"),
    "noise-0": _train("--source", "noise:0"),
    "noise-text": _train("--source", "noise:loud"),
    # values wrong whatever their dtype
    **{f"train-{name}": _train(target=name) for name in ("int-actions.npz", "int-observations.npz", "int-actions.hdf5", "int-observations.hdf5", "int-actions-v0", "int-observations-v0", "f16-actions.npz", "f16-inf-obs.npz", "int-rewards.npz")},
    "validate-int-actions": ["data", "validate", "{d}/int-actions.npz"],
    "validate-int-observations-minari": ["data", "validate", "{d}/int-observations-v0"],
    "convert-int-actions": ["data", "convert", "{d}/int-actions.hdf5", "{out}.npz"],
    "info-hdf5-metadata-int": ["data", "info", "{d}/meta-7.hdf5"],
    "train-hdf5-metadata-int": _train(target="meta-7.hdf5"),
    # paths that are not dataset files
    "target-symlink-loop": _train(target="loop.npz"),
    "target-dangling-symlink": _train(target="dangling.npz"),
    "target-a-folder": _train(target="taken.npz"),
    "convert-read-only-small-disk": (["data", "convert", "{d}/good.npz", "{out}/d.npz"], _read_only_mount),
    # damaged checkpoints
    "eval-flipped-checkpoint": ["eval", "{d}/run-flipped"],
    "eval-flipped-checkpoint-no-previous": ["eval", "{d}/run-flipped-alone"],
    "resume-flipped-checkpoint-no-previous": ["train", "--out", "{d}/run-flipped-alone", "--resume"],
    "eval-truncated-checkpoint": ["eval", "{d}/run-truncated"],
    "resume-truncated-checkpoint-no-previous": ["train", "--out", "{d}/run-truncated-alone", "--resume"],
    "eval-episodes-0": ["eval", "{d}/run", "--episodes", "0"],
    # hand-edited config.json
    **{f"{command}-{edit}": argv(edit) for command, argv in {
        "eval": lambda e: ["eval", f"{{d}}/run-{e}"],
        "resume": lambda e: ["train", "--out", f"{{d}}/run-{e}", "--resume", "--steps", "40"],
        "phases-from": lambda e: _train("--phases-from", f"{{d}}/run-{e}"),
    }.items() for edit in ("config-truncated", "config-list", "config-no-obs-dim", "config-no-algo", "config-seed-text",
                           "config-unknown-key", "config-unknown-algo", "config-hidden-text", "config-unknown-field",
                           "config-steps-negative")},
    "eval-config-shape": ["eval", "{d}/run-config-shape"],
    "resume-config-shape": ["train", "--out", "{d}/run-config-shape", "--resume", "--steps", "40"],
    "resume-config-no-target": ["train", "--out", "{d}/run-config-no-target", "--resume"],
    # reports
    "report-last-negative": ["report", "{d}/reports-good", "--last", "-2"],
    "report-last-0": ["report", "{d}/reports-good", "--last", "0"],
    "report-config-truncated": ["report", "{d}/reports-config-truncated"],
    "report-result-truncated": ["report", "{d}/reports-result-truncated"],
    **{f"report-ledger-{name}": ["report", f"{{d}}/ledger-{name}"] for name in ("truncated-summary", "summary-text-score", "truncated-request", "request-no-set", "edited-score", "damaged-evals", "edited-request")},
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
    before = _contents(files)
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
    assert _contents(files) == before and _leftovers(files, tmp_path) == []


def _contents(root: Path) -> dict:
    """Every file below `root` (links not followed) with its bytes' hash: what a command must not change."""
    found = {}
    for folder, dirs, names in os.walk(root):
        for name in set(names) - {".lock"}:  # a run's lock records its last holder
            path = Path(folder, name)
            found[path] = "link" if path.is_symlink() else hashlib.sha256(path.read_bytes()).hexdigest()
        found.update({Path(folder, d): "folder" for d in dirs})
    return found


def test_the_table_is_large():
    assert len(CASES) >= 100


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
    data = {"n_target": 10, "n_source": 0, "obs_dim": 11, "act_dim": 3, "sha256": "0" * 64}
    record = {"algo": "bc", "seed": 0, "env": "hopper", "config": {}, "train": {"steps": 10, "chunk": 10}, "data": data}
    assert rundir.prepare_dir(tmp_path, record, False, {}) is False
    (tmp_path / "checkpoints").mkdir()
    stale = [tmp_path / "checkpoints" / ".main.ckpt.tmp", tmp_path / ".metrics.csv.tmp"]
    for path in stale:
        path.write_bytes(b"half a checkpoint")
    assert rundir.prepare_dir(tmp_path, record, True, {}) is True
    assert not any(p.exists() for p in stale)


def _bosa(monkeypatch, capsys, *argv) -> tuple[int, str]:
    monkeypatch.setattr(sys, "argv", ["bosa", *map(str, argv)])
    with pytest.raises(SystemExit) as exit_:
        cli.main()
    return exit_.value.code, capsys.readouterr().err


def test_messages_name_the_file_and_the_key(files, monkeypatch, capsys):
    error = lambda *argv: _bosa(monkeypatch, capsys, *argv)[1]
    assert f"{files / 'run-flipped' / 'checkpoints' / 'main.ckpt'}: damaged" in error("eval", files / "run-flipped")
    assert "main.ckpt.prev (step 10) is intact: --resume goes on from it" in error("eval", files / "run-flipped")
    assert "main.ckpt: damaged or cut short" in error("eval", files / "run-truncated-alone")
    assert f"{files / 'run-config-no-obs-dim' / 'config.json'}: missing key 'data.obs_dim'" in error("eval", files / "run-config-no-obs-dim")
    assert "'seed' should be an integer, got 'zero'" in error("eval", files / "run-config-seed-text")
    assert "'config.hidden' should be a list of integers, got '8,8'" in error("eval", files / "run-config-hidden-text")
    assert "unknown key 'config.alhpa'" in error("eval", files / "run-config-unknown-field")
    assert "config.json: train.steps must be at least 1, got -5" in error("eval", files / "run-config-steps-negative")
    assert "config.json does not match its checkpoints" in error("eval", files / "run-config-shape")
    assert "density must be one of elbo, iwae, got 'foo'" in error(*(a.format(d=files, out=files / "x") for a in _train("--set", "density=foo", algo="spot")))
    assert "--source noise:nan: the amplitude must be a positive number" in error(*(a.format(d=files, out=files / "x") for a in _train("--source", "noise:nan")))
    assert "a batch of 100,000 rows is larger than the 200 all rows" in error(*(a.format(d=files, out=files / "x") for a in _train("--set", "batch_size=100000")))
    assert "'actions' out of bounds" in error("data", "validate", files / "int-actions.npz") or "actions out of bounds [-1, 1]: 600 values" in error("data", "validate", files / "int-actions.npz")
    assert "'observations' has 2200 values beyond ±1e+06" in error("data", "validate", files / "int-observations.hdf5")
    assert "root attribute 'metadata' should be a JSON string, got int" in error("data", "info", files / "meta-7.hdf5")
    assert "is a symbolic link loop" in error("data", "info", files / "loop.npz")
    assert "is a folder, not a dataset file" in error("data", "info", files / "taken.npz")
    assert "summary.json: not valid JSON" in error("report", files / "ledger-truncated-summary")
    assert "'final_score' should be a number, got 'high'" in error("report", files / "ledger-summary-text-score")
    assert "summary.json: checksum mismatch with checksums.json" in error("report", files / "ledger-edited-score")
    assert "evals.csv: checksum mismatch with checksums.json" in error("report", files / "ledger-damaged-evals")
    assert "--last must be at least 1, got -2" in error("report", files / "reports-good", "--last", "-2")
    assert "'set' should be a list of strings, got 'chunk=10' (write set = [\"chunk=10\"])" in error("sweep", files / "sweep-set-a-string.toml", "--dry-run")
    assert "run 'a': 'target_fraction' should be a number, got 'abc'" in error("sweep", files / "sweep-fraction-text.toml", "--dry-run")
    assert "task_grid: needs shifts" in error("sweep", files / "sweep-grid-without-shifts.toml", "--dry-run")
    assert "'runs' should be a table of tables, got 5" in error("sweep", files / "sweep-runs-5.toml", "--dry-run")


def test_a_flipped_checkpoint_byte_resumes_from_the_previous_checkpoint(files, tmp_path, monkeypatch, capsys):
    shutil.copytree(files / "run-flipped", tmp_path / "run")
    code, err = _bosa(monkeypatch, capsys, "train", "--out", tmp_path / "run", "--resume", "--no-progress")
    assert code in (0, None), err
    assert f"note: {tmp_path / 'run' / 'checkpoints' / 'main.ckpt'}: damaged; resuming from the previous checkpoint (step 10)" in err
    state = lambda run: serialization.msgpack_restore((run / "checkpoints" / "main.ckpt").read_bytes())["state"]
    same = lambda a, b: all(np.array_equal(x, y) for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True))
    assert same(state(tmp_path / "run"), state(files / "run"))  # the same final state as before the damage
    assert checkpoint.intact(tmp_path / "run" / "checkpoints" / "main.ckpt")


def test_checkpoints_carry_a_checksum_and_older_ones_still_load(tmp_path):
    state = {"w": np.arange(6, dtype=np.float32)}
    checkpoint.save(tmp_path / "a.ckpt", state, step=3)
    raw = (tmp_path / "a.ckpt").read_bytes()
    old = serialization.msgpack_restore(raw)
    del old["sha256"]
    (tmp_path / "old.ckpt").write_bytes(serialization.msgpack_serialize(old))  # as bosa wrote them before checksums
    assert checkpoint.load(tmp_path / "old.ckpt", state)[1] == {"step": 3}
    for i in range(len(raw)):  # any flipped byte
        damaged = bytearray(raw)
        damaged[i] ^= 1
        (tmp_path / "b.ckpt").write_bytes(bytes(damaged))
        with pytest.raises(checkpoint.DamagedCheckpoint, match="b.ckpt"):
            checkpoint.load(tmp_path / "b.ckpt", state)
    checkpoint.save(tmp_path / "a.ckpt", state, step=4)
    assert checkpoint.load_meta(checkpoint.previous(tmp_path / "a.ckpt")) == {"step": 3}


def test_a_write_on_a_full_disk_names_the_file(tmp_path, monkeypatch):
    def full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(OSError) as err:
        atomic.write_bytes(tmp_path / "result.json", b"{}")
    assert err.value.filename == str(tmp_path / "result.json") and err.value.errno == errno.ENOSPC


def test_staging_left_by_a_dead_writer_is_swept_by_the_next_write(files, tmp_path):
    writer = subprocess.Popen(["true"])
    gone = writer.wait() or writer.pid  # a writer that has exited
    dead_file, dead_folder = tmp_path / f".bosa-{gone}-0a1b-x.npz", tmp_path / f".bosa-{gone}-0a1b-d-v0"
    live = tmp_path / f".bosa-{os.getpid()}-0a1b-x.npz"
    dead_file.write_bytes(b"half"), dead_folder.mkdir(), live.write_bytes(b"mine")
    save(rollouts(50), tmp_path / "y.npz")
    assert not dead_file.exists() and not dead_folder.exists() and live.exists()
    assert not any(p.name.startswith(".bosa-") for p in tmp_path.iterdir() if p != live)


def test_a_damaged_cached_dataset_is_built_again(tmp_path, monkeypatch):
    from bosa.zoo import collect

    monkeypatch.setenv("BOSA_DATA", str(tmp_path))
    path = collect.cache_path("hopper-random", 300, 0)
    path.parent.mkdir(parents=True)
    save(rollouts(300), path)
    assert collect.to_build("hopper-random", 300) == 0
    path.write_bytes(path.read_bytes()[:-100])  # cut short, as by a killed copy
    assert collect.to_build("hopper-random", 300) == 300
    save(rollouts(300), path)
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 2] ^= 1  # one flipped byte
    path.write_bytes(bytes(raw))
    assert collect.to_build("hopper-random", 300) == 300 and not bosa_files.zip_intact(path)


def test_a_damaged_published_phase_is_computed_again(tmp_path, monkeypatch):
    from bosa.engine import reuse

    monkeypatch.setenv("BOSA_REUSE_DIR", str(tmp_path / "store"))
    run, other = tmp_path / "run", tmp_path / "other"
    checkpoint.save(run / "checkpoints" / "behavior.ckpt", {"w": np.ones(4, np.float32)}, step=5, finished=True)
    (run / "metrics-behavior.csv").write_text("step,loss\n5,0.5\n")
    other.mkdir()
    reuse.publish("k" * 64, run, "behavior")
    assert reuse.fetch("k" * 64, other, "behavior") is not None
    entry = reuse.root() / ("k" * 32)
    _replace(entry / "metrics-behavior.csv", "0.5", "0.6")
    assert reuse.fetch("k" * 64, other, "behavior") is None and not entry.exists()
    reuse.publish("k" * 64, run, "behavior")  # published again by the run that computes it
    assert reuse.fetch("k" * 64, other, "behavior") == entry / "checkpoints" / "behavior.ckpt"


def test_a_read_only_mount_is_named_read_only_not_full(files, tmp_path, monkeypatch, capsys):
    _read_only_mount(monkeypatch, tmp_path)
    code, err = _bosa(monkeypatch, capsys, "data", "convert", files / "good.npz", tmp_path / "d.npz")
    assert code == 2 and f"{tmp_path} is read-only" in err and "MB free" not in err
