"""A user's first hour: a run's plan before any work, progress in logs, --show-config, --quick,
evaluations where eval_every says, and errors that say what to do."""

import csv
import json
import sys

import jax
import numpy as np
import pytest
from typer.testing import CliRunner

from bosa import algos, cli, data, engine, envs
from bosa.data import save
from bosa import rates
from bosa.engine import plan
from bosa.engine.loop import run_phases
from bosa.progress import Progress
from bosa.errors import UserError
from bosa.results import figures
from bosa.zoo import collect
from hopper_controller import rollouts

TINY = ["hidden=8,8", "batch_size=16", "steps=20", "chunk=10", "eval_every=0", "eval_episodes=1"]


@pytest.fixture(autouse=True)
def _own_data_root(tmp_path, monkeypatch):
    """Rates and built datasets go to this test's folder, never the user's $BOSA_DATA."""
    monkeypatch.setenv("BOSA_DATA", str(tmp_path / "bosa-data"))
    monkeypatch.setenv("BOSA_RATES", str(tmp_path / "bosa-data" / "rates.json"))


@pytest.fixture(scope="module")
def data_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "hopper.npz"
    save(rollouts(300, seed=0), path)
    return path


def _bosa(monkeypatch, capsys, *args) -> tuple[int, str, str]:
    """`bosa ARGS` in this process: (exit code, stdout, stderr)."""
    monkeypatch.setattr(sys, "argv", ["bosa", *map(str, args)])
    code = 0
    try:
        cli.main()
    except SystemExit as exit_:
        code = exit_.code or 0
    out, err = capsys.readouterr()
    return code, out, err


def _plan_lines(err: str) -> dict[str, str]:
    """'kind name' -> the rest of its plan line."""
    rows = [line.split(maxsplit=2) for line in err.splitlines() if line.startswith("  ") and not line.strip().startswith("wall")]
    return {f"{kind} {name}": rest for kind, name, rest in rows}


def test_the_plan_names_each_phase_its_steps_and_where_they_come_from(monkeypatch, capsys, data_file):
    code, _, err = _bosa(monkeypatch, capsys, "train", "--algo", "bosa", "--target", data_file, "--set", "vae_steps=20", "--steps", "40", "--show-plan")
    lines = _plan_lines(err)
    assert code == 0 and list(lines) == ["phase behavior", "phase transition", "columns transition", "phase main", "evaluate main"]
    assert lines["phase behavior"].split()[:3] == ["20", "updates", "--set"] and "vae_steps=20" in lines["phase behavior"]
    assert lines["phase transition"].split()[:3] == ["100,000", "updates", "default"]
    assert "--set steps=40" in lines["phase main"] and lines["columns transition"].startswith("300 rows")
    assert "estimated from defaults" in err

    code, _, err = _bosa(monkeypatch, capsys, "train", "--algo", "spot", "--target", data_file, "--quick", "--show-plan")
    lines = _plan_lines(err)
    assert code == 0 and list(lines) == ["phase behavior", "phase main", "evaluate main"]
    assert lines["phase behavior"].split()[:3] == ["2,000", "updates", "--quick"] == lines["phase main"].split()[:3]
    assert lines["evaluate main"].split()[3:6] == ["4", "×", "5"]  # every 500 of 2000 updates, 5 episodes


@pytest.mark.slow
def test_the_plan_counts_a_published_or_named_phase_as_copied(monkeypatch, capsys, tmp_path, data_file):
    tiny = [x for s in [*TINY, "vae_steps=20", "vae_hidden=8", "vae_batch_size=16"] for x in ("--set", s)]
    spot = ["train", "--algo", "spot", "--target", data_file, *tiny]
    code, _, err = _bosa(monkeypatch, capsys, *spot, "--out", tmp_path / "first")
    assert code == 0 and _plan_lines(err)["phase behavior"].split()[2] == "--set"  # nothing published yet
    code, _, err = _bosa(monkeypatch, capsys, *spot, "--set", "steps=40", "--show-plan")
    lines = _plan_lines(err)
    assert code == 0 and lines["phase behavior"].split()[2:] == ["copied", "(published)", "~0", "s"]
    assert lines["phase main"].split()[:2] == ["40", "updates"]
    code, _, err = _bosa(monkeypatch, capsys, *spot, "--seed", "1", "--show-plan")  # another seed, other keys
    assert code == 0 and "copied" not in err
    code, _, err = _bosa(monkeypatch, capsys, *spot, "--phases-from", tmp_path / "first", "--show-plan")
    assert code == 0 and _plan_lines(err)["phase behavior"].split()[2:] == ["copied", "(--phases-from)", "~0", "s"]
    code, _, err = _bosa(monkeypatch, capsys, *spot, "--seed", "1", "--phases-from", tmp_path / "first", "--show-plan")
    assert code == 2 and "seed 0 there, 1 here" in err  # refused before any work


def test_the_plan_lists_the_datasets_to_build_and_builds_nothing(monkeypatch, capsys, tmp_path):
    code, _, err = _bosa(monkeypatch, capsys, "train", "--algo", "td3bc", "--target", "hopper-medium", "--target-fraction", "0.1", "--source", "hopper-mass-medium", "--show-plan")
    lines = _plan_lines(err)
    assert code == 0 and lines["build hopper-medium"].startswith("1,000,000 transitions")
    assert "build hopper-mass-medium" in lines and lines["phase main"].split()[:3] == ["1,000,000", "updates", "default"]
    assert not (tmp_path / "bosa-data" / "datasets").exists()


def test_the_estimate_uses_this_machines_measured_rates():
    algo = algos.get("td3bc")
    config, train_cfg = engine.resolve(algo, TINY)
    items = plan.make(algo, config, train_cfg, "hopper", [], 300, {"main": "default"})
    assert [i.measured for i in items] == [False, False]
    rates.record(rates.phase_key("td3bc", run_phases(algo, config, train_cfg)[-1], config), 40, 10.0)
    rates.record(rates.COLLECT, 1000, 1.0, cold=True)  # mostly start-up: not kept
    main = plan.make(algo, config, train_cfg, "hopper", [], 300, {"main": "default"})[0]
    assert main.measured and main.seconds == 20 / 4.0
    assert "from this machine's measured rates, 1 of 2 from defaults" in plan.text("t", [main, items[1]])
    assert rates.lookup(rates.COLLECT) == (rates.DEFAULTS[rates.COLLECT], False)


def test_quick_is_a_set_of_overrides_every_algorithm_accepts():
    for name in algos.NAMES:
        algo = algos.get(name)
        config, train_cfg = engine.resolve(algo, plan.quick_sets(algo))
        assert train_cfg.steps == plan.QUICK["steps"]
        assert all(p.steps <= plan.QUICK["steps"] for p in run_phases(algo, config, train_cfg))
    assert "bc_steps=500" in plan.quick_sets(algos.get("cql")) and "vae_hidden=256" in plan.quick_sets(algos.get("bosa"))


@pytest.mark.slow
def test_a_log_gets_plain_progress_lines_and_the_run_records_its_rates(monkeypatch, capsys, tmp_path, data_file):
    argv = ["train", "--algo", "td3bc", "--target", data_file, "--out", tmp_path / "run", "--no-reuse"]
    code, _, err = _bosa(monkeypatch, capsys, *argv, *(x for s in [*TINY, "eval_every=10"] for x in ("--set", s)))
    assert code == 0 and "main 20/20 (100%)" in err and "it/s" in err
    assert "━" not in err and "…" not in err
    measured = json.loads((tmp_path / "bosa-data" / "rates.json").read_text())
    assert measured["td3bc/main/hidden=8x8"] > 0 and measured[rates.EVALUATE] > 0  # from the second chunk and evaluation


def test_plain_progress_lines_come_at_tenths_at_most_every_few_seconds(capsys, monkeypatch):
    clock = iter([0.0, 1.0, 11.0, 12.0, 30.0])
    monkeypatch.setattr("bosa.progress.time.monotonic", lambda: next(clock))
    bar = Progress(True)
    bar.phase("behavior", 100_000)  # t = 0
    bar.advance(20_000, "cvae_loss 0.101")  # t = 1: two tenths, but too soon after the start
    bar.advance(30_000, "cvae_loss 0.1")  # t = 11: a line
    bar.advance(35_000)  # t = 12: no new tenth
    bar.advance(100_000)  # t = 30: the end
    lines = capsys.readouterr().err.splitlines()
    assert lines == ["behavior 30000/100000 (30%) 2727 it/s eta 0:00:25 cvae_loss 0.1", "behavior 100000/100000 (100%) 3684 it/s"]


def test_show_config_lists_every_key_with_default_and_meaning(monkeypatch, capsys):
    code, out, _ = _bosa(monkeypatch, capsys, "train", "--algo", "spot", "--show-config")
    rows = {line.split("│")[1].strip(): [c.strip() for c in line.split("│")[2:5]] for line in out.splitlines() if line.count("│") == 5}
    assert code == 0 and rows["lam"] == ["float", "0.1", "replaced per task by LAMBDA"]
    assert rows["steps"][:2] == ["int", "1000000"] and rows["eval_every"][2].startswith("0: evaluate only")


def test_every_key_of_every_algorithm_has_a_meaning():
    from bosa.engine import fields

    for name in algos.NAMES:
        algo = algos.get(name)
        blank = [key for key, _, _, meaning in fields.describe(algo.Config()) + fields.describe(engine.TrainConfig()) if not meaning]
        assert not blank, f"{name}: no meaning for {blank}"


def test_train_help_names_the_algorithms_and_the_new_flags():
    result = CliRunner().invoke(cli.app, ["train", "--help"], env={"COLUMNS": "200"})
    assert result.exit_code == 0
    assert all(name in result.output for name in algos.NAMES) and "--show-config" in result.output
    assert "--quick" in result.output and "main phase only" in result.output


@pytest.mark.slow
def test_evaluations_fall_on_eval_every_and_keep_the_random_keys(tmp_path):
    algo = algos.get("td3bc")
    runs = {}
    for every in (15, 0):
        config, train_cfg = engine.resolve(algo, ["hidden=8,8", "batch_size=16", "steps=30", "chunk=10", f"eval_every={every}", "eval_episodes=1"])
        runs[every] = engine.train(algo, rollouts(300), "hopper", tmp_path / f"every{every}", config, train_cfg)
    steps = lambda run, log: [r["step"] for r in csv.DictReader((tmp_path / run / log).read_text().splitlines())]
    assert steps("every15", "evals.csv") == ["15", "30"] and steps("every15", "metrics.csv") == ["10", "15", "20", "30"]
    for a, b in zip(*(jax.tree.leaves(r) for r in runs.values())):  # the split chunk drew the same keys
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_a_zoo_name_without_datasets_is_refused_before_any_collection(monkeypatch, capsys):
    heard = []
    with pytest.raises(UserError) as err:
        collect.make("ant-medium", log=heard.append)
    assert heard == [] and "\n" not in str(err.value)
    assert "ant-random" in str(err.value) and "{hopper,hopper-mass," in str(err.value) and "medium-replay" in str(err.value)
    code, _, stderr = _bosa(monkeypatch, capsys, "train", "--algo", "spot", "--target", "ant-medium")
    assert code == 2 and stderr.startswith("error: no behavior policies for 'ant'") and "materializing" not in stderr


def test_building_a_dataset_shows_its_progress_when_asked(capsys):
    heard = []
    ds = collect.build("hopper-random", size=400, progress=lambda done, episodes: heard.append((done, episodes)))
    assert heard[-1][0] == len(ds) == 400 and [e for _, e in heard] == sorted(e for _, e in heard)
    collect.make("hopper-random", size=400, log=lambda message: None)
    assert "hopper-random 400/400 (100%)" in capsys.readouterr().err


def test_a_text_file_named_npz_is_not_a_valid_npz(tmp_path):
    (tmp_path / "notes.npz").write_text("not arrays\n")
    with pytest.raises(UserError, match="not a valid .npz file") as err:
        data.load(tmp_path / "notes.npz")
    assert "pickle" not in str(err.value)


def test_halfcheetah_builds_quietly_and_leaves_no_mujoco_log(tmp_path, monkeypatch, capfd):
    monkeypatch.chdir(tmp_path)
    envs.make("halfcheetah").close()
    assert "settotalmass" not in "".join(capfd.readouterr()) and not (tmp_path / "MUJOCO_LOG.TXT").exists()


def test_a_single_evaluation_is_drawn_and_labelled(tmp_path):
    one = [{"step": 20, "normalized_mean": 3.0, "normalized_std": 0.5}]
    assert figures.curve_label("td3bc", one) == "td3bc (1 evaluation)" and figures.curve_label("td3bc", one * 2) == "td3bc"
    figures.learning_curves({"td3bc": one}, tmp_path / "report.png", "one point")
    assert (tmp_path / "report.png").stat().st_size > 0
