"""The command line of scripts/diagnostics/tier_agreement.py, run as a user runs it, on two real
BOSA runs that differ only in their pre-training budget."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from bosa import train
from bosa.data import save
from hopper_controller import rollouts

SCRIPT = Path(__file__).parent.parent / "scripts" / "diagnostics" / "tier_agreement.py"
pytestmark = pytest.mark.slow  # trains BOSA runs and runs the script on them
TINY = ["vae_hidden=16", "hidden=16,16", "ensemble=2", "filter_samples=2", "steps=20", "chunk=10", "eval_every=20", "eval_episodes=1"]


def test_longer_pre_training_scores_held_out_rows_higher_and_cuts_are_compared(tmp_path):
    save(rollouts(2000), tmp_path / "target.npz")
    save(rollouts(2000, noise=0.3, seed=1), tmp_path / "source.npz")
    runs = {}
    for n in (20, 400):
        sets = [*TINY, f"vae_steps={n}", f"transition_steps={n}"]
        runs[n] = train.run("bosa", str(tmp_path / "target.npz"), 0.5, [str(tmp_path / "source.npz")], out=tmp_path / f"run{n}", sets=sets, progress=False)
    out = tmp_path / "agreement.json"
    subprocess.run([sys.executable, str(SCRIPT), str(runs[20]), str(runs[400]), "--rows", "300", "--json", str(out)], check=True, capture_output=True)
    result = json.loads(out.read_text())
    short, long = (result["runs"][str(runs[n])] for n in (20, 400))
    assert result["heldout_rows"] == 300 and short["evaluations"] == long["evaluations"] == 1
    assert long["behavior_heldout_logp"] > short["behavior_heldout_logp"]
    assert long["transition_heldout_logp_min"] > short["transition_heldout_logp_min"]
    assert [row["exp_threshold"] for row in result["filter"]] == [0.01, 0.08, 0.1, 0.2]
    for row in result["filter"]:
        assert 0 <= row["cut_jaccard"] <= 1 and all(0 <= x <= 1 for x in row["source_pass"] + row["target_pass"])
    assert result["filter"][0]["source_pass"][1] >= result["filter"][-1]["source_pass"][1]  # a stricter threshold passes fewer

    alone = tmp_path / "alone.json"
    subprocess.run([sys.executable, str(SCRIPT), str(runs[400]), "--rows", "300", "--json", str(alone)], check=True, capture_output=True)
    single = json.loads(alone.read_text())
    assert single["runs"] == {str(runs[400]): long}  # one run: its own figures, no overlap
    assert [(r["target_pass"], r["source_pass"]) for r in single["filter"]] == [(r["target_pass"][1:], r["source_pass"][1:]) for r in result["filter"]]
    assert all("cut_jaccard" not in r for r in single["filter"])


def test_runs_of_different_tasks_are_refused(tmp_path):
    save(rollouts(600), tmp_path / "target.npz")
    runs = [train.run("bosa", str(tmp_path / "target.npz"), f, out=tmp_path / f"run{f}", sets=[*TINY, "vae_steps=5", "transition_steps=5"], progress=False) for f in (0.5, 1.0)]
    proc = subprocess.run([sys.executable, str(SCRIPT), *map(str, runs)], capture_output=True, text=True)
    assert proc.returncode != 0 and "must share the task" in proc.stderr
