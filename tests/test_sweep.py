"""`bosa sweep` trains a spec's runs once each (resuming, extending), `bosa report` aggregates them."""

import csv
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from bosa import algos, engine, runlock, sweep
from bosa.data import is_augmentation, save
from bosa.errors import UserError
from bosa.results import reports
from bosa.results.runs import RunResult, mean_curves, summarize
from bosa.zoo import collect
from hopper_controller import rollouts

SETS = '["hidden=16,16", "batch_size=32", "chunk=50", "checkpoint_every=100", "eval_every=100", "eval_episodes=2"]'


@pytest.fixture(scope="module")
def data_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "hopper.npz"
    save(rollouts(2000, seed=0), path)  # two 1000-step episodes, so bc-half trains on one of them
    return path


def _spec(tmp_path, data_file, steps):
    path = tmp_path / "tiny.toml"
    path.write_text(f"""
out = "{tmp_path / 'out'}"
seeds = [0, 1]
[defaults]
steps = {steps}
set = {SETS}
[runs.td3bc]
algo = "td3bc"
target = "{data_file}"
[runs.bc-half]
algo = "bc"
target = "{data_file}"
target_fraction = 0.5
seeds = [3]
""")
    return path


def _final_scores(run_dir):
    rows = list(csv.DictReader(open(run_dir / "evals.csv")))
    return float(rows[-1]["step"]), float(rows[-1]["normalized_mean"])


@pytest.mark.slow
def test_sweep_trains_skips_extends_and_reports(tmp_path, data_file):
    lines = []
    out = sweep.run(_spec(tmp_path, data_file, 200), workers=2, log=lines.append)
    _, runs = sweep.load(_spec(tmp_path, data_file, 200))
    assert [(r.name, r.seed) for r in runs] == [("td3bc", 0), ("bc-half", 3), ("td3bc", 1)]  # seed by seed
    assert all(r.status() == "done" for r in runs)
    assert {_final_scores(r.out)[0] for r in runs} == {200.0}

    lines.clear()
    sweep.run(_spec(tmp_path, data_file, 200), log=lines.append)  # nothing left to do
    assert "0 to train" in lines[0] and not any(line.startswith("start") for line in lines)

    sweep.run(_spec(tmp_path, data_file, 300), only=("td3bc",), log=lines.append)  # extends, resuming
    _, runs = sweep.load(_spec(tmp_path, data_file, 300))
    assert [r.status() for r in runs] == ["done", "partial", "done"]
    step, score = _final_scores(runs[0].out)
    assert step == 300.0
    assert runs[0].progress() == f"main 300; eval {score:.1f} at 300" and runs[1].progress().startswith("main 200;")

    rows, root = reports.write_runs(out)
    by_name = {r["run"]: r for r in rows}
    assert set(by_name) == {"td3bc", "bc-half"} and by_name["td3bc"]["seeds"] == "2/2 done"
    finals = [_final_scores(r.out)[1] for r in (runs[0], runs[2])]
    assert by_name["td3bc"]["last eval"] == f"{np.mean(finals):.1f} ± {np.std(finals):.1f}"
    assert by_name["td3bc"]["steps"] == "300 of 300" and by_name["bc-half"]["steps"] == "200 of 200"
    sha = lambda run: json.loads((run.out / "config.json").read_text())["data"]["sha256"][:8]
    assert by_name["td3bc"]["data"] == sha(runs[0]) == sha(runs[2]) != by_name["bc-half"]["data"] == sha(runs[1])
    for name in ("report.md", "report.tex", "report.png"):
        assert (root / name).stat().st_size > 0
    narrow = subprocess.run([sys.executable, "-m", "bosa.cli", "report", str(out)], capture_output=True, text=True, env={**os.environ, "COLUMNS": "60"})
    assert narrow.returncode == 0 and by_name["td3bc"]["last eval"] in narrow.stdout  # scores stay on one line
    assert "bc-half" in narrow.stdout and "pass" not in narrow.stdout  # no filter column without BOSA runs

    shared = tmp_path / "other-sweep"  # a second sweep's runs join the report, named by folder
    shutil.copytree(runs[1].out, shared / "bc-half" / "seed3")
    rows, root = reports.write_runs(out, shared)
    joined = {r["run"]: r for r in rows}
    assert root == out and set(joined) == {f"{out.name}/td3bc", f"{out.name}/bc-half", "other-sweep/bc-half"}
    assert {**joined["other-sweep/bc-half"], "run": "bc-half"} == by_name["bc-half"]


@pytest.mark.slow
def test_bad_specs_fail_with_one_line(tmp_path, data_file):
    spec = _spec(tmp_path, data_file, 100)
    spec.write_text(spec.read_text().replace('algo = "bc"', 'algo = "bc"\nlearning_rate = 3'))
    with pytest.raises(UserError, match="unknown key.*learning_rate"):
        sweep.load(spec)
    (tmp_path / "empty.toml").write_text('out = "x"\n')
    with pytest.raises(UserError, match="no \\[runs.NAME\\]"):
        sweep.load(tmp_path / "empty.toml")
    proc = subprocess.run([sys.executable, "-m", "bosa.cli", "sweep", str(spec)], capture_output=True, text=True)
    assert proc.returncode == 2 and "learning_rate" in proc.stderr and "Traceback" not in proc.stderr
    with pytest.raises(UserError, match="unknown backend"):
        sweep.run(_spec(tmp_path, data_file, 100), backend="slurm")


def _metrics(run_dir):
    return [{k: v for k, v in r.items() if k != "updates_per_s"} for r in csv.DictReader(open(run_dir / "metrics.csv"))]


@pytest.mark.slow
def test_ray_backend_runs_the_same_training_on_a_real_ray_instance(tmp_path, data_file):
    (tmp_path / "ray").mkdir()
    (tmp_path / "local").mkdir()
    lines = []
    # Ray runs its workers at nice 15 (to keep its own daemons responsive): one tiny run only.
    sweep.run(_spec(tmp_path / "ray", data_file, 100), backend="ray", only=("bc-half",), log=lines.append)
    assert any("on Ray, 1 CPU / 0 GPU per run" in line for line in lines)
    _, runs = sweep.load(_spec(tmp_path / "ray", data_file, 100))
    assert [r.status() for r in runs] == ["new", "done", "new"]
    sweep.run(_spec(tmp_path / "local", data_file, 100), only=("bc-half",), log=lines.append)
    _, local = sweep.load(_spec(tmp_path / "local", data_file, 100))
    assert _metrics(runs[1].out) == _metrics(local[1].out)  # the same seeded run, wherever it ran


@pytest.mark.slow
def test_a_run_another_process_trains_is_left_to_it(tmp_path, data_file):
    spec = _spec(tmp_path, data_file, 100)
    _, runs = sweep.load(spec)
    busy, free = runs[0], runs[2]  # td3bc seeds 0 and 1
    with runlock.hold(busy.out):
        assert busy.status() == "running"
        proc = subprocess.run(  # a second process asked to train the same folder refuses at once
            [sys.executable, "-m", "bosa.cli", "train", *busy.command()], capture_output=True, text=True
        )
        assert proc.returncode != 0 and f"pid {os.getpid()}" in proc.stderr and "Traceback" not in proc.stderr
        lines = []
        sweep.run(spec, only=("td3bc",), log=lines.append)
        assert any(line.startswith("skip  td3bc seed 0: being trained by pid") for line in lines)
        assert free.status() == "done" and not (busy.out / "result.json").exists()
    assert busy.status() == "new"  # the lock went with its holder: a rerun of the sweep trains it


@pytest.mark.parametrize("spec", sorted(p.name for p in (Path(__file__).parents[1] / "sweeps").glob("*.toml")))
def test_shipped_specs_name_real_algorithms_datasets_and_settings(spec):
    """A typo in a shipped spec would surface hours into a validation sweep; here it fails at once."""
    rows = collect.list_names()
    names, available = {r["name"] for r in rows}, {r["name"] for r in rows if r["available"] == "yes"}
    assert names - available <= {f"{v}-{q}" for v in ("a1", "a1-joint") for q in collect.QUALITIES}  # only the A1 zoo is pending
    _, runs = sweep.load(Path(__file__).parents[1] / "sweeps" / spec)
    assert runs
    for run in runs:
        variant, quality = collect.parse_name(run.target)
        sets = [*run.sets, f"steps={run.steps}"] if run.steps else list(run.sets)
        _, train_cfg = engine.resolve(algos.get(run.algo, sets), sets, run.env or variant, quality, tier=run.tier)  # raises on a bad --set
        datasets = {run.target, *(s for s in run.sources if not is_augmentation(s))}
        listed = {f"{collect.behavior_of(n)}-{collect.parse_name(n)[1]}" if "@" in n else n for n in datasets}  # whose policies collect it
        assert listed <= names, run
        assert 0 < run.target_fraction <= 1 and train_cfg.steps >= 100_000, run


def test_select_filters_runs_by_name_and_seed_and_rejects_unknown_ones(tmp_path, data_file):
    _, runs = sweep.load(_spec(tmp_path, data_file, 200))
    pairs = lambda only=(), seeds=(): [(r.name, r.seed) for r in sweep.select(runs, only, seeds)]
    assert pairs() == [("td3bc", 0), ("bc-half", 3), ("td3bc", 1)]
    assert pairs(seeds=(1, 3)) == [("bc-half", 3), ("td3bc", 1)]
    assert pairs(("td3bc",), (0,)) == [("td3bc", 0)]
    assert pairs(("bc-half",), (0,)) == []  # both exist, not together
    with pytest.raises(UserError, match="--seed: not in the spec: 2 \\(it has 0, 1, 3\\)"):
        sweep.select(runs, seeds=(2,))
    with pytest.raises(UserError, match="--only: not in the spec: cql"):
        sweep.select(runs, only=("cql",))


def test_report_scores_finished_seeds_alone_once_there_are_any():
    evals = lambda *scores: [{"step": 10.0 * (i + 1), "normalized_mean": s} for i, s in enumerate(scores)]
    done = RunResult("spot", 0, "spot", 30, evals(40.0, 50.0, 60.0), True, 60.0, {})
    running = RunResult("spot", 1, "spot", 30, evals(0.0), False, None, {})
    row = summarize([done, running])[0]
    assert row["seeds"] == "1/2 done" and row["last eval"] == "60.0 ± 0.0" and row["steps"] == "30 of 30"
    assert [e["step"] for e in mean_curves([done, running])["spot"]] == [10, 20, 30]
    row = summarize([running])[0]  # nothing finished yet: the partial seeds, as they stand
    assert row["last eval"] == "0.0 ± 0.0" and row["steps"] == "10 of 30"


def test_report_names_the_data_builds_a_group_trained_on():
    run = lambda seed, data: RunResult("spot", seed, "spot", 10, [{"step": 10.0, "normalized_mean": 1.0}], True, 1.0, {}, (), data)
    one, other = "ab12cd34" + "0" * 56, "9f8e7d6c" + "1" * 56
    assert summarize([run(1, one), run(0, one)])[0]["data"] == "ab12cd34"
    assert summarize([run(2, one), run(0, other), run(1, one)])[0]["data"] == "9f8e7d6c (seed 0), ab12cd34 (seed 1, 2)"
    assert summarize([run(0, "")])[0]["data"] == "-"  # a record without the hash


@pytest.mark.slow
def test_train_locks_its_folder_before_loading_data_and_leaves_none_on_bad_input(tmp_path):
    out = tmp_path / "run"
    train_cmd = [sys.executable, "-m", "bosa.cli", "train", "--algo", "bc", "--target", "no-such-data", "--out", str(out)]
    with runlock.hold(out, reentrant=True), runlock.hold(out):  # the CLI and the engine both hold it
        assert runlock.holder(out) == f"pid {os.getpid()} on {socket.gethostname()}"
        proc = subprocess.run(train_cmd, capture_output=True, text=True)
        assert proc.returncode != 0 and "being trained by another process" in proc.stderr  # before the data
    assert not out.exists()  # made by the lock, left empty: removed
    proc = subprocess.run(train_cmd, capture_output=True, text=True)
    assert proc.returncode == 2 and "no-such-data" in proc.stderr and "Traceback" not in proc.stderr
    assert not out.exists()


def test_progress_lists_phases_in_the_order_they_ran(tmp_path):
    run = sweep.Run("bosa", 0, "bosa", "hopper-medium", tmp_path)
    assert run.progress() == ""
    (tmp_path / "metrics-transition.csv").write_text("step,loss\n1000,0.5\n2000,0.4\n")
    (tmp_path / "metrics-behavior.csv").write_text("step,loss\n100000,0.1\n")
    os.utime(tmp_path / "metrics-behavior.csv", (0, 0))  # finished first
    (tmp_path / "metrics.csv").write_text("step,q\n10")  # the main phase is writing its first line
    assert run.progress() == "behavior 100k, transition 2k"


def test_a_stopped_sweep_stops_the_run_it_started(tmp_path, data_file):
    """`kill` on a sweep stops its `bosa train` child too, so no orphan keeps training (and
    holding the folder)."""
    spec = _spec(tmp_path, data_file, 10**6)
    _, runs = sweep.load(spec)
    proc = subprocess.Popen([sys.executable, "-m", "bosa.cli", "sweep", str(spec), "--only", "td3bc", "--seed", "0"], stdout=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while runlock.holder(runs[0].out) is None:  # the child locks its folder before loading data
        assert proc.poll() is None and time.monotonic() < deadline
        time.sleep(0.2)
    proc.terminate()
    assert proc.wait(timeout=60) == 128 + signal.SIGTERM
    assert "stop  td3bc seed 0" in proc.stdout.read()
    assert runlock.holder(runs[0].out) is None  # the child is gone: a rerun can resume the folder


@pytest.mark.slow
def test_two_sweeps_of_one_spec_share_its_runs(tmp_path, data_file):
    """Started together, the two sweeps train each run once between them: a run the other sweep
    trains or has finished is skipped, and neither fails."""
    spec = _spec(tmp_path, data_file, 50)
    cmd = [sys.executable, "-m", "bosa.cli", "sweep", str(spec)]
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True) for _ in range(2)]
    outputs = [proc.communicate(timeout=900)[0] for proc in procs]
    assert [proc.returncode for proc in procs] == [0, 0], outputs
    lines = [line for output in outputs for line in output.splitlines()]
    assert not any("FAILED" in line for line in lines), outputs
    done = sorted(line.split(" in ")[0] for line in lines if line.startswith("done  "))
    assert done == ["done  bc-half seed 3", "done  td3bc seed 0", "done  td3bc seed 1"], outputs
