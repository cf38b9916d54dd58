"""D_mix, assembled in one place: the target's subset, then every source, each row labelled.

`training_mix` is what `bosa train` trains on: a seeded subset of whole target trajectories
(`--target-fraction`, subset seed 0), then the sources in order. A source is a `Dataset`
(a file or a zoo name the caller resolved) or an augmentation spec generated from the subset:
`noise:AMPLITUDE` (the paper's noising augmentation) or `pseudo-model` (its model-based
augmentation with a deliberately under-trained model), each as large as the subset.
"""

from __future__ import annotations

import hashlib
from typing import Sequence

import numpy as np

from bosa.data import augment
from bosa.data.dataset import FIELDS, TARGET, Dataset, concat
from bosa.errors import UserError


def is_augmentation(spec: str) -> bool:
    """Whether a `--source` names data generated from the target rather than a dataset."""
    kind, _, arg = spec.partition(":")
    return kind == "noise" or (kind == "pseudo-model" and not arg)


def noise_amplitude(spec: str) -> float:
    """The amplitude of `noise:AMPLITUDE`: a positive, finite number (NaN would write NaN rows)."""
    arg = spec.partition(":")[2]
    try:
        amplitude = float(arg)
    except ValueError:
        raise UserError(f"--source noise:AMPLITUDE needs a number, got '{spec}'") from None
    if not 0 < amplitude < float("inf"):
        raise UserError(f"--source {spec}: the amplitude must be a positive number, got {arg}")
    return amplitude


def augmentation(spec: str, target: Dataset, seed: int = 0) -> Dataset:
    """The source `spec` (`noise:AMPLITUDE` or `pseudo-model`) generated from `target`."""
    if spec.partition(":")[0] == "noise":
        return augment.noise_source(target, noise_amplitude(spec), seed=seed)
    return augment.pseudo_model_source(target, seed=seed)


def mix(target: Dataset, sources: Sequence[Dataset] = ()) -> Dataset:
    """Target rows first (domain 0), then every source (domain 1): the layout the sampler expects."""
    for source in sources:
        if (source.obs_dim, source.act_dim) != (target.obs_dim, target.act_dim):
            name = source.metadata.get("name") or source.metadata.get("env") or "a source"
            raise UserError(
                f"{name} has obs/act dims {source.obs_dim}/{source.act_dim}, "
                f"the target {target.obs_dim}/{target.act_dim}: a source must match the target's dims"
            )
    if not sources:
        return target.replace(domain=np.full(len(target), TARGET, np.int8))
    if len(sources) == 1:
        return concat(target, sources[0])
    arrays = {k: np.concatenate([getattr(p, k) for p in sources]) for k in FIELDS}
    return concat(target, Dataset(**arrays, metadata={"parts": [p.metadata for p in sources]}))


def training_mix(target: Dataset, target_fraction: float, sources: Sequence[Dataset | str] = (), seed: int = 0) -> Dataset:
    """D_mix as `bosa train` builds it: the target's subset (subset seed 0), then each source;
    an augmentation spec among `sources` is generated from the subset with `seed`."""
    if target_fraction < 1:
        target = target.subset(target_fraction, seed=0)
    return mix(target, [augmentation(s, target, seed) if isinstance(s, str) else s for s in sources])


def fingerprint(data: Dataset) -> str:
    """sha256 of every array: two runs train on the same rows only where these match."""
    h = hashlib.sha256()
    for v in data.arrays().values():
        h.update(np.ascontiguousarray(v).tobytes())
    return h.hexdigest()

