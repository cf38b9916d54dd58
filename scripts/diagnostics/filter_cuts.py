"""Where BOSA's one-time filter cuts a source dataset: pass rates, terminal rows (the target's
too), how near the source's falls (trajectories that end in a terminal) its cuts lie, and how
many kept source rows bootstrap from a next state whose own row is cut (so no TD term fits Q there).
Source rows follow the target rows in D_mix (`bosa.data.mix`), so the run's
`columns-transition.npz` lines up with the source dataset after `n_target` rows.
  python scripts/diagnostics/filter_cuts.py RUN_DIR SOURCE [--threshold LOG]   (SOURCE: a zoo name or a file)"""

import argparse
import json
import math
from pathlib import Path

import numpy as np

from bosa import zoo

p = argparse.ArgumentParser()
p.add_argument("run", type=Path)
p.add_argument("source")
p.add_argument("--threshold", type=float, default=math.log(0.2), help="ε'_th (default: bosa's log 0.2)")
a = p.parse_args()
d = json.loads((a.run / "config.json").read_text())["data"]
n_target = d["n_target"]
logp = np.load(a.run / "columns-transition.npz")["transition_logp"]
src = zoo.load(a.source)
cut, target_cut = logp[n_target:] < a.threshold, logp[:n_target] < a.threshold
term = src.terminals
to_fall = src.steps_before_fall()
falls = to_fall >= 0
print(f"pass: target {1 - target_cut.mean():.3f}, source {1 - cut.mean():.3f} ({cut.sum()} source rows cut)")
print(f"terminal rows cut: {(cut & term).sum()} of {term.sum()} ({cut[term].mean():.1%})")
target_term = zoo.load_mix(d["target"], d["target_fraction"], [], 0).terminals  # D_mix's target rows
print(f"target terminal rows cut: {(target_cut & target_term).sum()} of {target_term.sum()}")
for lo, hi in ((0, 0), (1, 5), (6, 20), (21, 50), (51, 200), (201, len(cut))):
    m = falls & (to_fall >= lo) & (to_fall <= hi)
    print(f"rows {lo}-{hi if hi < len(cut) else 'more'} steps before a fall: {m.sum():7d}, {cut[m].mean():.1%} cut")
print(f"rows of trajectories that time out or are cut off: {(~falls).sum()}, {cut[~falls].mean():.1%} cut; cut rows within 20 steps "
      f"of a fall: {(cut & falls & (to_fall <= 20)).sum() / cut.sum():.0%}")
not_last = np.ones(len(cut), bool)
not_last[[b - 1 for _, b in src.episode_bounds()]] = False
kept = ~cut & not_last
print(f"kept source rows with a next row: {kept.sum()}, whose next row is cut: {cut[np.flatnonzero(kept) + 1].mean():.1%}")
