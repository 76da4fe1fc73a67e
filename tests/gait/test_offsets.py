"""``GaitArrays.offsets_aligned`` and ``assess(offsets=...)`` against a known constant offset per recorded leg."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from exoctrl.errors import InputError
from exoctrl.gait.dataset import GaitArrays


def _arrays(rng: np.random.Generator) -> GaitArrays:
    """Two trials x two legs of a periodic walk, 250 samples per leg."""
    n = 1000
    f = np.tile(np.linspace(0.0, 4.0, 250, endpoint=False) % 1.0, 4)
    X = np.column_stack([0.35 * np.cos(2 * np.pi * f), 0.5 + 0.45 * np.sin(np.pi * f) ** 2]) + rng.normal(
        0, 0.01, (n, 2)
    )
    labels = np.repeat(np.arange(4), 250)
    return GaitArrays(
        X=X,
        U=rng.normal(size=(n, 2)),
        subject=np.zeros(n, dtype=int),
        phase=(f >= 0.5).astype(int),
        cycle=(labels * 4 + np.floor(np.tile(np.linspace(0.0, 4.0, 250, endpoint=False), 4))).astype(int),
        trial=labels // 2,
        side=labels % 2,
        fraction=f,
        subject_names=["A"],
        trials=[{}, {}],
    )


def test_each_recorded_leg_is_moved_to_the_target_and_keeps_its_shape():
    rng = np.random.default_rng(0)
    base = _arrays(rng)
    offsets = rng.normal(0, 0.15, (4, 2))  # one static sensor offset per (trial, side)
    shifted = dataclasses.replace(base, X=base.X + offsets[base.trial * 2 + base.side])
    target = np.array([0.05, 0.6])
    aligned = shifted.offsets_aligned(target)
    for leg in range(4):
        m = base.trial * 2 + base.side == leg
        np.testing.assert_allclose(aligned.X[m].mean(axis=0), target, atol=1e-12)
        # the known offset is gone: the same result as aligning the walk without it
        np.testing.assert_allclose(aligned.X[m], base.offsets_aligned(target).X[m], atol=1e-12)
    np.testing.assert_array_equal(aligned.U, shifted.U)
    np.testing.assert_array_equal(shifted.X, base.X + offsets[base.trial * 2 + base.side])  # the input is not changed


@pytest.mark.parametrize("target", [[0.1], [np.nan, 0.2], [0.1, np.inf], [[0.1, 0.2]]])
def test_a_bad_target_names_it(target):
    with pytest.raises(InputError, match="offset target"):
        _arrays(np.random.default_rng(1)).offsets_aligned(target)


def test_assess_refuses_an_unknown_choice_and_a_reference_without_its_mean():
    from exoctrl.gait.assessment import assess

    class Reference:  # only what assess reads before it would start
        phase_boundaries = (0.0, 0.5)
        training_summary: dict = {}

    arrays = _arrays(np.random.default_rng(2))
    with pytest.raises(InputError, match="offsets 'zero'"):
        assess(arrays, Reference(), offsets="zero")
    with pytest.raises(InputError, match="no training state mean"):
        assess(arrays, Reference(), offsets="align")
