"""``GaitArrays.offsets_aligned`` and ``assess(offsets=...)`` against a known constant offset per recorded leg."""

from __future__ import annotations

import numpy as np
import pytest

from exoctrl.errors import InputError
from exoctrl.gait.dataset import GaitArrays

BINS = 20
CURVE = np.column_stack(  # the target: a mean (hip, knee) curve per bin of the cycle, rad
    [
        0.35 * np.cos(2 * np.pi * (np.arange(BINS) + 0.5) / BINS),
        0.5 + 0.45 * np.sin(np.pi * (np.arange(BINS) + 0.5) / BINS) ** 2,
    ]
)


def _arrays(fraction: np.ndarray, leg: np.ndarray, X: np.ndarray) -> GaitArrays:
    n = len(fraction)
    return GaitArrays(
        X=X,
        U=np.random.default_rng(0).normal(size=(n, 2)),
        subject=np.zeros(n, dtype=int),
        phase=(fraction >= 0.5).astype(int),
        cycle=leg.astype(int),
        trial=leg // 2,
        side=leg % 2,
        fraction=fraction,
        subject_names=["A"],
        trials=[{"source": "a.csv"}, {"source": "b.csv"}],
    )


def _walk(rng: np.random.Generator, offsets: np.ndarray) -> GaitArrays:
    """Two trials x two legs whose angles are the target curve plus that leg's known offset.

    The legs cover the cycle unevenly: leg 0 all of it, leg 1 a step window (0.1-0.6), leg 2 mostly its second
    half, leg 3 all of it. Within a bin each angle is the bin's target value, so the exact answer is known."""
    fraction, leg = [], []
    for k, (lo, hi, n) in enumerate(((0.0, 1.0, 300), (0.1, 0.6, 120), (0.0, 1.0, 80), (0.0, 1.0, 200))):
        f = rng.uniform(lo, hi, n)
        if k == 2:
            f = np.concatenate([f, rng.uniform(0.5, 1.0, 400)])
        fraction.append(f)
        leg.append(np.full(len(f), k))
    fraction, leg = np.concatenate(fraction), np.concatenate(leg)
    bins = np.minimum((fraction * BINS).astype(int), BINS - 1)
    return _arrays(fraction, leg, CURVE[bins] + offsets[leg])


def test_each_recorded_leg_loses_exactly_its_offset_however_it_covers_the_cycle():
    rng = np.random.default_rng(0)
    offsets = rng.normal(0, 0.15, (4, 2))  # one static sensor offset per (trial, side)
    walk = _walk(rng, offsets)
    bins = np.minimum((walk.fraction * BINS).astype(int), BINS - 1)
    aligned = walk.offsets_aligned(CURVE)
    np.testing.assert_allclose(aligned.X, CURVE[bins], atol=1e-12)  # the known offsets are gone, nothing else moved
    np.testing.assert_array_equal(aligned.U, walk.U)
    np.testing.assert_array_equal(walk.X, CURVE[bins] + offsets[walk.trial * 2 + walk.side])  # input unchanged
    # the plain sample mean would be biased by the uneven coverage: the step window's mean is not the curve's
    window = walk.trial * 2 + walk.side == 1
    assert np.abs(walk.X[window].mean(axis=0) - offsets[1] - CURVE.mean(axis=0)).max() > 0.05


def test_a_target_with_empty_bins_uses_the_bins_both_cover():
    rng = np.random.default_rng(1)
    offsets = rng.normal(0, 0.15, (4, 2))
    walk = _walk(rng, offsets)
    holes = CURVE.copy()
    holes[[0, 7, 8, 19]] = np.nan  # bins the reference never saw
    bins = np.minimum((walk.fraction * BINS).astype(int), BINS - 1)
    np.testing.assert_allclose(walk.offsets_aligned(holes).X, CURVE[bins], atol=1e-12)
    # one row: a single mean for the whole cycle (a reference learnt without fractions)
    one = walk.offsets_aligned(np.array([[0.1, 0.6]]))
    for leg in range(4):
        m = walk.trial * 2 + walk.side == leg
        np.testing.assert_allclose(one.X[m].mean(axis=0), [0.1, 0.6], atol=1e-12)


@pytest.mark.parametrize("target", [[0.1, 0.2], [[0.1]], [[np.nan, 0.2]], [[0.1, 0.2, 0.3]]])
def test_a_bad_target_says_what_it_must_be(target):
    walk = _walk(np.random.default_rng(2), np.zeros((4, 2)))
    with pytest.raises(InputError, match=r"offset target must be a \(bins, 2\) curve"):
        walk.offsets_aligned(target)


def test_a_leg_outside_every_bin_of_the_target_is_named():
    walk = _walk(np.random.default_rng(3), np.zeros((4, 2)))
    only_late = np.full_like(CURVE, np.nan)
    only_late[-1] = CURVE[-1]  # the step window (leg 1: 0.1-0.6) never reaches the last bin
    with pytest.raises(InputError, match="'a.csv' side 1: covers no bin"):
        walk.offsets_aligned(only_late)


def test_assess_refuses_an_unknown_choice_and_a_reference_without_its_curve():
    from exoctrl.gait.assessment import assess

    class Reference:  # only what assess reads before it would start
        phase_boundaries = (0.0, 0.5)
        training_summary: dict = {}

    walk = _walk(np.random.default_rng(4), np.zeros((4, 2)))
    with pytest.raises(InputError, match="offsets 'zero'"):
        assess(walk, Reference(), offsets="zero")
    with pytest.raises(InputError, match="no training mean curve"):
        assess(walk, Reference(), offsets="align")
