"""The mismatch oracle: every row's true next state in a target env, from the simulator itself.

A source row (s, a, s') was collected under other dynamics. Restoring the target env's MuJoCo
state from s and stepping it with a gives the next state s'* that the target env would have
produced; the mismatch s' − s'* is what BOSA's transition filter is meant to detect. Only a
simulator-built benchmark can know it.

The locomotion envs observe (qpos without the x position, qvel), and x changes none of their
dynamics, so s determines the state exactly, except where the observation clips a velocity
(hopper and walker2d clip qvel to ±10): such a row is marked unrestorable and never guessed.
The solver's warm start is not in the observation; a cold start changes s'* only within the
solver's tolerance.

All rows go through `mujoco.rollout` in blocks (one C call per block, no Python per row). The
result is cached per (the dataset's arrays, target env) in `$BOSA_DATA/oracle/`.
"""

from __future__ import annotations

import io
import os
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
from mujoco import rollout

from bosa import envs
from bosa.data.dataset import Dataset
from bosa.errors import UserError
from bosa.paths import data_root

RESTORABLE = {"hopper": 10.0, "walker2d": 10.0, "halfcheetah": None}  # base env -> its observation's velocity clip
BLOCK = 8192  # rows per rollout call


@dataclass(frozen=True)
class Truth:
    """Per row: the target env's next observation (NaN where unrestorable) and whether s restores."""

    next_observations: np.ndarray  # [N, obs_dim] float32
    restorable: np.ndarray  # [N] bool


def _target_model(env: str) -> tuple[str, mujoco.MjModel, int]:
    base, shifts = envs.parse_variant(env)
    if base not in RESTORABLE:
        raise UserError(f"the mismatch oracle restores {', '.join(RESTORABLE)} from their observations; '{base}' is not one of them")
    if any(isinstance(s, envs.JointNoise) for s in shifts):
        raise UserError(f"target env '{env}' has action noise: its next state is random, so no row has one true next state")
    gym_env = envs.make(env)
    model, frame_skip = gym_env.unwrapped.model, gym_env.unwrapped.frame_skip
    gym_env.close()
    return base, model, frame_skip


def _restorable(base: str, obs: np.ndarray, nq: int) -> np.ndarray:
    clip = RESTORABLE[base]
    finite = np.isfinite(obs).all(1)
    return finite if clip is None else finite & (np.abs(obs[:, nq - 1 :]) < clip).all(1)


def _observe(base: str, state: np.ndarray, nq: int) -> np.ndarray:
    """The env's observation of full-physics states [time, qpos, qvel]: qpos without x, qvel clipped."""
    qpos, qvel = state[:, 2 : 1 + nq], state[:, 1 + nq :]
    clip = RESTORABLE[base]
    return np.concatenate([qpos, qvel if clip is None else np.clip(qvel, -clip, clip)], 1)


def true_next(data: Dataset, env: str, progress=None) -> Truth:
    """Step the target env from every row's state with its action (`progress`: a `bosa.progress.Progress`)."""
    base, model, frame_skip = _target_model(env)
    nq, nv = model.nq, model.nv
    if data.obs_dim != nq - 1 + nv or data.act_dim != model.nu:
        raise UserError(f"dataset dims {data.obs_dim}/{data.act_dim} do not match env '{env}' ({nq - 1 + nv}/{model.nu})")
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    if mujoco.mj_stateSize(model, spec) != 1 + nq + nv:
        raise UserError(f"env '{env}' has state beyond qpos and qvel; the oracle cannot restore it")
    mj_data = mujoco.MjData(model)
    n = len(data)
    ok = _restorable(base, data.observations, nq)
    out = np.full((n, data.obs_dim), np.nan, np.float32)
    if progress is not None:
        progress.phase("oracle", n, unit="rows")
    for start in range(0, n, BLOCK):
        rows = np.flatnonzero(ok[start : start + BLOCK]) + start
        state = np.zeros((len(rows), 1 + nq + nv))
        state[:, 2 : 1 + nq + nv] = data.observations[rows]  # x (qpos[0]) stays 0: no dynamics depend on it
        control = data.actions[rows, None, :].astype(np.float64)
        if len(rows):
            final, _ = rollout.rollout(model, mj_data, state, control, nstep=frame_skip, initial_warmstart=np.zeros((1, nv)))
            out[rows] = _observe(base, final[:, -1], nq)
        if progress is not None:
            progress.advance(min(start + BLOCK, n))
    return Truth(out, ok)


def squared_mismatch(data: Dataset, truth: Truth, std: np.ndarray) -> np.ndarray:
    """Per row Σ_d ((s' − s'*)_d / std_d)², NaN where unrestorable."""
    return (((data.next_observations - truth.next_observations) / std) ** 2).sum(1)


def cache_path(data: Dataset, env: str, digest: str) -> Path:
    return data_root() / "oracle" / f"{digest[:20]}-{env}-{len(data)}.npz"


def cached(data: Dataset, env: str, digest: str, progress=None) -> Truth:
    """`true_next`, computed once per (rows, target env): `digest` is the rows' sha256 (`data.fingerprint`)."""
    path = cache_path(data, env, digest)
    if path.exists():
        with np.load(path) as f:
            return Truth(f["next_observations"], f["restorable"])
    truth = true_next(data, env, progress)
    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    np.savez(buf, next_observations=truth.next_observations, restorable=truth.restorable)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(buf.getvalue())
    os.replace(tmp, path)
    return truth


def summary(sq: np.ndarray, restorable: np.ndarray, tolerance: float | None = None) -> dict:
    """Mean, median, 99th percentile of the squared mismatch over the restorable rows, how many are
    not restorable, and (with `tolerance`) the share of restorable rows above it."""
    x = sq[restorable]
    out = {"rows": int(len(sq)), "unrestorable": int((~restorable).sum())}
    if len(x):
        out |= {"mean": float(x.mean()), "median": float(np.median(x)), "p99": float(np.quantile(x, 0.99))}
        if tolerance is not None:
            out |= {"tolerance": float(tolerance), "above": float((x > tolerance).mean())}
    return out


def filter_tolerance(obs_dim: int, kl_weight: float, log_threshold: float) -> float:
    """The largest Σ_d ((s' − μ)_d / std_d)² that passes BOSA's filter `log T̂ > log_threshold` when
    the decoder's mean μ is exact: its std is fixed at √(β/4), so log T̂ is at most
    −(d/2)·log(πβ/2) and falls by the squared error over 2·(β/4)."""
    return kl_weight / 2 * (-(obs_dim / 2) * np.log(np.pi * kl_weight / 2) - log_threshold)
