"""The augmentation sources of the paper's appendix (Algorithms 1 and 2)."""

import numpy as np
import pytest

from bosa.data import Dataset
from bosa.data.augment import noise_source, pseudo_model_source
from bosa.errors import UserError
from bosa.data import augmentation


def linear_target(n=4000, seed=0):
    """s' = s + 0.1·[a, a, 2a₀] with 2-dim actions and 3-dim states."""
    rng = np.random.default_rng(seed)
    s = rng.normal(size=(n, 3)).astype(np.float32)
    a = rng.uniform(-1, 1, (n, 2)).astype(np.float32)
    nxt = s + 0.1 * np.concatenate([a, 2 * a[:, :1]], 1)
    timeouts = np.zeros(n, bool)
    timeouts[99::100] = True
    return Dataset(s, a, rng.normal(size=n), nxt, np.zeros(n, bool), timeouts, metadata={"env": "toy"})


def true_next(d):
    return d.observations + 0.1 * np.concatenate([d.actions, 2 * d.actions[:, :1]], 1)


def test_noise_source_adds_one_bounded_scalar_per_transition():
    src = noise_source(linear_target(), amplitude=0.2, size=3000, seed=1)
    noise = src.next_observations - true_next(src)
    assert len(src) == 3000 and np.all(np.abs(noise) <= 0.2 + 1e-5)
    np.testing.assert_allclose(noise, noise[:, :1].repeat(3, 1), atol=1e-5)  # the same n on every dim
    assert noise[:, 0].std() > 0.1  # spread over U[-0.2, 0.2] (std 0.115)
    assert np.all(src.timeouts == ~src.terminals)
    assert src.metadata["augmentation"]["kind"] == "noise"
    np.testing.assert_array_equal(src.next_observations, noise_source(linear_target(), 0.2, 3000, 1).next_observations)


@pytest.mark.slow
def test_pseudo_model_source_is_poor_early_and_better_late():
    src = pseudo_model_source(linear_target(), size=20_000, seed=0)
    err = np.linalg.norm(src.next_observations - true_next(src), axis=1)
    early, late = err[:2000].mean(), err[-2000:].mean()
    assert late < 0.6 * early, (early, late)
    assert late > 0.01  # still a noisy, imperfect model: a real shift, not a copy of the target


def test_augmentation_specs():
    target = linear_target()
    assert augmentation("noise:0.05", target).metadata["augmentation"]["amplitude"] == 0.05
    with pytest.raises(UserError, match="needs a number"):
        augmentation("noise:abc", target)
