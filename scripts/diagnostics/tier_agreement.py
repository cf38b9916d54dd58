"""How far one tier's pre-training lands from another's (`--tier cpu` against `--tier paper`) on one
task and seed: the held-out log-likelihood of the behavior CVAE and of the transition ensemble,
BOSA's filter pass rates at each ε'_th of the appendix's grid with the overlap of the two cut
sets, and the two runs' scores. Given one run, its own figures (e.g. the pass rates behind a
choice of ε'_th).

Held-out rows are target transitions that the 10% subset left out: neither run trained on them.
Log-likelihoods are importance-sampled (`nets.Density.log_prob`, 10 latents) in normalized units;
the transition figure is the ensemble's minimum, the filter's statistic. The cut sets come from
each run's `columns-transition.npz` over D_mix's source rows.
  python scripts/diagnostics/tier_agreement.py RUN_A [RUN_B] [--rows 10000] [--json OUT.json]
RUN_A and RUN_B: BOSA run directories of one task and seed (SPOT runs give the behavior CVAE only).
"""

import argparse
import csv
import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from bosa import algos, atomic, checkpoint, zoo
from bosa.algos import api
from bosa.algos.transition_filter import transition_logp
from bosa.engine.config import from_dict
from bosa.engine.restore import templates

FILTER_GRID = (0.01, 0.08, 0.1, 0.2)  # exp(ε'_th), sweeps/sensitivity.toml
SAMPLES = 10


def record(run: Path) -> dict:
    return json.loads((run / "config.json").read_text())


def fitted(run: Path, phase: str):
    """The run's fitted model of `phase` ("behavior", "transition"), or None if it has none."""
    path = run / "checkpoints" / f"{phase}.ckpt"
    if not path.exists():
        return None
    rec = record(run)
    algo = algos.get(rec["algo"])
    config = from_dict(algo.Config, rec["config"])
    d = rec["data"]
    spec = api.Spec(d["obs_dim"], d["act_dim"], np.zeros(d["obs_dim"], np.float32), np.ones(d["obs_dim"], np.float32), d["n_target"], d["n_source"])
    state, _ = checkpoint.load(path, templates(algo, config, spec)[phase])
    return state.model, getattr(config, "ensemble", None)


def held_out(rec: dict, rows: int) -> dict:
    """Up to `rows` target transitions outside the run's target subset, in file order."""
    d = rec["data"]
    target = zoo.load(d["target"])
    kept = target.subset_index(d["target_fraction"], d["subset_seed"])
    rest = np.setdiff1d(np.arange(len(target)), kept)
    pick = np.sort(np.random.default_rng(0).choice(rest, min(rows, len(rest)), replace=False))
    arrays = target.arrays()
    return {k: jnp.asarray(arrays[k][pick]) for k in ("observations", "actions", "next_observations")}


def loglik(run: Path, rows: dict) -> dict:
    key = jax.random.PRNGKey(0)
    out = {}
    behavior = fitted(run, "behavior")
    if behavior is not None:
        out["behavior_heldout_logp"] = float(behavior[0].log_prob(rows["observations"], rows["actions"], key, SAMPLES).mean())
    transition = fitted(run, "transition")
    if transition is not None:
        model, members = transition
        out["transition_heldout_logp_min"] = float(transition_logp(model, members, rows, key, SAMPLES, 256).mean())
    return out


def scores(run: Path) -> dict:
    evals = [float(r["normalized_mean"]) for r in csv.DictReader((run / "evals.csv").open())]
    return {"final_score": evals[-1], "last3_mean": float(np.mean(evals[-3:])), "evaluations": len(evals)} if evals else {}


def cuts(run: Path):
    path = run / "columns-transition.npz"
    if not path.exists():
        return None
    logp = np.load(path)["transition_logp"]
    n_target = record(run)["data"]["n_target"]
    return logp[:n_target], logp[n_target:]


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", type=Path, nargs="+", help="one or two run directories")
    p.add_argument("--rows", type=int, default=10_000, help="held-out target rows to score")
    p.add_argument("--json", type=Path, help="also write the figures here")
    a = p.parse_args()
    if len(a.runs) > 2:
        p.error("give one or two run directories")
    recs = [record(r) for r in a.runs]
    same = lambda k: recs[0]["data"][k] == recs[-1]["data"][k]
    if not all(map(same, ("target", "target_fraction", "subset_seed", "sources"))) or recs[0]["seed"] != recs[-1]["seed"]:
        raise SystemExit("the two runs must share the task (target, fraction, sources) and the seed")
    rows = held_out(recs[0], a.rows)
    result = {"task": recs[0]["data"], "seed": recs[0]["seed"], "heldout_rows": int(rows["observations"].shape[0]), "runs": {}}
    for run, rec in zip(a.runs, recs):
        tier = rec["train"].get("tier", "paper")
        result["runs"][str(run)] = {"tier": tier, **loglik(run, rows), **scores(run)}
        print(f"{run} ({tier}): " + ", ".join(f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}" for k, v in result["runs"][str(run)].items() if k != "tier"))
    both = [cuts(r) for r in a.runs]
    if all(c is not None for c in both):
        result["filter"] = []
        for g in FILTER_GRID:
            th = math.log(g)
            cut = [s < th for _, s in both]
            row = {"exp_threshold": g, "target_pass": [float((t >= th).mean()) for t, _ in both], "source_pass": [float(1 - c.mean()) for c in cut]}
            if len(cut) == 2:
                union = (cut[0] | cut[1]).sum()
                row["cut_jaccard"] = float((cut[0] & cut[1]).sum() / union) if union else 1.0
            result["filter"].append(row)
            rates = lambda xs: " / ".join(f"{x:.3f}" for x in xs)
            jaccard = f", cut-set Jaccard {row['cut_jaccard']:.3f}" if "cut_jaccard" in row else ""
            print(f"exp(ε'_th) {g:g}: target pass {rates(row['target_pass'])}, source pass {rates(row['source_pass'])}{jaccard}")
    if a.json:
        atomic.write_json(a.json, result)


if __name__ == "__main__":
    main()
