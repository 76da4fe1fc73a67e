"""``sim.evaluate``'s GPS against the norm with and without the timing lag, on curves of known shift and offset."""

from __future__ import annotations

import numpy as np
import pytest
from exoctrl.sim.evaluate import gps_and_lag_removed
from exoctrl.sim.reference import default_normative_path, normative_curves


@pytest.fixture(scope="module")
def means() -> np.ndarray:
    path = default_normative_path()
    if not path.is_file():
        pytest.skip("the shared normative curves are not here")
    norm = normative_curves(path)
    means = np.column_stack([norm["hip"][0], norm["knee"][0]])
    means[-1] = means[0]  # a periodic cycle (the recorded 100 % point differs from 0 % by a little)
    return means


def _shifted(means: np.ndarray, points: int) -> np.ndarray:
    body = np.roll(means[:-1], points, axis=0)
    return np.vstack([body, body[:1]])


def test_a_pure_lag_scores_zero_once_removed(means):
    as_is, removed = gps_and_lag_removed(_shifted(means, 2), means)  # 2 of 50 points: 4 % of the cycle
    assert as_is > 2.0 and removed == pytest.approx(0.0, abs=1e-9)


def test_an_offset_is_not_taken_for_a_lag(means):
    # +3 deg on the hip, -4 deg on the knee: GPS = sqrt((9 + 16) / 2) whatever the shift
    curves = _shifted(means, -3) + np.array([3.0, -4.0])
    as_is, removed = gps_and_lag_removed(curves, means)
    assert removed == pytest.approx(np.sqrt(12.5), rel=1e-9) and as_is > removed
