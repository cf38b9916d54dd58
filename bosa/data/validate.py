"""Dataset validation: every problem found, one clear line each.

`validate` works on a `Dataset` or on the raw arrays read from a file (so a
missing key is reported instead of crashing), and keeps going after the first
problem so that `bosa data validate` can list them all.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from bosa.data.dataset import FIELDS, Dataset
from bosa.errors import UserError

# The action space of every base env (Hopper/Walker2d/HalfCheetah/Ant-v5) is
# Box(-1, 1); it is the default when no env is given.
DEFAULT_ACTION_BOUNDS = (-1.0, 1.0)
FLAGS = ("terminals", "timeouts")
NDIMS = {"observations": 2, "next_observations": 2, "actions": 2}  # the others are 1-D
# States and rewards of these MuJoCo envs stay within ~1e3 (hopper's and walker2d's velocities
# are clipped to ±10, ant's contact forces to ±1, a reward is about a velocity); a value beyond
# this is corrupt data (a unit or dtype mix-up), which would only make training diverge.
MAX_MAGNITUDE = 1e6
METADATA_STRINGS = ("env", "quality", "name")  # what bosa reads from a dataset's metadata


class ValidationError(UserError):
    """A malformed dataset; `problems` holds one line per problem."""

    def __init__(self, problems: list[str], source: str | None = None):
        self.problems = [f"{source}: {p}" if source else p for p in problems]
        super().__init__("\n".join(self.problems))


def _first(mask: np.ndarray) -> tuple[int, ...]:
    return tuple(int(i) for i in np.argwhere(mask)[0])


def validate(data: Dataset | Mapping[str, np.ndarray], variant: str | None = None, metadata=None) -> list[str]:
    """Problems with `data` and its `metadata` (a Dataset's own by default; empty if none). With
    `variant`, dims and action bounds come from its env."""
    arrays = data.arrays() if isinstance(data, Dataset) else dict(data)
    problems = _metadata_problems(data.metadata if metadata is None and isinstance(data, Dataset) else metadata)
    problems += [f"missing key '{k}'" for k in FIELDS if k not in arrays]
    present = {k: np.asarray(arrays[k]) for k in (*FIELDS, "domain") if k in arrays}
    problems += [f"'{k}' should be {NDIMS.get(k, 1)}-D, got a scalar" for k, v in present.items() if v.ndim == 0]
    present = {k: v for k, v in present.items() if v.ndim}  # a scalar has nothing more to check
    if not present:
        return problems

    ref = "observations" if "observations" in present else next(iter(present))
    n = len(present[ref])
    if n == 0:
        problems.append("dataset is empty (0 transitions)")
    for k, v in present.items():
        if len(v) != n:
            problems.append(f"length mismatch: '{k}' has {len(v)} rows but '{ref}' has {n}")

    for k, v in present.items():
        want = NDIMS.get(k, 1)
        if v.ndim != want:
            problems.append(f"'{k}' should be {want}-D, got shape {v.shape}")
    obs, nxt = present.get("observations"), present.get("next_observations")
    if obs is not None and nxt is not None and obs.ndim == nxt.ndim == 2 and obs.shape[1] != nxt.shape[1]:
        problems.append(f"'next_observations' have dim {nxt.shape[1]} but 'observations' have {obs.shape[1]}")

    for k, v in present.items():
        if v.dtype.kind not in "biuf":
            problems.append(f"'{k}' has non-numeric dtype {v.dtype}")
        elif v.dtype.kind == "f" and not np.isfinite(v).all():
            bad = ~np.isfinite(v)
            problems.append(f"'{k}' has {int(bad.sum())} NaN/inf values (first at row {_first(bad)[0]})")
    for k in ("observations", "next_observations", "rewards"):
        v = present.get(k)
        if v is not None and v.dtype.kind in "biuf":  # by value: an integer array is checked alike
            v = v.astype(np.float64)
            with np.errstate(invalid="ignore"):
                huge = np.isfinite(v) & (np.abs(v) > MAX_MAGNITUDE)
            if huge.any():
                where = _first(huge)
                problems.append(
                    f"'{k}' has {int(huge.sum())} values beyond ±{MAX_MAGNITUDE:g} (first at row {where[0]}: "
                    f"{v[where]:g}); no MuJoCo env here produces such magnitudes"
                )
    for k in (*FLAGS, "domain"):
        v = present.get(k)
        if v is not None and v.dtype.kind in "biuf" and v.size and not np.isin(v, (0, 1)).all():
            bad = ~np.isin(v, (0, 1))
            what = "0 (target) / 1 (source)" if k == "domain" else "0/1"
            problems.append(f"'{k}' has values other than {what} (first at row {_first(bad)[0]}: {v[bad][0]})")

    act = present.get("actions")
    act_dim = act.shape[1] if act is not None and act.ndim == 2 else None
    low, high = (np.full(act_dim or 0, b, np.float32) for b in DEFAULT_ACTION_BOUNDS)
    if variant is not None:
        env_problems, low, high = _check_env(variant, obs, act)
        problems += env_problems
    if act_dim and act.dtype.kind in "biuf" and act_dim == len(low):
        act = act.astype(np.float64)
        with np.errstate(invalid="ignore"):
            bad = (act < low) | (act > high)
        if bad.any():
            row, dim = _first(bad)
            problems.append(
                f"actions out of bounds {_bounds(low, high)}: {int(bad.sum())} values "
                f"(first at row {row}, dim {dim}: {act[row, dim]:g})"
            )
    return problems


def _metadata_problems(metadata) -> list[str]:
    if metadata is None:
        return []
    if not isinstance(metadata, dict):
        return [f"metadata should be a JSON object, got {type(metadata).__name__}"]
    wrong = {k: metadata[k] for k in METADATA_STRINGS if metadata.get(k) is not None and not isinstance(metadata[k], str)}
    return [f"metadata '{k}' should be a string, got {v!r}" for k, v in wrong.items()]


def _bounds(low: np.ndarray, high: np.ndarray) -> str:
    if low.size and (low == low.flat[0]).all() and (high == high.flat[0]).all():
        return f"[{low.flat[0]:g}, {high.flat[0]:g}]"
    return f"[{low.tolist()}, {high.tolist()}]"


def _check_env(variant: str, obs, act) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Dim problems against `variant`'s env, and its action bounds."""
    from bosa import envs

    env = envs.make(variant)
    obs_dim, space = env.observation_space.shape[0], env.action_space
    env.close()
    act_dim = space.shape[0]
    problems = []
    if obs is not None and obs.ndim == 2 and obs.shape[1] != obs_dim:
        problems.append(f"observation dim {obs.shape[1]} does not match env '{variant}' (expects {obs_dim})")
    if act is not None and act.ndim == 2 and act.shape[1] != act_dim:
        problems.append(f"action dim {act.shape[1]} does not match env '{variant}' (expects {act_dim})")
    return problems, space.low.astype(np.float32), space.high.astype(np.float32)


def check(data: Dataset | Mapping[str, np.ndarray], variant: str | None = None, source: str | None = None, metadata=None):
    """`validate`, raising `ValidationError` with every problem if there is any."""
    problems = validate(data, variant, metadata)
    if problems:
        raise ValidationError(problems, source)
