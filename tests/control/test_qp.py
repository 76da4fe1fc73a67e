"""The correction QP: OSQP and the closed form against the CasADi (qpOASES) reference on random instances."""

from __future__ import annotations

import numpy as np
import pytest

from exoctrl.control.config import AssistConfig
from exoctrl.control.qp import CorrectionQP, casadi_reference, rate_to_reach
from exoctrl.control.types import QP_INFEASIBLE, QP_RATE_RELAXED, QP_SOLVED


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
    qp = CorrectionQP(solver="osqp", eps=1e-2, polish=False)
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


# ---------------------------------------------------------------------------------------------------------------
# The closed form against the real OSQP and CasADi (qpOASES) on problems drawn like the controller's (issue 12)

_VMAX = np.array([8.0, 10.0, 8.0, 10.0])  # exoctrl.joints.DEFAULT_LIMITS, rad/s
_QMIN = np.deg2rad([-30.0, -5.0, -30.0, -5.0])
_QMAX = np.deg2rad([120.0, 120.0, 120.0, 120.0])
_TMAX, _DAMPING, _DT, _RATE = 40.0, 10.0, 0.001, 200.0 * 0.001  # N m, N m s/rad, s, rad/s per tick


def _controller_like(n: int, seed: int):
    """``n`` problems (target, d_prev, lb, ub, rows (2, 2), beyond_range) built the way ``Controller.step``
    builds them: the box is the velocity limit, the range of motion over the next tick, the torque limit
    through the damping gain and the rate limit around the previous correction; one unit nullspace row per
    leg (sometimes none, sometimes exactly or nearly along a joint axis). About one in ten draws inputs beyond
    the valid range (a joint out of range, the patient faster than the limit, a target 10^3 times too large),
    and a rate box around a d_prev from another phase (one in five) often misses the new line: infeasible."""
    rng = np.random.default_rng(seed)
    for _ in range(n):
        beyond = rng.random() < 0.1
        th = rng.uniform(0.0, np.pi, 2)
        kind = rng.integers(0, 10, 2)
        th = np.where(kind == 0, rng.choice([0.0, np.pi / 2], 2), th)  # along a joint axis
        th = np.where(kind == 1, th.round(1) + rng.normal(0, 1e-7, 2), th)  # nearly one of a few angles
        rows = np.stack([np.cos(th), np.sin(th)], axis=1)
        rows[kind == 2] = 0.0  # a phase without task constraint
        if rng.random() < 0.2:  # joints near their limits: the range box is narrow
            q = np.where(rng.random(4) < 0.5, _QMIN + rng.uniform(0, 0.01, 4), _QMAX - rng.uniform(0, 0.01, 4))
        else:
            q = rng.uniform(_QMIN, _QMAX)
        u = rng.normal(0.0, 2.0, 4)
        target = rng.normal(0.0, 0.5, 4)
        if beyond:
            which = rng.integers(0, 3)
            if which == 0:
                q = q + rng.choice([-1, 1], 4) * rng.uniform(0, 0.02, 4)
            elif which == 1:
                u = u * 10.0
            else:
                target = target * 1e3
        # the previous tick's correction: on this phase's nullspace line, or (a phase change) anywhere
        n_line = np.stack([-rows[:, 1], rows[:, 0]], axis=1).ravel()
        d_prev = n_line * np.repeat(rng.normal(0.0, 0.3, 2), 2) if rng.random() < 0.8 else rng.normal(0.0, 0.3, 4)
        ff = np.clip(rng.normal(0.0, 15.0, 4), -_TMAX, _TMAX)
        vlo = np.maximum(-_VMAX, (_QMIN - q) / _DT)
        vhi = np.minimum(_VMAX, (_QMAX - q) / _DT)
        hard_lb = np.maximum(vlo - u, (-_TMAX - ff) / _DAMPING)
        hard_ub = np.minimum(vhi - u, (_TMAX - ff) / _DAMPING)
        lb, ub = np.maximum(hard_lb, d_prev - _RATE), np.minimum(hard_ub, d_prev + _RATE)
        yield target, d_prev, lb, ub, rows, beyond, hard_lb, hard_ub


class _Osqp:
    """The real OSQP (public API) on the same QP, with tight tolerances and polishing, set up once per sparsity
    and updated per problem; ``solve`` -> (d or None, OSQP's status text)."""

    def __init__(self, weights, lam: float, mu: float, eps: float = 1e-10, max_iter: int = 20000) -> None:
        import osqp
        import scipy.sparse as sp

        self.w, self.mu = np.asarray(weights, float), mu
        self.P = sp.diags(2.0 * (self.w + lam + mu)).tocsc()
        self.opts = dict(
            verbose=False, eps_abs=eps, eps_rel=eps, polishing=True, polish_refine_iter=10, max_iter=max_iter
        )
        self.osqp, self.sp = osqp, sp

    def solve(self, target, d_prev, lb, ub, rows):
        q = -2.0 * (self.w * target + self.mu * d_prev)
        A = self.sp.csc_matrix(np.vstack([np.r_[rows[0], 0.0, 0.0], np.r_[0.0, 0.0, rows[1]], np.eye(4)]))
        solver = self.osqp.OSQP()
        try:
            solver.setup(self.P, q, A, np.r_[0.0, 0.0, lb], np.r_[0.0, 0.0, ub], **self.opts)
        except self.osqp.OSQPException as exc:  # OSQP's data validation: a lower bound above an upper one
            return None, f"rejected: {exc}"
        res = solver.solve(raise_error=False)
        return (res.x if res.info.status == "solved" else None), res.info.status


_AGREE = 1e-9  # rad/s: the closed form against each solver's answer
_OSQP_INFEASIBLE = ("primal infeasible", "rejected")


def _agreement(n: int, seed: int) -> dict:
    """The closed form, the real OSQP and CasADi's qpOASES on ``n`` controller-like problems (default weights):
    the worst differences and how each solver classed every problem."""
    cfg = AssistConfig()
    exact = CorrectionQP(cfg.weights, cfg.lam, cfg.mu, solver="exact")
    casadi = casadi_reference(cfg.weights, cfg.lam, cfg.mu)
    real_osqp = _Osqp(cfg.weights, cfg.lam, cfg.mu)
    out = {"feasible": 0, "infeasible": 0, "beyond_range": 0, "worst_casadi": 0.0, "worst_osqp": 0.0, "worst_eq": 0.0}
    out.update(flag_mismatch=[], refused_feasible=[], osqp_unconverged=[], casadi_off=[], osqp_off=[], box_violations=0)
    for i, (target, d_prev, lb, ub, rows, beyond, _, _) in enumerate(_controller_like(n, seed)):
        out["beyond_range"] += beyond
        d = [0.0] * 4
        solved = exact.solve(target, d_prev, lb, ub, rows.ravel(), d) == QP_SOLVED
        ref = casadi(target, d_prev, lb, ub, rows)
        x_osqp, status = real_osqp.solve(target, d_prev, lb, ub, rows)
        # OSQP's verdict: solved, infeasible, or none (it stopped at max_iter, or "solved inaccurate")
        verdict = "solved" if x_osqp is not None else "infeasible" if status.startswith(_OSQP_INFEASIBLE) else None
        if verdict is None:
            out["osqp_unconverged"].append((i, status, solved, bool(beyond)))
        x = np.asarray(d)
        if solved and (ref is None or verdict == "infeasible"):
            # a solver calls infeasible what the closed form solved: its point is the certificate against that
            # verdict when it meets every constraint (the rows to rounding, the box exactly)
            certified = abs(rows[0] @ x[:2]) <= 1e-15 and abs(rows[1] @ x[2:]) <= 1e-15
            certified = certified and bool(np.all(x >= lb) and np.all(x <= ub))
            (out["refused_feasible"] if certified else out["flag_mismatch"]).append((i, status, ref is None))
            continue
        if not solved and (ref is not None or verdict == "solved"):
            out["flag_mismatch"].append((i, solved, status, ref))
            continue
        if not solved:
            out["infeasible"] += 1
            continue
        out["feasible"] += 1
        out["worst_eq"] = max(out["worst_eq"], abs(rows[0] @ x[:2]), abs(rows[1] @ x[2:]))
        out["box_violations"] += int(np.any(x < lb) or np.any(x > ub))
        err = float(np.max(np.abs(x - ref)))
        out["worst_casadi"] = max(out["worst_casadi"], err)
        if err > _AGREE:
            out["casadi_off"].append((i, err))
        if x_osqp is None:
            continue
        err = float(np.max(np.abs(x - x_osqp)))
        out["worst_osqp"] = max(out["worst_osqp"], err)
        if err > _AGREE:
            out["osqp_off"].append((i, err))
    return out


def _check_agreement(r: dict, n: int) -> None:
    assert r["flag_mismatch"] == []  # infeasible for one solver = infeasible for all three
    # ... but for degenerate problems a solver calls infeasible and the closed form solves with a point that
    # meets every constraint exactly (10^5 draws: one, a row 7.7e-9 off a joint axis meeting a bound through
    # 0: qpOASES says infeasible, OSQP stops at max_iter, and solvers with a 1e-9 feasibility tolerance (CasADi's
    # qrqp, daqp) step 1.4e-9 over the bound to a point 0.18 rad/s away)
    assert len(r["refused_feasible"]) <= 1e-4 * n, r["refused_feasible"]
    assert r["feasible"] + r["infeasible"] + len(r["refused_feasible"]) == n
    # both kinds, and inputs beyond the valid range, in fair numbers
    assert r["feasible"] > 0.6 * n and r["infeasible"] > 0.1 * n and r["beyond_range"] > 0.05 * n
    assert r["casadi_off"] == [] and r["osqp_off"] == [], (r["worst_casadi"], r["worst_osqp"])
    assert r["worst_eq"] <= 1e-15 and r["box_violations"] == 0
    # OSQP's ADMM does not reach eps 1e-10 on degenerate vertices (the nullspace line through a box corner)
    # within 20000 iterations, nor decide every infeasible problem: no OSQP verdict to compare there (qpOASES
    # confirms the closed form on them). At most 1 in 1000 problems; the comparison covers the rest.
    assert len(r["osqp_unconverged"]) <= 1e-3 * n, r["osqp_unconverged"]


def test_exact_equals_osqp_and_casadi_on_controller_like_problems():
    n = 2000
    _check_agreement(_agreement(n, seed=12), n)


@pytest.mark.slow
def test_exact_equals_osqp_and_casadi_on_1e5_controller_like_problems():
    n = 100_000
    r = _agreement(n, seed=2026)
    print(
        {k: (len(v) if isinstance(v, list) else v) for k, v in r.items()}, r["osqp_unconverged"], r["refused_feasible"]
    )
    _check_agreement(r, n)


# ---------------------------------------------------------------------------------------------------------------
# The rate bound widened at a phase change: against a linear program solved by scipy (HiGHS)


def _least_rate_lp(d_prev, hard_lb, hard_ub, row):
    """min r s.t. |d - d_prev| <= r (both joints), row . d = 0, hard_lb <= d <= hard_ub: HiGHS; None if infeasible."""
    from scipy.optimize import linprog

    a_ub = np.array([[1.0, 0.0, -1.0], [-1.0, 0.0, -1.0], [0.0, 1.0, -1.0], [0.0, -1.0, -1.0]])
    b_ub = np.array([d_prev[0], -d_prev[0], d_prev[1], -d_prev[1]])
    a_eq = np.array([[row[0], row[1], 0.0]]) if np.any(row != 0.0) else None
    bounds = [(hard_lb[0], hard_ub[0]), (hard_lb[1], hard_ub[1]), (0.0, None)]
    if hard_lb[0] > hard_ub[0] or hard_lb[1] > hard_ub[1]:
        return None
    res = linprog([0.0, 0.0, 1.0], a_ub, b_ub, a_eq, [0.0] if a_eq is not None else None, bounds, method="highs")
    return res.x[2] if res.status == 0 else None


def test_rate_to_reach_by_hand():
    # n = (1, 0): the line is the first joint's axis; d_prev (0, 0.5) is 0.5 from it, wherever along it
    assert rate_to_reach(1.0, 0.0, 0.0, 0.5, -1.0, 1.0) == pytest.approx(0.5)
    # n = (1, 1) / sqrt 2, d_prev (1, -1): the nearest point in the max norm is s = 0, at distance 1
    h = 2**-0.5
    assert rate_to_reach(h, h, 1.0, -1.0, -10.0, 10.0) == pytest.approx(1.0)
    # the same with the segment cut to s in [1, 2]: s = 1 gives max(|h - 1|, |h + 1|) = 1 + h
    assert rate_to_reach(h, h, 1.0, -1.0, 1.0, 2.0) == pytest.approx(1.0 + h)
    # an empty segment: no rate reaches it
    assert rate_to_reach(h, h, 0.0, 0.0, 1.0, 0.5) == float("inf")


def test_solve_tick_widens_only_the_rate_and_by_the_least_amount():
    """On controller-like problems (inputs beyond the valid range included): where the rate box meets the line,
    ``solve_tick`` is ``solve``; where the hard box misses it, it is infeasible; otherwise the rate bound of the
    leg that misses is widened to the least value an LP (HiGHS) finds, the hard limits and the equality hold, and
    the jump is no larger than the zero correction's wherever 0 is within the hard box."""
    cfg = AssistConfig()
    tick = CorrectionQP(cfg.weights, cfg.lam, cfg.mu, solver="exact")
    plain = CorrectionQP(cfg.weights, cfg.lam, cfg.mu, solver="exact")
    osqp_tick = CorrectionQP(cfg.weights, cfg.lam, cfg.mu, solver="osqp")
    counts = {"solved": 0, "relaxed": 0, "infeasible": 0}
    relaxed_legs = 0
    for target, d_prev, lb, ub, rows, _, hard_lb, hard_ub in _controller_like(3000, seed=21):
        d, d_plain, d_osqp = [0.0] * 4, [0.0] * 4, [0.0] * 4
        status = tick.solve_tick(target, d_prev, hard_lb, hard_ub, _RATE, rows.ravel(), d)
        plain_status = plain.solve(target, d_prev, lb, ub, rows.ravel(), d_plain)
        assert osqp_tick.solve_tick(target, d_prev, hard_lb, hard_ub, _RATE, rows.ravel(), d_osqp) == status
        np.testing.assert_allclose(d_osqp, d, atol=1e-6)
        if plain_status == QP_SOLVED:
            assert status == QP_SOLVED and d == d_plain
            counts["solved"] += 1
            continue
        need = [
            _least_rate_lp(d_prev[2 * g : 2 * g + 2], hard_lb[2 * g : 2 * g + 2], hard_ub[2 * g : 2 * g + 2], rows[g])
            for g in (0, 1)
        ]
        if None in need:
            assert status == QP_INFEASIBLE and d == [0.0] * 4
            counts["infeasible"] += 1
            continue
        assert status == QP_RATE_RELAXED
        counts["relaxed"] += 1
        x = np.asarray(d)
        assert abs(rows[0] @ x[:2]) <= 1e-9 and abs(rows[1] @ x[2:]) <= 1e-9
        assert np.all(x >= hard_lb) and np.all(x <= hard_ub)
        for g in (0, 1):
            jump = np.max(np.abs(x[2 * g : 2 * g + 2] - d_prev[2 * g : 2 * g + 2]))
            assert jump <= max(_RATE, need[g]) + 1e-7
            if need[g] > _RATE:
                relaxed_legs += 1
            zero_allowed = np.all(hard_lb[2 * g : 2 * g + 2] <= 0.0) and np.all(hard_ub[2 * g : 2 * g + 2] >= 0.0)
            if need[g] > _RATE and zero_allowed:  # a widened leg: its jump is the least, so at most zero's
                assert jump <= np.max(np.abs(d_prev[2 * g : 2 * g + 2])) + 1e-9
    assert counts["solved"] > 1500 and counts["relaxed"] > 100 and counts["infeasible"] > 20, counts
    assert tick.n_rate_relaxed == counts["relaxed"] and tick.n_failed == counts["infeasible"]
    assert tick.max_rate_jump > _RATE and relaxed_legs >= counts["relaxed"]
