"""The deadband calibrated on a walk (exoctrl.control.band) against a walk with a known nullspace error."""

from __future__ import annotations

import math

import numpy as np
import pytest

from exoctrl.control.band import calibrated_band, walk_errors
from exoctrl.control.constraints import PhaseConstraints
from exoctrl.control.synthetic import LimitCyclePolicy
from exoctrl.errors import InputError
from exoctrl.learning.reference import BAND_BINS

DT = 0.001
STRIDE = 1.2  # s
# known constant rows per phase (unit), the same for both legs
ROWS = np.array([[1.0, 0.0], [0.6, 0.8], [0.0, 1.0]])
# each leg's nullspace error magnitude, rad/s: the left leg off the reference by 0.3, the right by 0.1
OFF = (0.3, 0.1)


def _walk(seconds: float = 12.0, scale: float = 1.0):
    """A walk whose velocity is pi(x) (x ``scale``) plus OFF[leg] along the leg's nullspace direction.

    The contacts are square waves of the stride (left on the ground for the first 60 % from its heel strike, the
    right half a stride later), so that the event estimator's fraction is the true one once it has locked.
    """
    policy = LimitCyclePolicy()
    time = np.arange(0.0, seconds, DT)
    frac = (time / STRIDE) % 1.0
    q = np.zeros((time.size, 4))
    qd = np.zeros((time.size, 4))
    contact = np.zeros((time.size, 2))
    for leg in (0, 1):
        f = (frac + 0.5 * leg) % 1.0
        angle = 2 * np.pi * f
        q[:, 2 * leg] = 0.3 + 0.3 * np.cos(angle)
        q[:, 2 * leg + 1] = 0.6 + 0.3 * np.sin(angle)
        contact[:, leg] = f < 0.6
        k = np.searchsorted(policy.phase_boundaries, f, side="right") - 1
        a = ROWS[k]
        normal = np.column_stack([-a[:, 1], a[:, 0]])  # unit, orthogonal to the row: the nullspace direction
        pi = policy.predict(q[:, 2 * leg : 2 * leg + 2]) * scale
        qd[:, 2 * leg : 2 * leg + 2] = pi + OFF[leg] * normal
        # a task-space velocity (along the row) that the nullspace projection removes
        qd[:, 2 * leg : 2 * leg + 2] += 0.7 * np.sin(3 * angle)[:, None] * a
    return policy, time, q, qd, contact


def _boundary_free(fraction: np.ndarray, boundaries, margin: float = 0.005) -> np.ndarray:
    """Samples away from phase boundaries (the estimator's k and the walk's may differ there by one tick)."""
    d = np.min([np.abs((fraction - b + 0.5) % 1.0 - 0.5) for b in boundaries], axis=0)
    return d > margin


def test_walk_errors_are_the_known_nullspace_error():
    policy, time, q, qd, contact = _walk()
    walk = walk_errors(policy, PhaseConstraints(ROWS), time, q, qd, contact)
    valid = walk["valid"]
    assert not valid[: int(STRIDE / DT)].any()  # no lock before the second left heel strike
    assert valid[int(3 * STRIDE / DT) :].all()
    for leg in (0, 1):
        true = ((time / STRIDE) + 0.5 * leg) % 1.0
        ok = valid & _boundary_free(true, policy.phase_boundaries)
        np.testing.assert_allclose(walk["fraction"][ok, leg], true[ok], atol=2e-3)
        np.testing.assert_allclose(walk["error"][ok, leg], OFF[leg], atol=1e-9)
    assert np.all(walk["scale"][valid] == 1.0)


def test_calibrated_band_is_the_leg_own_error_and_leaves_the_policy_alone():
    policy, time, q, qd, contact = _walk()
    policy.nullspace_band = np.full(BAND_BINS, 9.0)
    policy.metadata = {"source": "test"}
    for leg, off in (("right", OFF[1]), ("left", OFF[0])):
        cal = calibrated_band(policy, PhaseConstraints(ROWS), time, q, qd, contact, leg=leg, after=3 * STRIDE)
        assert cal.nullspace_band.shape == (BAND_BINS,)
        # a constant error: every bin's quantile is it (boundary ticks can only be a hair off)
        np.testing.assert_allclose(cal.nullspace_band, off, atol=1e-6)
        assert cal.metadata["source"] == "test" and leg in cal.metadata["band"]
    assert np.all(policy.nullspace_band == 9.0) and "band" not in policy.metadata


def test_band_of_a_per_cycle_reference_is_in_its_units():
    """A reference on rad per cycle: the tick scales pi_ref and the band by the stride frequency."""
    f = 1.0 / STRIDE
    policy, time, q, qd, contact = _walk(scale=f)
    policy.metadata = {"actions": "phase"}
    cal = calibrated_band(policy, PhaseConstraints(ROWS), time, q, qd, contact, leg="right", after=3 * STRIDE)
    np.testing.assert_allclose(cal.nullspace_band, OFF[1] / f, rtol=1e-6)


def test_bad_input():
    policy, time, q, qd, contact = _walk(seconds=4.0)
    rows = PhaseConstraints(ROWS)
    with pytest.raises(InputError, match="leg 'middle'"):
        calibrated_band(policy, rows, time, q, qd, contact, leg="middle")
    with pytest.raises(InputError, match="walk: need"):
        walk_errors(policy, rows, time, q[:, :2], qd, contact)
    q_bad = q.copy()
    q_bad[5, 1] = math.nan
    with pytest.raises(InputError, match="finite"):
        walk_errors(policy, rows, time, q_bad, qd, contact)
    # too short after `after` to cover the cycle
    with pytest.raises(InputError, match="bins of the cycle; walk longer"):
        calibrated_band(policy, rows, time, q, qd, contact, leg="right", after=3.9)
