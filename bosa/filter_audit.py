"""What BOSA's transition filter cut, measured against the target simulator.

A BOSA run stores every D_mix row's `transition_logp` (`columns-transition.npz`). This audit sets
that beside what only a simulator-built benchmark knows, each row's true mismatch to the target
dynamics (`bosa.data.oracle`), and writes `filter.json` and `filter.png` into the run:

- pass rates on the target rows the ensemble was fitted on, on held-out target rows (the
  early-stopping holdout, and rows of the target dataset outside the run's subset), and on the
  source rows;
- for "cut" as a detector of "mismatch above τ" (restorable source rows, a few τ): recall,
  precision, and the AUROC of the score −log T̂;
- the pass rate of source rows binned by their distance to the nearest fitted target state
  (D_mix std units), beside that distance for held-out target rows: a filter that cuts by
  novelty rather than by dynamics shows here.

Held-out rows and the novelty distances use a seeded sample of at most `SAMPLE` rows.
"""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np
from scipy.stats import rankdata

from bosa import atomic, checkpoint, envs, plotting
from bosa.algos import bosa, common, transition_filter
from bosa.data import SOURCE, TARGET, Dataset, fingerprint, oracle
from bosa.engine import rundir
from bosa.engine.chunk import init_state, make_spec, phase_key
from bosa.engine.config import from_dict

SAMPLE = 20_000
TAU_FRACTIONS = (1.0, 0.1, 0.01)  # τ as fractions of the filter's tolerance
NOVELTY_BINS = 5


def _share(mask: np.ndarray) -> float | None:
    return float(mask.mean()) if mask.size else None


def _sample(index: np.ndarray, seed: int) -> np.ndarray:
    if len(index) <= SAMPLE:
        return index
    return np.sort(np.random.default_rng(seed).choice(index, SAMPLE, replace=False))


def auroc(score: np.ndarray, positive: np.ndarray) -> float | None:
    """P(score of a positive > score of a negative), ties counting one half (Mann-Whitney)."""
    n_pos, n_neg = int(positive.sum()), int((~positive).sum())
    if n_pos == 0 or n_neg == 0:
        return None
    ranks = rankdata(score)
    return float((ranks[positive].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def nearest_distance(queries: np.ndarray, points: np.ndarray, block: int = 256) -> np.ndarray:
    """Euclidean distance from each query to its nearest point, `block` queries at a time."""
    points = points.astype(np.float32)
    p2 = (points**2).sum(1)
    out = np.empty(len(queries), np.float32)
    for i in range(0, len(queries), block):
        q = queries[i : i + block].astype(np.float32)
        d2 = (q**2).sum(1)[:, None] + p2[None, :] - 2.0 * q @ points.T
        out[i : i + block] = np.sqrt(np.maximum(d2.min(1), 0.0))
    return out


def _ensemble_logp(run_dir: Path, config: bosa.Config, mixed: Dataset, rows: Dataset, seed: int) -> np.ndarray:
    """The run's fitted ensemble's `transition_logp` of `rows`, as the filter computes it."""
    phase = bosa.pretrain(config)[1]
    key = phase_key(seed, phase.name)
    template = init_state(phase.init, jax.random.fold_in(key, 0), make_spec(mixed), config)
    state, _ = checkpoint.load(run_dir / "checkpoints" / f"{phase.name}.ckpt", template)
    data = {k: np.asarray(getattr(rows, k)) for k in ("observations", "actions", "next_observations")}
    chunk = config.filter_chunk or transition_filter.auto_filter_chunk()
    logp = transition_filter.transition_logp(state.model, config.ensemble, data, jax.random.PRNGKey(seed), config.filter_samples, chunk)
    return np.asarray(logp)


def audit(run_dir: Path, config: bosa.Config, mixed: Dataset, env: str | None, seed: int, outside: Dataset | None = None) -> dict:
    """The audit of BOSA run `run_dir` on D_mix `mixed`; `outside`: target rows the run never saw.
    Its `oracle` part (and the figure) needs an env the oracle restores (`oracle.RESTORABLE`)."""
    with np.load(run_dir / "columns-transition.npz") as f:
        logp = f["transition_logp"]
    passed = logp > config.filter_threshold
    target, source = mixed.domain == TARGET, mixed.domain == SOURCE
    xy = np.concatenate([mixed.observations, mixed.actions, mixed.next_observations], 1)
    holdout = np.asarray(common.held_out(xy, config.transition_holdout)) & target if config.transition_holdout else np.zeros(len(mixed), bool)
    fitted = target & ~holdout
    std = mixed.normalization()[1]
    unseen = outside.take(_sample(np.arange(len(outside)), seed)) if outside is not None and len(outside) else None
    rates = {"target_fitted": _share(passed[fitted]), "target_holdout": _share(passed[holdout]), "source": _share(passed[source])}
    if unseen is not None:
        rates["target_outside"] = _share(_ensemble_logp(run_dir, config, mixed, unseen, seed) > config.filter_threshold)
    tolerance = oracle.filter_tolerance(mixed.obs_dim, config.kl_weight, config.filter_threshold)
    simulated = env is not None and envs.parse_variant(env)[0] in oracle.RESTORABLE
    fitted_states = mixed.observations[fitted] / std
    queries = _sample(np.flatnonzero(source), seed)
    distance = nearest_distance(mixed.observations[queries] / std, fitted_states)
    edges = np.quantile(distance, np.linspace(0, 1, NOVELTY_BINS + 1))
    bins = np.clip(np.searchsorted(edges, distance, side="right") - 1, 0, NOVELTY_BINS - 1)
    novelty = [
        {"from": float(edges[b]), "to": float(edges[b + 1]), "rows": int((bins == b).sum()), "pass": _share(passed[queries][bins == b])}
        for b in range(NOVELTY_BINS)
    ]
    out = {
        "threshold": float(config.filter_threshold), "tolerance": float(tolerance), "filter_by": config.filter_by, "pass": rates,
        "oracle": _against_oracle(run_dir, mixed, env, logp, passed, std, tolerance, config.filter_threshold, seed) if simulated else None,
        "novelty": {
            "bins": novelty, "source_median": float(np.median(distance)),
            "target_outside_median": float(np.median(nearest_distance(unseen.observations / std, fitted_states))) if unseen is not None else None,
        },
    }  # fmt: skip
    atomic.write_json(run_dir / "filter.json", out)
    return out


def _against_oracle(run_dir: Path, mixed: Dataset, env: str, logp, passed, std, tolerance: float, threshold: float, seed: int) -> dict:
    """The source rows' true mismatch, and "cut" as a detector of a mismatch above τ; draws `filter.png`."""
    truth = oracle.cached(mixed, env, fingerprint(mixed))
    mismatch = oracle.squared_mismatch(mixed, truth, std)
    source = mixed.domain == SOURCE
    known = source & truth.restorable
    detection = []
    for fraction in TAU_FRACTIONS:
        tau = fraction * tolerance
        bad, cut = mismatch[known] > tau, ~passed[known]
        detection.append({
            "tau": float(tau), "positives": int(bad.sum()), "recall": _share(cut[bad]), "precision": _share(bad[cut]),
            "auroc": auroc(-logp[known], bad),
        })  # fmt: skip
    figure(run_dir / "filter.png", logp, mismatch, mixed.domain, truth.restorable, threshold, tolerance, seed)
    return {**oracle.summary(mismatch[source], truth.restorable[source], tolerance), "detection": detection}


def figure(path: Path, logp, mismatch, domain, restorable, threshold: float, tolerance: float, seed: int) -> Path:
    """The filter's log T̂ against the oracle's mismatch, one colour per domain (a sample of rows)."""
    fig, ax = plotting.axes((6.4, 4.2))
    shown = []
    for value, name, colour in ((SOURCE, "source", "tab:orange"), (TARGET, "target", "tab:blue")):
        rows = _sample(np.flatnonzero((domain == value) & restorable), seed + value)[:4000]
        shown.append(logp[rows])
        ax.scatter(np.maximum(mismatch[rows], 1e-12), logp[rows], s=3, alpha=0.4, color=colour, label=f"{name} rows", rasterized=True)
    low = np.percentile(np.concatenate(shown), 1) if sum(map(len, shown)) else threshold
    ax.set_ylim(bottom=max(low, threshold - 40))  # the threshold's neighbourhood, not the far tail
    ax.axhline(threshold, color="k", lw=1, ls="--", label="filter threshold ε'")
    ax.axvline(tolerance, color="tab:red", lw=1, ls=":", label="tolerance of an exact decoder")
    ax.set_xscale("log")
    ax.set_xlabel("true mismatch Σ((s' − s'*)/std)² in the target env (oracle; 10⁻¹² and below at the left)")
    ax.set_ylabel("filter's min-ensemble log T̂(s'|s,a)")
    ax.set_title("What the filter sees against what the simulator knows")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, markerscale=3)
    return plotting.save(fig, path, dpi=90)


def write_for_run(run_dir: Path, mixed: Dataset, env: str | None, seed: int, outside: Dataset | None) -> dict | None:
    """`audit` for a BOSA run that fitted the filter on source rows (reads its `config.json`); None for
    any other run. Without a simulator the oracle can restore (`oracle.RESTORABLE`) its `oracle` is None."""
    record = rundir.read_record(Path(run_dir) / "config.json")
    if record.get("algo") != "bosa":
        return None
    config = from_dict(bosa.Config, record["config"])
    if not bosa.uses_filter(config) or not (Path(run_dir) / "columns-transition.npz").exists() or not (mixed.domain == SOURCE).any():
        return None  # no filter, or no source row for it to judge
    return audit(Path(run_dir), config, mixed, env, seed, outside)
