"""The `Dataset`: D4RL-style transition arrays plus metadata."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from bosa.errors import UserError

FIELDS = ("observations", "actions", "rewards", "next_observations", "terminals", "timeouts")
DTYPES = {
    "observations": np.float32,
    "actions": np.float32,
    "rewards": np.float32,
    "next_observations": np.float32,
    "terminals": np.bool_,
    "timeouts": np.bool_,
}
TARGET, SOURCE = 0, 1  # values of `Dataset.domain`


@dataclass
class Dataset:
    """Transitions with leading dimension N; `domain` labels target (0) / source (1) rows."""

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_observations: np.ndarray
    terminals: np.ndarray
    timeouts: np.ndarray
    metadata: dict = field(default_factory=dict)
    domain: np.ndarray | None = None

    def __post_init__(self):
        for name in FIELDS:
            setattr(self, name, np.asarray(getattr(self, name), dtype=DTYPES[name]))
        if self.domain is not None:
            self.domain = np.asarray(self.domain, dtype=np.int8)

    def __len__(self) -> int:
        return len(self.rewards)

    def arrays(self) -> dict[str, np.ndarray]:
        """The transition arrays (and `domain` if set), by D4RL key name."""
        out = {name: getattr(self, name) for name in FIELDS}
        if self.domain is not None:
            out["domain"] = self.domain
        return out

    @property
    def obs_dim(self) -> int:
        return self.observations.shape[1]

    @property
    def act_dim(self) -> int:
        return self.actions.shape[1]

    def episode_bounds(self) -> list[tuple[int, int]]:
        """[start, end) of each trajectory; a trailing unfinished one counts too.

        A change of `domain` also ends one, so that `concat` never joins a target
        trajectory that was cut off with the first source trajectory.
        """
        done = self.terminals | self.timeouts
        if self.domain is not None:
            done[:-1] |= self.domain[1:] != self.domain[:-1]
        ends = np.flatnonzero(done) + 1
        if len(ends) == 0 or ends[-1] != len(self):
            ends = np.append(ends, len(self))
        starts = np.concatenate([[0], ends[:-1]])
        return list(zip(starts.tolist(), ends.tolist()))

    def steps_before_fall(self) -> np.ndarray:
        """Per row, how many steps after it its trajectory falls (0 on the terminal row itself), or
        -1 where the trajectory times out or is cut off instead."""
        out = np.full(len(self), -1, np.int32)
        for a, b in self.episode_bounds():
            if self.terminals[b - 1]:
                out[a:b] = np.arange(b - a - 1, -1, -1)
        return out

    def episode_returns(self) -> np.ndarray:
        return np.array([self.rewards[a:b].sum() for a, b in self.episode_bounds()])

    def take(self, index: np.ndarray, **metadata) -> Dataset:
        """Rows `index` as a new dataset; metadata updated with `metadata`."""
        arrays = {k: v[index] for k, v in self.arrays().items()}
        return Dataset(**arrays, metadata={**self.metadata, **metadata})

    def subset(self, fraction: float, seed: int = 0) -> Dataset:
        """A seeded random set of whole trajectories holding about `fraction` of the transitions."""
        return self.take(self.subset_index(fraction, seed), subset={"fraction": fraction, "seed": seed})

    def subset_index(self, fraction: float, seed: int = 0) -> np.ndarray:
        """The rows `subset(fraction, seed)` keeps, in order (the rest are held out from a run)."""
        if not 0 < fraction <= 1:
            raise UserError(f"fraction must be in (0, 1], got {fraction}")
        bounds = self.episode_bounds()
        order = np.random.default_rng(seed).permutation(len(bounds))
        goal, total, chosen = fraction * len(self), 0, []
        for i in order:
            if total >= goal:
                break
            chosen.append(i)
            total += bounds[i][1] - bounds[i][0]
        return np.concatenate([np.arange(*bounds[i]) for i in sorted(chosen)])

    def normalization(self, eps: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
        """Observation mean and std (std + eps), as TD3+BC/SPOT normalise states."""
        return self.observations.mean(0), self.observations.std(0) + eps

    def replace(self, **changes) -> Dataset:
        return dataclasses.replace(self, **changes)


def concat(target: Dataset, source: Dataset) -> Dataset:
    """D_mix = D_target ∪ D_source, each row labelled with its domain."""
    if (target.obs_dim, target.act_dim) != (source.obs_dim, source.act_dim):
        raise UserError(
            f"target dims (obs {target.obs_dim}, act {target.act_dim}) differ from "
            f"source dims (obs {source.obs_dim}, act {source.act_dim})"
        )
    parts = (target, source)
    arrays = {name: np.concatenate([getattr(d, name) for d in parts]) for name in FIELDS}
    domain = np.concatenate([np.full(len(target), TARGET), np.full(len(source), SOURCE)])
    metadata = {"mix": {"target": target.metadata, "source": source.metadata}}
    return Dataset(**arrays, metadata=metadata, domain=domain)
