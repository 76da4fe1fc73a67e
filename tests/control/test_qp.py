"""The correction QP: OSQP and the closed form against the CasADi (qpOASES) reference on random instances."""

from __future__ import annotations

import numpy as np
import pytest

from exoctrl.control.qp import CorrectionQP, casadi_reference
from exoctrl.control.types import QP_INFEASIBLE, QP_SOLVED


def _instances(n: int, seed: int):
    rng = np.random.default_rng(seed)
    for i in range(n):
        th = rng.uniform(0, np.pi, 2)
        rows = np.stack([np.cos(th), np.sin(th)], axis=1)
        if i % 7 == 0:
            rows[1] = 0.0  # a leg without constraint
        centre = rng.normal(0, 0.3, 4)
        half = rng.uniform(0.05, 1.5, 4)  # some boxes miss the nullspace line: infeasible
        yield rng.normal(0, 1, 4), rng.normal(0, 0.3, 4), centre - half, centre + half, rows


@pytest.fixture(scope="module")
def reference():
    return casadi_reference(weights=(1.0, 2.0, 0.5, 1.5), lam=0.05, mu=0.2)


@pytest.mark.parametrize("solver", ["osqp", "exact"])
def test_matches_casadi_reference(reference, solver):
    qp = CorrectionQP(weights=(1.0, 2.0, 0.5, 1.5), lam=0.05, mu=0.2, solver=solver)
    d = [0.0] * 4
    n_solved = n_infeasible = 0
    for target, d_prev, lb, ub, rows in _instances(400, seed=3):
        ref = reference(target, d_prev, lb, ub, rows)
        status = qp.solve(target, d_prev, lb, ub, rows.ravel(), d)
        if ref is None:
            assert status == QP_INFEASIBLE
            assert d == [0.0] * 4
            n_infeasible += 1
            continue
        assert status == QP_SOLVED
        n_solved += 1
        np.testing.assert_allclose(d, ref, atol=1e-6)
        x = np.asarray(d)
        assert abs(rows[0] @ x[:2]) <= 1e-9 and abs(rows[1] @ x[2:]) <= 1e-9
        assert np.all(x >= lb) and np.all(x <= ub)
    # both kinds of instance occurred
    assert n_solved > 300 and n_infeasible > 10


def test_unconstrained_interior_solution_is_analytic():
    # no bound active, no constraint: d = (W t + mu d_prev) / (W + lam + mu), by hand
    w, lam, mu = np.array([1.0, 2.0, 3.0, 4.0]), 0.1, 0.3
    t, dp = np.array([0.1, -0.2, 0.05, 0.0]), np.array([0.02, 0.0, -0.01, 0.03])
    expected = (w * t + mu * dp) / (w + lam + mu)
    for solver in ("osqp", "exact"):
        d = [0.0] * 4
        assert CorrectionQP(w, lam, mu, solver=solver).solve(t, dp, -np.ones(4), np.ones(4), [0.0] * 4, d) == QP_SOLVED
        np.testing.assert_allclose(d, expected, atol=1e-9)


def test_projection_onto_nullspace_line_by_hand():
    # a = (0.6, 0.8): d must lie on n = (-0.8, 0.6); with W = I and lam = mu = 0, d = n (n . t)
    t = np.array([1.0, 0.0, 0.0, 0.0])
    rows = [0.6, 0.8, 0.0, 0.0]
    for solver in ("osqp", "exact"):
        d = [0.0] * 4
        CorrectionQP(lam=0.0, mu=0.0, solver=solver).solve(t, np.zeros(4), -np.ones(4) * 5, np.ones(4) * 5, rows, d)
        np.testing.assert_allclose(d, [0.64, -0.48, 0.0, 0.0], atol=1e-9)


def test_repair_keeps_equality_and_bounds_when_osqp_is_inaccurate():
    # without polishing and with loose tolerances OSQP's answer misses the equality; the repair on the
    # feasible segment must restore |a d| <= 1e-9 and the bounds, close to the reference
    ref = casadi_reference()
    qp = CorrectionQP(eps=1e-2, polish=False)
    d = [0.0] * 4
    checked = 0
    for target, d_prev, lb, ub, rows in _instances(200, seed=5):
        r = ref(target, d_prev, lb, ub, rows)
        if r is None or qp.solve(target, d_prev, lb, ub, rows.ravel(), d) != QP_SOLVED:
            continue
        x = np.asarray(d)
        assert abs(rows[0] @ x[:2]) <= 1e-9 and abs(rows[1] @ x[2:]) <= 1e-9
        assert np.all(x >= lb) and np.all(x <= ub)
        assert np.max(np.abs(x - r)) < 0.1
        checked += 1
    assert qp.n_repaired > 10 and checked > 100


def test_bad_parameters_rejected():
    with pytest.raises(ValueError, match="weights"):
        CorrectionQP(weights=(1.0, 0.0, 1.0, 1.0))
    with pytest.raises(ValueError, match="solver"):
        CorrectionQP(solver="gurobi")
