"""A diagnostic, not the paper's objective: copy a finished BOSA run's pre-training phases into a
new run folder and let every source row within K steps of a fall (an episode that ends in a
terminal) pass the filter. The filter cuts nearly all of those rows on walker2d's joint-noise
source (`scripts/filter_cuts.py`), so the critic never sees the source's falls; training the new
folder with the original run's command (`--out NEW --resume --no-reuse`, printed) tests whether
that is what makes BOSA's critics run away. At one seed the main phase draws the same random
numbers as the original run, so the two are a paired comparison.
  python scripts/filter_pass_falls.py RUN_DIR SOURCE.npz NEW_DIR [--steps K]"""

import argparse
import json
import shutil
from pathlib import Path

import numpy as np
from filter_cuts import steps_before_fall  # this script's folder is on sys.path

p = argparse.ArgumentParser()
p.add_argument("run", type=Path)
p.add_argument("source", type=Path)
p.add_argument("new", type=Path)
p.add_argument("--steps", type=int, default=20, help="rows this many steps before a fall, or nearer, pass")
a = p.parse_args()
record = json.loads((a.run / "config.json").read_text())
n_target = record["data"]["n_target"]
src = np.load(a.source)
to_end, falls = steps_before_fall(src["terminals"], src["timeouts"])
near_fall = falls & (to_end <= a.steps)

a.new.mkdir(parents=True)
(a.new / "checkpoints").mkdir()
for phase in ("behavior", "transition"):  # finished phases: `bosa train --resume` loads, never refits them
    shutil.copy(a.run / "checkpoints" / f"{phase}.ckpt", a.new / "checkpoints")
    if (a.run / f"metrics-{phase}.csv").exists():
        shutil.copy(a.run / f"metrics-{phase}.csv", a.new)
columns = dict(np.load(a.run / "columns-transition.npz"))
logp = columns["transition_logp"]
logp[n_target:][near_fall] = np.inf
np.savez(a.new / "columns-transition.npz", **columns)
# --no-reuse: the copied phases with an edited column must never be published as the genuine ones
command = "bosa " + record["command"].split("cli.py ", 1)[1].replace(str(a.run), str(a.new)) + " --no-reuse"
record["command"] = f"{command}  # after scripts/filter_pass_falls.py --steps {a.steps}"
(a.new / "config.json").write_text(json.dumps(record, indent=2))
print(f"{near_fall.sum()} source rows within {a.steps} steps of a fall now pass; train with:\n{command}")
