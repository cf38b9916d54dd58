"""Where BOSA's one-time filter cuts a source dataset: pass rates, terminal rows, distance to an
episode's end. Source rows follow the target rows in D_mix (`bosa.train`), so the run's
`columns-transition.npz` lines up with the source `.npz` after `n_target` rows.
  python scripts/filter_cuts.py RUN_DIR SOURCE.npz [--threshold LOG]"""

import argparse
import json
import math
from pathlib import Path

import numpy as np

p = argparse.ArgumentParser()
p.add_argument("run", type=Path)
p.add_argument("source", type=Path)
p.add_argument("--threshold", type=float, default=math.log(0.2), help="ε'_th (default: bosa's log 0.2)")
a = p.parse_args()
n_target = json.loads((a.run / "config.json").read_text())["data"]["n_target"]
logp = np.load(a.run / "columns-transition.npz")["transition_logp"]
src = np.load(a.source)
cut, target_cut = logp[n_target:] < a.threshold, logp[:n_target] < a.threshold
term = src["terminals"].astype(bool)
ends = np.flatnonzero(term | src["timeouts"].astype(bool))
to_end = ends[np.minimum(np.searchsorted(ends, np.arange(len(cut))), len(ends) - 1)] - np.arange(len(cut))
print(f"pass: target {1 - target_cut.mean():.3f}, source {1 - cut.mean():.3f} ({cut.sum()} source rows cut)")
print(f"terminal rows cut: {(cut & term).sum()} of {term.sum()} ({cut[term].mean():.1%})")
for k in (0, 1, 2, 5, 10, 20, 50):
    print(f"rows {k:2d} steps before an end: {cut[to_end == k].mean():.1%} cut")
print(f"rows > 50 steps from an end: {cut[to_end > 50].mean():.1%} cut; cut rows within 10 / 50 steps "
      f"of an end: {(cut & (to_end <= 10)).sum() / cut.sum():.0%} / {(cut & (to_end <= 50)).sum() / cut.sum():.0%}")
