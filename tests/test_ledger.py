"""The results ledger end to end: tiny real runs recorded into it, skipped when asked again,
listed and trained by suites, and reported as the paper's tables."""

import csv
import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
import scipy.stats

from bosa import schema, sweep, train
from bosa.data import save
from bosa.errors import UserError
from bosa.results import ledger, readme, reports, stats, suites, tables
from hopper_controller import rollouts

REPO = Path(__file__).parent.parent
SETS = ["hidden=8,8", "steps=20", "chunk=10", "eval_every=10", "eval_episodes=1", "batch_size=16"]
TASKS = {"hopper-50pct": 0.5, "hopper-100pct": 1.0}  # two target fractions of one dataset
RUNS = {"spot-mix": "td3bc", "bosa": "bc"}  # stand-ins without pre-training: the report reads run names


@pytest.fixture(scope="module")
def data_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "hopper.npz"
    save(rollouts(300), path)
    return path


@pytest.fixture(scope="module")
def results(tmp_path_factory, data_file):
    """A ledger of suite `sensitivity`: 2 tasks × 2 runs × 2 seeds, trained for real."""
    root, runs = tmp_path_factory.mktemp("results"), tmp_path_factory.mktemp("runs")
    for seed in (0, 1):
        for task, fraction in TASKS.items():
            for name, algo in RUNS.items():
                out = runs / task / name / f"seed{seed}"
                train.run(algo, str(data_file), fraction, seed=seed, out=out, sets=SETS, progress=False, ledger=root / "paper" / "sensitivity" / task / name)
    return root


def _spec(tmp_path, data_file, seeds=(0, 1), suite="sensitivity"):
    """The fixture's ledger as a suite file: its runs' requests equal the cells'."""
    tasks = "".join(f'[tasks.{t}]\ntarget = "{data_file}"\ntarget_fraction = {f}\n' for t, f in TASKS.items())
    runs = "".join(f'[runs.{name}]\nalgo = "{algo}"\n' for name, algo in RUNS.items())
    path = tmp_path / f"{suite}.toml"
    path.write_text(f'out = "{tmp_path / "out"}"\nseeds = {list(seeds)}\n[defaults]\nset = {json.dumps(SETS)}\n{tasks}{runs}')
    return path


def test_a_cell_holds_the_request_configs_evals_and_summary(results, data_file):
    cells = ledger.cells(results)
    assert len(cells) == 8
    for cell in cells:
        assert sorted(p.name for p in cell.iterdir()) == ["checksums.json", "config.json", "evals.csv", "request.json", "summary.json"]
        schema.check_cell(cell)
        task, run, seed = cell.parents[1].name, cell.parent.name, int(cell.name.removeprefix("seed"))
        wanted = ledger.request(RUNS[run], str(data_file), TASKS[task], [], SETS, "paper", seed, None)
        assert json.loads((cell / "request.json").read_text()) == wanted
        evals = list(csv.DictReader((cell / "evals.csv").open()))
        summary = json.loads((cell / "summary.json").read_text())
        assert [int(e["step"]) for e in evals] == [10, 20] and summary["steps"] == 20 and summary["tier"] == "paper"
        assert summary["final_score"] == float(evals[-1]["normalized_mean"])
        assert summary["last_k_mean"] == pytest.approx(np.mean([float(e["normalized_mean"]) for e in evals]))
        config = json.loads((cell / "config.json").read_text())
        assert "command" not in config and config["data"]["sha256"] == summary["data_sha256"]
        assert ("q" in summary["last_metrics"]) == (run == "spot-mix")  # TD3+BC's critic logs Q, BC has none


def test_the_same_request_is_skipped_and_a_changed_set_is_not(results, data_file, tmp_path, capsys):
    folder = tmp_path / "results" / "paper" / "sensitivity" / "hopper-50pct" / "bosa"  # the search for a copy stays in tmp_path
    shutil.copytree(results / "paper" / "sensitivity" / "hopper-50pct" / "bosa", folder)
    summary = (folder / "seed0" / "summary.json").read_bytes()
    t0 = time.perf_counter()
    got = train.run("bc", str(data_file), 0.5, seed=0, out=tmp_path / "run", sets=SETS, progress=False, ledger=folder)
    assert got == folder / "seed0" and time.perf_counter() - t0 < 5
    assert "in the ledger already" in capsys.readouterr().err
    assert not (tmp_path / "run").exists() and (folder / "seed0" / "summary.json").read_bytes() == summary  # nothing trained

    changed = [*SETS[:-1], "batch_size=8"]
    train.run("bc", str(data_file), 0.5, seed=0, out=tmp_path / "run", sets=changed, progress=False, ledger=folder)
    assert (tmp_path / "run" / "result.json").exists()
    assert json.loads((folder / "seed0" / "request.json").read_text())["set"] == changed
    assert (folder / "seed0" / "summary.json").read_bytes() != summary


def _fake_cell(folder: Path, wanted: dict) -> Path:
    """A finished cell of `wanted` whose config.json holds the settings it resolves to now."""
    folder.mkdir(parents=True)
    (folder / "evals.csv").write_text("step,normalized_mean\n10,1.0\n")
    (folder / "summary.json").write_text("{}")
    (folder / "request.json").write_text(json.dumps(wanted))
    (folder / "config.json").write_text(json.dumps({"env": "hopper", **ledger.settings(wanted)}))
    return folder


def test_a_re_exported_zoo_variant_makes_its_cells_stale(tmp_path, monkeypatch):
    shipped = Path(__file__).parent.parent / "bosa" / "zoo" / "policies"
    shutil.copytree(shipped / "hopper", tmp_path / "hopper")
    monkeypatch.setenv("BOSA_ZOO_POLICIES", str(tmp_path))
    before = ledger.request("spot", "hopper-medium", 0.1, ["hopper-random"], [], "cpu", 0, None)
    assert set(before["policies"]) == {"hopper-medium", "hopper-random"} and before["policies"]["hopper-random"] == ""
    cell = _fake_cell(tmp_path / "cell", before)
    assert ledger.holds(cell, before)
    manifest = tmp_path / "hopper" / "manifest.json"
    manifest.write_text(manifest.read_text() + "\n")  # any change to the export
    after = ledger.request("spot", "hopper-medium", 0.1, ["hopper-random"], [], "cpu", 0, None)
    assert after["policies"]["hopper-medium"] != before["policies"]["hopper-medium"] and not ledger.holds(cell, after)
    assert not ledger.current(cell)


def test_two_spellings_of_one_run_are_one_cell_and_a_changed_setting_is_another(tmp_path):
    """The ledger compares what a run trained with, not how its --set spelled it: the run a
    default names is the run that sets that value."""
    from bosa.algos.bosa import Config

    weight = Config().conservation_weight
    asked = lambda sets, seed=0: ledger.request("bosa", "hopper-medium", 0.1, ["hopper-mass-medium"], sets, "cpu", seed, None)
    cell = _fake_cell(tmp_path / "results" / "cpu" / "suite" / "task" / "cons" / "seed0", asked([f"conservation_weight={weight}", "steps=100000"]))
    assert ledger.holds(cell, asked([])) and ledger.holds(cell, asked(["lam=0.1"]))
    assert not ledger.holds(cell, asked([f"conservation_weight={weight * 10}"])) and not ledger.holds(cell, asked([], seed=1))
    assert not ledger.holds(cell, {**asked([]), "sources": ["hopper-joint-medium"]})
    run = tmp_path / "results" / "cpu" / "suite" / "task" / "bosa"
    assert ledger.adopt(run, 0, asked([])) == cell
    assert json.loads((run / "seed0" / "request.json").read_text()) == asked([]) and ledger.current(run / "seed0")
    assert json.loads((run / "seed0" / "summary.json").read_text())["copy_of"] == "cpu/suite/task/cons/seed0"


def test_a_changed_default_makes_the_cells_that_trained_with_it_stale_and_not_those_that_set_it(tmp_path, monkeypatch):
    """A request names only its --set; config.json pins the tier's, the task's and the
    algorithm's values, so changing any of them retrains exactly the cells that used it."""
    from bosa.algos import bosa as bosa_module
    from bosa.engine import tiers

    asked = lambda sets: ledger.request("bosa", "hopper-medium", 0.1, ["hopper-mass-medium"], sets, "cpu", 0, None)
    default = _fake_cell(tmp_path / "default", asked([]))
    named = _fake_cell(tmp_path / "named", asked(["lam=0.5", "transition_patience=500"]))
    assert ledger.holds(default, asked([])) and ledger.holds(named, asked(["lam=0.5", "transition_patience=500"]))
    record = json.loads((default / "config.json").read_text())
    assert record["config"]["lam"] == 0.1 and record["config"]["transition_patience"] == tiers.TIERS["cpu"]["transition_patience"]

    monkeypatch.setitem(tiers.TIERS, "cpu", {**tiers.TIERS["cpu"], "transition_patience": 1000})  # a tier's value
    assert not ledger.current(default) and not ledger.holds(default, asked([])) and ledger.holds(named, asked(["lam=0.5", "transition_patience=500"]))
    monkeypatch.undo()
    assert ledger.current(default)
    monkeypatch.setattr(bosa_module, "task_defaults", lambda task, quality: {"lam": 0.3})  # a task's default
    assert not ledger.current(default) and ledger.current(named)
    monkeypatch.undo()

    record["config"]["a_removed_setting"] = 1  # a setting removed since does not count
    del record["config"]["kl_weight"]  # one added since trained at the code's default: today's value here
    (default / "config.json").write_text(json.dumps(record))
    assert ledger.current(default)
    del record["config"]["transition_patience"]  # and not the cpu tier's here
    (default / "config.json").write_text(json.dumps(record))
    assert not ledger.current(default)
    record["config"]["transition_patience"] = tiers.TIERS["cpu"]["transition_patience"]
    record["config"]["conservation_weight"] = 10 * bosa_module.Config().conservation_weight  # trained with another value than its request resolves to
    (default / "config.json").write_text(json.dumps(record))
    assert not ledger.current(default)


def test_reports_leave_stale_cells_out_and_name_them(results, tmp_path):
    root = tmp_path / "results"
    shutil.copytree(results, root)
    stale = root / "paper" / "sensitivity" / "hopper-50pct" / "spot-old" / "seed0"
    shutil.copytree(root / "paper" / "sensitivity" / "hopper-50pct" / "spot-mix" / "seed0", stale)
    request = json.loads((stale / "request.json").read_text())
    (stale / "request.json").write_text(json.dumps({**request, "policies": {"hopper-medium": "0000000000"}}))
    schema.seal_cell(stale, json.loads((stale / "request.json").read_text()))  # as a cell of the earlier export was sealed
    assert ledger.current(root / "paper" / "sensitivity" / "hopper-50pct" / "spot-mix" / "seed0") and not ledger.current(stale)
    assert suites.stale(root) == [stale]
    assert {c.run for cells in suites.suites(root).values() for c in cells} == set(RUNS)
    assert "Left out, trained on zoo policies exported again since" in readme.render(root)
    (root / "paper" / "sensitivity" / "curves-a-task-no-longer-reported.png").write_bytes(b"")
    reports.write_ledger(root)
    assert not (root / "paper" / "sensitivity" / "curves-a-task-no-longer-reported.png").exists()
    assert (root / "paper" / "sensitivity" / "curves-hopper-50pct.png").exists()
    assert "sensitivity/hopper-50pct/spot-old/seed0" not in (root / "paper" / "sensitivity" / "report.md").read_text().split("Left out")[0]
    assert "hopper-50pct/spot-old/seed0" in (root / "paper" / "sensitivity" / "report.md").read_text().split("Left out")[1]


def test_a_bosa_variant_is_also_set_beside_spot_with_the_same_change_and_beside_the_run_it_varies(results, tmp_path):
    suite = tmp_path / "results" / "paper" / "table1"
    shutil.copytree(results / "paper" / "sensitivity", suite)
    for run, like in (("lam0.5", "bosa"), ("lam0.5-cons-0.01", "bosa"), ("spot-mix-lam0.5", "spot-mix")):
        shutil.copytree(suite / "hopper-50pct" / like, suite / "hopper-50pct" / run)
    for run in ("lam0.5", "lam0.5-cons-0.01"):
        for request in (suite / "hopper-50pct" / run).glob("seed*/request.json"):  # the fixture's bosa runs are BC
            request.write_text(json.dumps({**json.loads(request.read_text()), "algo": "bosa"}))
            schema.seal_cell(request.parent, json.loads(request.read_text()))  # an edit the cell's checksums take in
    rows = [r for r in tables.paired_differences(suites.suites(suite)[suite], "table1") if r["task"] == "hopper-50pct"]
    assert [r["difference"] for r in rows] == [
        "BOSA − SPOT mix",
        "lam0.5 − SPOT mix", "lam0.5 − spot-mix-lam0.5", "lam0.5 − BOSA",
        "lam0.5-cons-0.01 − SPOT mix", "lam0.5-cons-0.01 − spot-mix-lam0.5", "lam0.5-cons-0.01 − lam0.5",
    ]  # fmt: skip
    versus_rows = [r for r in rows if "spot" in r["difference"].lower()]
    assert [r["mean [95% CI]"] for r in versus_rows] == [rows[0]["mean [95% CI]"]] * 5  # copies: the same scores
    assert [r["mean [95% CI]"] for r in rows if r not in versus_rows] == ["0.0 [0.0, 0.0]"] * 2


def test_runs_sort_by_the_numbers_in_their_names():
    names = ["filter-threshold-0p1", "hopper-10pct", "filter-threshold-0p08", "hopper-5pct", "filter-threshold-0p01"]
    assert sorted(names, key=suites.natural) == [
        "filter-threshold-0p01", "filter-threshold-0p08", "filter-threshold-0p1", "hopper-5pct", "hopper-10pct"]


def test_seeds_trained_on_other_rows_are_not_paired(results, tmp_path):
    suite = tmp_path / "results" / "paper" / "table1"
    shutil.copytree(results / "paper" / "sensitivity", suite)
    summary = suite / "hopper-50pct" / "spot-mix" / "seed1" / "summary.json"
    cell = json.loads(summary.read_text())
    summary.write_text(json.dumps({**cell, "data_sha256": "0" * 64, "target_sha256": "0" * 64}))  # rows built elsewhere
    schema.seal_cell(summary.parent, json.loads((summary.parent / "request.json").read_text()))
    rows = [r for r in tables.paired_differences(suites.suites(suite)[suite], "table1") if r["task"] == "hopper-50pct"]
    assert [(r["difference"], r["seeds"]) for r in rows] == [("BOSA − SPOT mix", "1"), ("BOSA − SPOT mix", "1 unpaired")]
    assert rows[0]["mean [95% CI]"].endswith("(n = 1, no interval)") and rows[1]["mean [95% CI]"] == "trained on other rows"


def test_a_run_on_the_target_alone_pairs_by_the_target_rows():
    def cell(run, sources, **summary):
        return suites.Cell("t", run, 0, {"machine": {"isa": ["avx2"]}, **summary}, Path("."), "spot", tuple(sources))

    target_only = cell("spot-target", [], data_sha256="a")
    assert suites.pairing(cell("bosa", ["s"], data_sha256="m", target_sha256="a"), target_only) == "data"
    assert suites.pairing(cell("bosa", ["s"], data_sha256="m", target_sha256="b"), target_only) is None
    assert suites.pairing(cell("bosa", ["s"], data_sha256="m"), target_only) == "machine"  # a cell from before target_sha256
    assert suites.pairing(cell("bosa", ["s"], data_sha256="m"), cell("spot-mix", ["s"], data_sha256="n")) is None


def test_the_t_interval_of_paired_differences():
    mean, lo, hi = stats.t_interval(np.array([1.0, 2.0, 3.0]))
    assert mean == 2.0 and hi - mean == pytest.approx(scipy.stats.t.ppf(0.975, 2) / np.sqrt(3))
    assert stats.t_interval(np.array([4.0])) is None


def test_report_tables_are_the_seeds_mean_std_and_count(results, tmp_path):
    root = tmp_path / "results"
    shutil.copytree(results, root)
    for suite in ("table1", "ablations", "quadruped"):  # the same cells laid out as Table 1, the ablations, ...
        shutil.copytree(root / "paper" / "sensitivity", root / "paper" / suite)
    (root / "paper" / "quadruped" / "filmstrips").mkdir()
    for name, height in (("bosa", 30), ("spot", 20)):
        Image.new("RGB", (120, height), "red").save(root / "paper" / "quadruped" / "filmstrips" / f"{name}.png")
    written = reports.write_ledger(root)
    summary = lambda task, run, seed: json.loads((root / "paper" / "sensitivity" / task / run / f"seed{seed}" / "summary.json").read_text())
    for task in TASKS:
        for run in RUNS:
            for key in ("final_score", "last_k_mean"):
                x = np.array([summary(task, run, s)[key] for s in (0, 1)])
                assert f"{x.mean():.1f} ± {x.std():.1f} (2)" in (root / "paper" / "sensitivity" / "report.md").read_text()
            x = np.array([summary(task, run, s)["final_score"] for s in (0, 1)])
            row = next(r for r in written[root / "paper" / "sensitivity"] if r["task"] == task)
            assert row[run] == f"{x.mean():.1f} ± {x.std():.1f} (2)"
    assert [r["task"] for r in written[root / "paper" / "table1"]] == ["hopper-50pct", "hopper-100pct"]
    assert list(written[root / "paper" / "table1"][0]) == ["task", "SPOT mix", "BOSA"]  # the paper's column order
    md = (root / "paper" / "sensitivity" / "report.md").read_text()
    assert "tier paper, 20 updates" in md and "| P(BOSA > SPOT mix) | 2 |" in md and "IQM [95% CI]" in md
    assert "\\begin{tabular}" in (root / "paper" / "table1" / "report.tex").read_text()
    rows = tables.paired_differences(suites.suites(root / "paper" / "table1")[root / "paper" / "table1"], "table1")
    assert [(r["task"], r["difference"], r["seeds"]) for r in rows] == [(t, "BOSA − SPOT mix", "2") for t in TASKS]
    d = np.array([summary("hopper-50pct", "bosa", s)["final_score"] - summary("hopper-50pct", "spot-mix", s)["final_score"] for s in (0, 1)])
    assert rows[0]["mean [95% CI]"].startswith(f"{d.mean():.1f} [") and "BOSA − SPOT mix" in (root / "paper" / "table1" / "report.md").read_text()
    last = tables.paired_differences(suites.suites(root / "paper" / "table1")[root / "paper" / "table1"], "table1", "last_k_mean")
    d = np.array([summary("hopper-50pct", "bosa", s)["last_k_mean"] - summary("hopper-50pct", "spot-mix", s)["last_k_mean"] for s in (0, 1)])
    assert last[0]["mean [95% CI]"].startswith(f"{d.mean():.1f} [") and "The same differences of the mean of the last" in (root / "paper" / "table1" / "report.md").read_text()
    q = np.array([summary("hopper-50pct", "spot-mix", s)["last_metrics"]["q"] for s in (0, 1)])
    assert f"| hopper-50pct | SPOT mix | {q.mean():.1f} ± {q.std():.1f} (2) | - | - | - | - |" in (root / "paper" / "table1" / "report.md").read_text()
    figures = {"sensitivity": ["sensitivity-fraction.png"], "ablations": ["ablations.png"], "table1": [], "quadruped": ["quadruped.png"]}
    for suite, names in figures.items():
        for name in ["curves-hopper-50pct.png", "curves-hopper-100pct.png", *names]:
            assert (root / "paper" / suite / name).stat().st_size > 0
    sheet = Image.open(root / "paper" / "quadruped" / "filmstrips.png")
    assert sheet.size == (120, 50) and sheet.getpixel((5, 40)) == (255, 0, 0)  # both strips, one per row
    assert "[filmstrips.png](filmstrips.png)" in (root / "paper" / "quadruped" / "report.md").read_text()


def test_bootstrap_cis_hold_their_estimates_and_are_reproducible(results):
    (cells,) = suites.suites(results).values()
    scores = suites.values(cells)
    groups = [(scores[t, "bosa"],) for t in TASKS]
    pooled = lambda groups: stats.iqm(np.concatenate([a for (a,) in groups]))
    point, lo, hi = stats.bootstrap(pooled, groups)
    assert lo <= point <= hi and stats.bootstrap(pooled, groups) == (point, lo, hi)
    pairs = [(scores[t, "bosa"], scores[t, "spot-mix"]) for t in TASKS]
    poi = lambda groups: np.mean([stats.improvement(x, y) for x, y in groups])
    point, lo, hi = stats.bootstrap(poi, pairs)
    assert lo <= point <= hi and 0 <= lo and hi <= 1
    for x, y in pairs:  # P(X > Y) is Mann-Whitney's U over |X||Y|
        assert stats.improvement(x, y) == pytest.approx(scipy.stats.mannwhitneyu(x, y).statistic / (len(x) * len(y)))
    x = np.random.default_rng(0).normal(50, 30, 13)
    assert stats.iqm(x) == pytest.approx(scipy.stats.trim_mean(x, 0.25))
    assert stats.optimality_gap(np.array([50.0, 120.0])) == 25.0


def test_readme_block_is_rendered_from_the_committed_ledger():
    assert readme.block(REPO / "README.md") == readme.render(REPO / "results", REPO)


def test_update_readme_rewrites_only_its_block(results, tmp_path):
    root = tmp_path / "results"
    shutil.copytree(results / "paper" / "sensitivity" / "hopper-50pct", root / "cpu" / "table1" / "hopper-mass-medium")  # as a development task
    path = tmp_path / "README.md"
    path.write_text(f"# x\n\n## Results\n\n{readme.START}\nold\n{readme.END}\n\nafter\n")
    assert readme.update(path, root) and not readme.update(path, root)
    block = readme.block(path)
    assert block == readme.render(root, tmp_path) and "[cpu/table1](results/cpu/table1/report.md)" in block
    assert "| run | hopper-mass-medium | walker2d-joint-medium |" in block and "| cpu/table1: BOSA |" in block
    assert "| task | SPOT mix | BOSA |" in block  # Table 1 in the paper's column order
    assert path.read_text().startswith("# x\n\n## Results\n\n") and path.read_text().endswith("\n\nafter\n")


def test_demo_prints_the_ledgers_development_numbers_beside_its_own(results, tmp_path):
    from rich.console import Console

    from bosa import demo

    root = tmp_path / "results"
    shutil.copytree(results / "paper" / "sensitivity" / "hopper-50pct", root / "cpu" / "table1" / "hopper-mass-medium")
    console = Console(record=True, width=200)
    demo._print_ledger(console, root)
    text = console.export_text()
    x = np.array([json.loads((root / "cpu" / "table1" / "hopper-mass-medium" / "bosa" / f"seed{s}" / "summary.json").read_text())["final_score"] for s in (0, 1)])
    assert "| cpu/table1: BOSA |" in text and f"{x.mean():.1f} ± {x.std():.1f} (2)" in text and "tier paper" in text
    demo._print_ledger(console, tmp_path / "empty")
    assert "holds no development-task runs" in console.export_text()


def test_next_lists_cells_seed_major_and_marks_the_first_unfinished(results, data_file, tmp_path):
    root = tmp_path / "results"
    shutil.copytree(results, root)
    spec = _spec(tmp_path, data_file, seeds=(0, 1, 2))
    proc = subprocess.run(
        [sys.executable, "-m", "bosa.cli", "sweep", str(spec), "--ledger", str(root), "--next", "1", "--dry-run"],
        capture_output=True, text=True, check=True, env={**os.environ, "COLUMNS": "1000"},  # a line per run
    )  # fmt: skip
    lines = [line for line in proc.stdout.splitlines() if "bosa train" in line]
    listed = [(int(re.search(r"--seed (\d+)", line)[1]), re.search(r"/(hopper-\d+pct)/", line)[1]) for line in lines]
    assert listed == [(seed, task) for seed in (0, 1, 2) for task in TASKS for _ in RUNS]  # every task's seed 0 first
    assert [line.split()[0] for line in lines] == ["done"] * 8 + ["next"] * 2 + ["new"] * 2  # the next cell: 50pct, seed 2


def test_a_request_another_suite_holds_is_copied_not_trained(results, data_file, tmp_path):
    root = tmp_path / "results"
    shutil.copytree(results, root)
    spec = _spec(tmp_path, data_file, suite="development")
    assert {r.status() for r in sweep.load(spec, ledger_root=root)[1]} == {"copy"}
    (tmp_path / "out" / "hopper-50pct" / "bosa").mkdir(parents=True)  # a sweep beside this one has started a run
    proc = subprocess.run(
        [sys.executable, "-m", "bosa.cli", "sweep", str(spec), "--ledger", str(root)],
        capture_output=True, text=True, check=True, env={**os.environ, "COLUMNS": "1000"},
    )  # fmt: skip
    lines = proc.stdout.splitlines()
    assert sum(line.startswith("copy ") for line in lines) == 8 and any("0 to train" in line for line in lines)
    assert not any((tmp_path / "out").rglob("config.json"))  # nothing trained, and no report of nothing
    folder = root / "paper" / "table3" / "hopper-50pct" / "bosa"  # `bosa train --ledger` copies as well
    got = train.run("bc", str(data_file), 0.5, seed=1, out=tmp_path / "run", sets=SETS, progress=False, ledger=folder)
    assert got == folder / "seed1" and not (tmp_path / "run").exists()
    assert json.loads((got / "summary.json").read_text())["copy_of"] == "paper/sensitivity/hopper-50pct/bosa/seed1"
    for cell in (root / "paper" / "development").glob("*/*/seed*"):
        original = root / "paper" / "sensitivity" / cell.relative_to(root / "paper" / "development")
        copied, summary = json.loads((cell / "summary.json").read_text()), json.loads((original / "summary.json").read_text())
        assert copied == {**summary, "copy_of": original.relative_to(root).as_posix()}
        assert (cell / "evals.csv").read_bytes() == (original / "evals.csv").read_bytes()
    for folder in (root / "paper" / "sensitivity", root / "paper" / "development"):  # as development tasks
        for task in TASKS:
            (folder / task).rename(folder / ("hopper-mass-medium" if task == "hopper-50pct" else "walker2d-joint-medium"))
    dev, rows = readme.development(root)
    assert len(dev) == 8 and [r["run"] for r in rows] == ["paper/sensitivity: bosa", "paper/sensitivity: spot-mix"]  # each run once


def test_another_tier_records_into_its_own_cells_and_run_folders(data_file, tmp_path):
    spec = _spec(tmp_path, data_file)
    (out, runs), (cpu_out, cpu_runs) = sweep.load(spec, ledger_root=tmp_path / "results"), sweep.load(spec, "cpu", tmp_path / "results")
    assert cpu_out == out.with_name(out.name + "-cpu") and runs[0].ledger == tmp_path / "results" / "paper" / "sensitivity" / "hopper-50pct" / "spot-mix"
    assert [r.ledger.relative_to(tmp_path / "results" / "cpu") for r in cpu_runs] == [r.ledger.relative_to(tmp_path / "results" / "paper") for r in runs]
    assert {r.tier for r in cpu_runs} == {"cpu"} and not {r.out for r in cpu_runs} & {r.out for r in runs}


def test_task_filter_keeps_one_tasks_runs_and_rejects_unknown_ones(data_file, tmp_path):
    _, runs = sweep.load(_spec(tmp_path, data_file, seeds=(0, 1)))
    kept = sweep.select(runs, tasks=("hopper-100pct",))
    assert [(r.task, r.name, r.seed) for r in kept] == [("hopper-100pct", n, s) for s in (0, 1) for n in RUNS]
    assert [r.name for r in sweep.select(runs, only=("bosa",), tasks=("hopper-50pct",))] == ["bosa", "bosa"]
    with pytest.raises(UserError, match="--task: not in the spec: hopper-7pct \\(it has hopper-100pct, hopper-50pct\\)"):
        sweep.select(runs, tasks=("hopper-7pct",))


@pytest.mark.slow
def test_ray_backend_trains_a_cell_into_the_ledger(results, data_file, tmp_path):
    root = tmp_path / "results"
    shutil.copytree(results, root)
    lines = []
    # Ray runs its workers at nice 15 (to keep its own daemons responsive): one tiny run only.
    spec = _spec(tmp_path, data_file, seeds=(0, 1, 2))
    sweep.run(spec, backend="ray", only=("bosa",), log=lines.append, ledger_root=root, next_cells_n=1)
    assert any("1 to train" in line for line in lines) and any("done  bosa seed 2" in line for line in lines)
    _, runs = sweep.load(spec, ledger_root=root)
    assert [(r.task, r.name, r.seed) for r in runs if r.status() != "done"] == [
        ("hopper-50pct", "spot-mix", 2), ("hopper-100pct", "spot-mix", 2), ("hopper-100pct", "bosa", 2),
    ]  # fmt: skip
    assert len(ledger.cells(root)) == 9
