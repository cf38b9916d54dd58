"""How many steps BOSA's transition ensemble needs before its filter settles (the paper's recipe,
its appendix's "Dataset and Hyper-parameters", is 10⁵ steps, ~2.2-2.4 h on 2 CPU cores). Fits the
ensemble exactly as a run does (same keys, sampler and chunks, so the ensemble at step N is the
one `--set transition_steps=N` gives) and, at each
of `--at`, computes the filter column on all target rows and a fixed sample of source rows:
quantiles, pass rates at the grid's ε'_th, and agreement with the previous checkpoint's cuts and
with a second draw of the filter's samples on the same models (the noise floor of that agreement).
Resumes from `OUT/transition.ckpt`; appends to `OUT/convergence.jsonl`, keeps each checkpoint's
cut set (`OUT/cut-STEP.npy`) and ends with each one's overlap with the last.
  python scripts/diagnostics/ensemble_convergence.py OUT [--at 5000 10000 20000] [--source-rows 100000]"""

import argparse
import json
import math
from pathlib import Path

import jax
import numpy as np

from bosa import checkpoint, engine, zoo
from bosa.algos import bosa
from bosa.data.dataset import SOURCE

p = argparse.ArgumentParser()
p.add_argument("out", type=Path)
p.add_argument("--target", default="hopper-medium")
p.add_argument("--source", default="hopper-mass-medium")
p.add_argument("--target-fraction", type=float, default=0.1)
p.add_argument("--seed", type=int, default=0)
p.add_argument("--at", type=int, nargs="+", default=[5000, 10000, 20000])
p.add_argument("--source-rows", type=int, default=100_000)
a = p.parse_args()
a.out.mkdir(parents=True, exist_ok=True)


def overlap(cut, other):
    """∩/∪ of two cut sets."""
    return round(float((cut & other).sum() / max((cut | other).sum(), 1)), 4)


data = zoo.load_mix(a.target, a.target_fraction, [a.source], a.seed)
spec = engine.make_spec(data)
config = bosa.Config()
phase = bosa.pretrain(config)[1]
assert phase.name == "transition"
device_data = engine.device_data(data)
run_chunk = engine.chunk_fn(phase.update, engine.sampler(phase, spec))
key = engine.phase_key(a.seed, phase.name)
state = engine.init_state(phase.init, jax.random.fold_in(key, 0), spec, config)
ckpt, step = a.out / "transition.ckpt", 0
if ckpt.exists():
    state, meta = checkpoint.load(ckpt, state)
    step = meta["step"]

source_idx = np.flatnonzero(data.domain == SOURCE)
rows = np.concatenate([np.arange(spec.n_target), np.random.default_rng(0).choice(source_idx, a.source_rows, replace=False)])
sample = {k: v[rows] for k, v in device_data.items()}
is_target = np.arange(len(rows)) < spec.n_target
source_sample = {k: v[~is_target] for k, v in sample.items()}  # the redraw needs only the source rows
filter_fn = jax.jit(phase.finish)
log = a.out / "convergence.jsonl"
cuts = {int(f.stem.split("-")[1]): np.load(f) for f in a.out.glob("cut-*.npy")}  # step -> source rows cut
prev_cut = cuts[max(cuts)] if cuts else None
cfg = engine.TrainConfig()
chunk_keys = jax.random.fold_in(key, 1)
for at in sorted(t for t in a.at if t > step):
    while step < at:
        length = min(cfg.chunk, at - step)
        state, metrics, ok = run_chunk(state, device_data, jax.random.fold_in(chunk_keys, step // cfg.chunk), length)
        assert bool(ok), f"diverged at step {step}"
        step += length
    checkpoint.save(ckpt, state, phase=phase.name, step=step)
    logp = np.asarray(filter_fn(state, sample, jax.random.fold_in(key, 2))[1]["transition_logp"])
    tgt, src = logp[is_target], logp[~is_target]
    cut = src < config.filter_threshold
    # The same models with fresh filter samples: the overlap that sampling noise alone allows.
    redrawn = np.asarray(filter_fn(state, source_sample, jax.random.fold_in(key, 3))[1]["transition_logp"])
    redrawn_cut = redrawn < config.filter_threshold
    row = {
        "step": step,
        "cvae_loss": float(np.asarray(metrics["cvae_loss"]).mean()),
        "target_q": dict(zip(("0.1%", "1%", "50%"), np.quantile(tgt, [0.001, 0.01, 0.5]).round(3).tolist())),
        "target_min": round(float(tgt.min()), 3),
        "source_q": dict(zip(("0.1%", "1%", "50%"), np.quantile(src, [0.001, 0.01, 0.5]).round(3).tolist())),
        "source_min": round(float(src.min()), 3),
        "source_pass": {f"log {e}": round(float((src > math.log(e)).mean()), 4) for e in (0.2, 0.1, 0.01)},
        "target_pass": round(float((tgt > config.filter_threshold).mean()), 4),
        "cuts_agree_with_previous": None if prev_cut is None else round(float((cut == prev_cut).mean()), 4),
        "cut_overlap_with_previous": None if prev_cut is None else overlap(cut, prev_cut),
        "cut_overlap_redrawn": overlap(cut, redrawn_cut),
    }  # fmt: skip
    print(json.dumps(row), flush=True)
    with log.open("a") as f:
        f.write(json.dumps(row) + "\n")
    np.save(a.out / f"cut-{step}.npy", cut)
    cuts[step] = prev_cut = cut

# How close each earlier checkpoint's cut set is to the last one's: would stopping there do?
if len(cuts) > 1:
    by_step = {n: overlap(c, cuts[max(cuts)]) for n, c in sorted(cuts.items())}
    print(json.dumps({"cut_overlap_with_step": max(cuts), "by_step": by_step}), flush=True)
