"""Loading a finished or running run back: its algorithm, latest main-phase state and record."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import numpy as np

from bosa import checkpoint, evaluate
from bosa.algos import api
from bosa.engine import rundir
from bosa.engine.chunk import init_state
from bosa.engine.config import from_dict
from bosa.errors import UserError


def templates(algo: api.Algorithm, config, spec: api.Spec) -> dict:
    """Freshly initialized states of every phase, by name: the tree shapes checkpoints load into."""
    states, key = {}, jax.random.PRNGKey(0)
    for phase in algo.phases(config, api.Phase("main", 1, algo.init, algo.update)):
        states[phase.name] = init_state(phase.init, key, dataclasses.replace(spec, pretrained=dict(states)), config)
    return states


def load_run(run_dir: str | Path):
    """(algorithm, main-phase state, config.json record) from a run directory's latest checkpoint."""
    from bosa import algos

    run_dir = Path(run_dir)
    if not (run_dir / "config.json").exists():
        raise UserError(f"{run_dir} is not a run directory (no config.json)")
    record = rundir.read_record(run_dir / "config.json")
    ckpt = run_dir / "checkpoints" / "main.ckpt"
    if not ckpt.exists():
        raise UserError(f"{run_dir} has no main-phase checkpoint yet")
    algo = algos.get(record["algo"])
    config = from_dict(algo.Config, record["config"])
    d = record["data"]
    spec = api.Spec(d["obs_dim"], d["act_dim"], np.zeros(d["obs_dim"], np.float32), np.ones(d["obs_dim"], np.float32), d["n_target"], d["n_source"])
    state, meta = checkpoint.load(ckpt, templates(algo, config, spec)["main"])
    return algo, state, {**record, "step": meta["step"]}


def evaluate_run(run_dir: str | Path, episodes: int = 10) -> tuple[dict, dict]:
    """Evaluate a run's latest main-phase policy in its target env: (summary, config.json record)."""
    if episodes < 1:
        raise UserError(f"--episodes must be at least 1, got {episodes}")
    algo, state, record = load_run(run_dir)
    policy = jax.jit(algo.act)
    result = evaluate.evaluate(lambda obs: np.asarray(policy(state, obs)), record["env"], episodes, record["seed"])
    return {"step": record["step"], **result.summary()}, record
