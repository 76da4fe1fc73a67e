"""The correction QP of one tick, over both legs at once (m = 4, block-diagonal).

    minimise   |d - t|^2_W + lam |d|^2 + mu |d - d_prev|^2
    subject to a_leg . d_leg = 0   (one row per leg: the phase's task constraint A_k; a zero row = none)
               lb <= d <= ub       (velocity, range of motion over the next tick, torque, rate: one box)

with d = delta_u (rad/s), t the target correction (K e), W = diag(weights). W diagonal makes P diagonal and
constant, so per tick only q, the bounds and (on a phase change) the two constraint rows change.

The controller calls ``solve_tick`` with the hard box (velocity, range, torque) and the rate bound apart. When
the rate box misses a leg's new nullspace line (A_k turned at a phase change by more than the rate limit can
follow), that leg's rate bound is widened to the least value that reaches the line within the hard box: the
correction jumps by the least the phase change forces (never more than the zero correction it would otherwise
get, whose jump is |d_prev|), and the hard limits still hold exactly. Such a tick is ``QP_RATE_RELAXED``.

Three solvers of the same problem:
- ``CorrectionQP(solver="osqp")``: OSQP set up once with fixed sparsity; per tick ``update`` of q / l / u and,
  when a row changed, ``Ax``; warm start and polishing. Every solved tick is checked: |a . d| <= ``eq_tol``
  (1e-9) and d inside the box; a solution that misses either (polishing failed) is repaired EXACTLY on the
  feasible set: for a constrained leg that set is the segment {n s : s in [s_lo, s_hi]} (n = a rotated by
  90 degrees, [s_lo, s_hi] the box cut by the line), so d <- n clip(n . d, s_lo, s_hi) satisfies both the
  equality (to rounding, ~1e-17) and every bound by construction; an unconstrained leg is clipped to the box.
  The repair moves d by no more than OSQP's residual. Repairs are counted.
- ``CorrectionQP(solver="exact")`` (the default): the same problem in closed form (per leg a 1-D convex
  quadratic on that segment, or a separable box QP without a row): for p = 1 per leg, m = 2 per leg only.
  Equal to OSQP (eps 1e-10, polished) and to CasADi's qpOASES within 1e-9 on 10^5 controller-like problems,
  the infeasible ones flagged infeasible by all three (``tests/control/test_qp.py``; where OSQP stops at
  max_iter, or on one degenerate problem qpOASES calls infeasible, the closed form's point meets every
  constraint exactly).
- ``casadi_reference``: the problem written symbolically and solved by CasADi's qpOASES plugin: the
  reference both are tested against.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from exoctrl.control.types import QP_FAILED, QP_INFEASIBLE, QP_RATE_RELAXED, QP_SOLVED
from exoctrl.errors import InputError

EQ_TOL = 1e-9
_ZERO_ROW = 1e-12


def _leg_segment(n0: float, n1: float, lb0: float, ub0: float, lb1: float, ub1: float) -> tuple[float, float]:
    """Interval of s with lb <= n s <= ub (both components); empty when lo > hi."""
    lo, hi = -math.inf, math.inf
    for n, lb, ub in ((n0, lb0, ub0), (n1, lb1, ub1)):
        if lb > ub:
            return math.inf, -math.inf
        if abs(n) > _ZERO_ROW:
            a, b = lb / n, ub / n
            if a > b:
                a, b = b, a
            lo, hi = max(lo, a), min(hi, b)
        elif lb > 0.0 or ub < 0.0:  # this joint cannot move along the line but its box excludes 0
            return math.inf, -math.inf
    return lo, hi


def _clip(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


def rate_to_reach(n0: float, n1: float, p0: float, p1: float, lo: float, hi: float) -> float:
    """Return the least r with max(|n0 s - p0|, |n1 s - p1|) <= r for some s in [lo, hi] (inf when lo > hi).

    The rate bound at which a leg's box around d_prev = (p0, p1) first meets the nullspace line n s inside the
    hard segment [lo, hi]. The function of s is convex and piecewise linear: its minimum over the interval lies
    at an end or at a kink (a term's zero, or where the two terms are equal).
    """
    if lo > hi:
        return math.inf
    candidates = [lo, hi]
    for num, den in ((p0, n0), (p1, n1), (p0 - p1, n0 - n1), (p0 + p1, n0 + n1)):
        if abs(den) > _ZERO_ROW:
            candidates.append(num / den)
    best = math.inf
    for s in candidates:
        if math.isfinite(s):
            s = _clip(s, lo, hi)
            r = max(abs(n0 * s - p0), abs(n1 * s - p1))
            best = r if r < best else best
    if best == math.inf:  # an unbounded segment with no finite candidate: the row is (0, 0), any s does
        best = max(abs(p0), abs(p1))
    return best


class CorrectionQP:
    """One tick's correction QP (see the module docstring).

    ``weights`` W (4,), ``lam`` lambda, ``mu`` (all dimensionless, applied to rad/s terms); OSQP tolerances
    ``eps`` (abs and rel), ``max_iter``, ``polish``.

    ``solve(target, d_prev, lb, ub, rows, out) -> status`` writes d into ``out`` (zeros unless solved);
    ``rows`` holds per leg the constraint row (unit length or zero), flattened. ``solve_tick`` takes the hard
    box and the rate bound apart and widens the rate bound where it alone makes a leg infeasible (module
    docstring; ``rate_relaxation=False``: never, such a tick is infeasible).

    Statistics: ``n_solved`` (rate-relaxed ticks included), ``n_failed``, ``n_rate_relaxed``, ``max_rate_jump``
    (the largest |d - d_prev| of a rate-relaxed tick, rad/s), ``n_repaired``, ``n_fallback`` (OSQP hit
    ``max_iter`` and, with ``fallback_exact``, the closed form answered instead), ``max_eq_residual`` (after
    repair).
    """

    def __init__(
        self,
        weights: Sequence[float] = (1.0, 1.0, 1.0, 1.0),
        lam: float = 0.01,
        mu: float = 0.1,
        solver: str = "exact",
        eps: float = 1e-6,
        max_iter: int = 4000,
        eq_tol: float = EQ_TOL,
        fallback_exact: bool = True,
        polish: bool = True,
        rate_relaxation: bool = True,
    ) -> None:
        w = np.asarray(weights, dtype=float)
        if w.shape != (4,) or not np.all(w > 0) or lam < 0 or mu < 0:
            raise InputError(f"need 4 positive weights and lam, mu >= 0, got {weights}, {lam}, {mu}")
        if solver not in ("osqp", "exact"):
            raise InputError(f"solver must be 'osqp' or 'exact', got {solver!r}")
        self.weights, self.lam, self.mu, self.solver, self.eq_tol = w, float(lam), float(mu), solver, eq_tol
        self._p = 2.0 * (w + lam + mu)  # diagonal of P
        self._pl = [float(v) for v in self._p]
        self._w = [float(v) for v in w]
        self._q = np.zeros(4)
        self._l = np.zeros(6)
        self._u = np.zeros(6)
        self._rows = [math.nan] * 4  # rows currently in the OSQP matrix (nan: none yet)
        self._ax = np.ones(8)
        self._lb = [0.0] * 4  # solve_tick's box (hard box cut by the rate bound)
        self._ub = [0.0] * 4
        self.fallback_exact = bool(fallback_exact)
        self.rate_relaxation = bool(rate_relaxation)
        self.reset_stats()
        if solver == "osqp":
            self._setup_osqp(eps, max_iter, polish)

    def reset_stats(self) -> None:
        """Zero the solve counters and the largest equality residual."""
        self.n_solved = self.n_failed = self.n_repaired = self.n_fallback = self.n_rate_relaxed = 0
        self.max_eq_residual = self.max_rate_jump = 0.0

    def _setup_osqp(self, eps: float, max_iter: int, polish: bool) -> None:
        import osqp
        import scipy.sparse as sp

        P = sp.diags(self._p).tocsc()
        # fixed sparsity: rows 0/1 the legs' constraint rows (values change), rows 2..5 the identity (box).
        # CSC by column: column j holds (its leg's row, the box row j); values start nonzero so no entry is
        # pruned, the real rows come with the first update.
        A = sp.csc_matrix((np.ones(8), np.array([0, 2, 0, 3, 1, 4, 1, 5]), np.array([0, 2, 4, 6, 8])), shape=(6, 4))
        self._osqp = osqp.OSQP()
        self._osqp.setup(
            P,
            self._q,
            A,
            np.full(6, -1.0),
            np.full(6, 1.0),
            verbose=False,
            polishing=polish,
            warm_starting=True,
            eps_abs=eps,
            eps_rel=eps,
            max_iter=max_iter,
            polish_refine_iter=3,
        )
        from osqp import SolverStatus

        self._ok = {int(SolverStatus.OSQP_SOLVED), int(SolverStatus.OSQP_SOLVED_INACCURATE)}
        self._infeasible = {
            int(SolverStatus.OSQP_PRIMAL_INFEASIBLE),
            int(SolverStatus.OSQP_PRIMAL_INFEASIBLE_INACCURATE),
        }
        # The extension object's calls skip the wrapper's per-call bookkeeping (about half the time of a
        # solve for this tiny problem); the public API is the fallback should a future osqp rename them.
        raw = getattr(self._osqp, "_solver", None)
        self._raw = raw if all(hasattr(raw, a) for a in ("update_data_vec", "solve", "solution", "info")) else None

    def _set_rows(self, rows: Sequence[float]) -> None:
        r = self._rows
        a0, a1, b0, b1 = rows[0], rows[1], rows[2], rows[3]
        if a0 == r[0] and a1 == r[1] and b0 == r[2] and b1 == r[3]:
            return
        r[0], r[1], r[2], r[3] = a0, a1, b0, b1
        ax = self._ax
        ax[0], ax[2], ax[4], ax[6] = a0, a1, b0, b1
        self._osqp.update(Ax=ax)

    def solve(
        self,
        target: Sequence[float],
        d_prev: Sequence[float],
        lb: Sequence[float],
        ub: Sequence[float],
        rows: Sequence[float],
        out: list[float],
    ) -> int:
        """Solve one tick; return QP_SOLVED, QP_INFEASIBLE or QP_FAILED.

        Arguments are sequences of 4 floats, rad/s (lists in the hot path; arrays work too); ``rows`` = (left
        a0, left a1, right a0, right a1). ``out`` (list of 4) receives d (zeros unless solved).
        """
        if self.solver == "exact":
            status = self._solve_exact(target, d_prev, lb, ub, rows, out)
        else:
            status = self._solve_osqp(target, d_prev, lb, ub, rows, out)
        return self._count(status, out)

    def _count(self, status: int, out: list[float]) -> int:
        if status == QP_SOLVED or status == QP_RATE_RELAXED:
            self.n_solved += 1
        else:
            self.n_failed += 1
            out[0] = out[1] = out[2] = out[3] = 0.0
        return status

    def solve_tick(
        self,
        target: Sequence[float],
        d_prev: Sequence[float],
        hard_lb: Sequence[float],
        hard_ub: Sequence[float],
        rate: float,
        rows: Sequence[float],
        out: list[float],
    ) -> int:
        """Solve one tick with the box ``hard_lb/ub`` cut by ``d_prev +- rate``; widen the rate where needed.

        Returns QP_SOLVED, QP_RATE_RELAXED (the rate box missed a leg's nullspace line within the hard box: that
        leg's rate bound was widened to the least value reaching it, ``rate_to_reach``; the re-solve is in closed
        form, as the widened segment is a point up to rounding), QP_INFEASIBLE (the hard box itself misses a
        line, or any box misses it with ``rate_relaxation=False``: zero correction) or QP_FAILED.
        """
        lb, ub = self._lb, self._ub
        for j in range(4):
            x, y = hard_lb[j], d_prev[j] - rate
            lb[j] = y if y > x else x
            x, y = hard_ub[j], d_prev[j] + rate
            ub[j] = y if y < x else x
        if self.solver == "exact":
            status = self._solve_exact(target, d_prev, lb, ub, rows, out)
        else:
            status = self._solve_osqp(target, d_prev, lb, ub, rows, out)
        if status == QP_INFEASIBLE and self.rate_relaxation:
            status = self._relax_rate(target, d_prev, hard_lb, hard_ub, rate, rows, out)
        return self._count(status, out)

    def _relax_rate(self, target, d_prev, hard_lb, hard_ub, rate, rows, out) -> int:
        lb, ub = self._lb, self._ub
        for leg in (0, 1):
            i, j = 2 * leg, 2 * leg + 1
            a0, a1 = rows[i], rows[j]
            h_lb0, h_ub0, h_lb1, h_ub1 = hard_lb[i], hard_ub[i], hard_lb[j], hard_ub[j]
            if abs(a0) + abs(a1) > _ZERO_ROW:
                lo, hi = _leg_segment(-a1, a0, h_lb0, h_ub0, h_lb1, h_ub1)
                need = rate_to_reach(-a1, a0, d_prev[i], d_prev[j], lo, hi)
            elif h_lb0 > h_ub0 or h_lb1 > h_ub1:
                need = math.inf
            else:  # no row: each joint's distance from d_prev to its hard interval
                need = max(h_lb0 - d_prev[i], d_prev[i] - h_ub0, h_lb1 - d_prev[j], d_prev[j] - h_ub1, 0.0)
            if need == math.inf:
                return QP_INFEASIBLE
            r = need * (1.0 + 1e-9) + 1e-12  # the line touches the widened box: a margin for rounding
            if r > rate:
                for m in (i, j):
                    x, y = hard_lb[m], d_prev[m] - r
                    lb[m] = y if y > x else x
                    x, y = hard_ub[m], d_prev[m] + r
                    ub[m] = y if y < x else x
        status = self._solve_exact(target, d_prev, lb, ub, rows, out)
        if status != QP_SOLVED:
            return status
        jump = max(abs(out[m] - d_prev[m]) for m in range(4))
        self.n_rate_relaxed += 1
        if jump > self.max_rate_jump:
            self.max_rate_jump = jump
        return QP_RATE_RELAXED

    def _solve_osqp(self, target, d_prev, lb, ub, rows, out) -> int:
        if lb[0] > ub[0] or lb[1] > ub[1] or lb[2] > ub[2] or lb[3] > ub[3]:
            return QP_INFEASIBLE  # OSQP rejects such bounds in update and would keep the last ones
        w, mu = self._w, self.mu
        self._q[:] = [-2.0 * (w[i] * target[i] + mu * d_prev[i]) for i in range(4)]
        self._l[2:] = lb
        self._u[2:] = ub
        self._set_rows(rows)
        raw = self._raw
        if raw is not None:
            if raw.update_data_vec(q=self._q, l=self._l, u=self._u):
                return QP_FAILED  # data rejected: never solve the previous tick's problem
            raw.solve()
            status = raw.info.status_val
            x = raw.solution.x
        else:
            self._osqp.update(q=self._q, l=self._l, u=self._u)
            res = self._osqp.solve(raise_error=False)
            status, x = res.info.status_val, res.x
        status = int(status)
        if status not in self._ok:
            if status in self._infeasible:
                return QP_INFEASIBLE
            if not self.fallback_exact:
                return QP_FAILED
            # ADMM stalls on near-degenerate instances (a constraint row almost along a joint axis, about
            # 1 in 1000 random ones): the closed form solves the same problem exactly
            self.n_fallback += 1
            return self._solve_exact(target, d_prev, lb, ub, rows, out)
        out[:] = x.tolist()
        return self._check_and_repair(lb, ub, rows, out)

    def _check_and_repair(self, lb, ub, rows, out) -> int:
        """Exact feasibility of an OSQP solution; repair on the feasible segment when it misses."""
        repaired = False
        worst = 0.0
        for leg in (0, 1):
            i, j = 2 * leg, 2 * leg + 1
            a0, a1 = float(rows[i]), float(rows[j])
            lb0, ub0, lb1, ub1 = float(lb[i]), float(ub[i]), float(lb[j]), float(ub[j])
            # polishing lands on active bounds to rounding; a first clip moves d by that much at most
            d0, d1 = _clip(out[i], lb0, ub0), _clip(out[j], lb1, ub1)
            constrained = abs(a0) + abs(a1) > _ZERO_ROW
            res = abs(a0 * d0 + a1 * d1) if constrained else 0.0
            if res > self.eq_tol:
                repaired = True
                n0, n1 = -a1, a0
                lo, hi = _leg_segment(n0, n1, lb0, ub0, lb1, ub1)
                if lo > hi:
                    return QP_INFEASIBLE
                s = _clip((n0 * d0 + n1 * d1) / (n0 * n0 + n1 * n1), lo, hi)
                # rounding of n * s may leave 1 ulp outside a bound: clip, the equality moves by ~1e-17 only
                d0, d1 = _clip(n0 * s, lb0, ub0), _clip(n1 * s, lb1, ub1)
                res = abs(a0 * d0 + a1 * d1)
                if res > self.eq_tol:
                    return QP_FAILED
            worst = max(worst, res)
            out[i], out[j] = d0, d1
        self.n_repaired += repaired
        if worst > self.max_eq_residual:
            self.max_eq_residual = worst
        return QP_SOLVED

    def _solve_exact(self, target, d_prev, lb, ub, rows, out) -> int:
        p, w, mu = self._pl, self._w, self.mu
        for leg in (0, 1):
            i, j = 2 * leg, 2 * leg + 1
            # gradient at 0 of the objective: g = -2 (W t + mu d_prev)
            gi = -2.0 * (w[i] * target[i] + mu * d_prev[i])
            gj = -2.0 * (w[j] * target[j] + mu * d_prev[j])
            lb0, ub0, lb1, ub1 = lb[i], ub[i], lb[j], ub[j]
            a0, a1 = rows[i], rows[j]
            if abs(a0) + abs(a1) > _ZERO_ROW:
                n0, n1 = -a1, a0
                lo, hi = _leg_segment(n0, n1, lb0, ub0, lb1, ub1)
                if lo > hi:
                    return QP_INFEASIBLE
                s = _clip(-(n0 * gi + n1 * gj) / (p[i] * n0 * n0 + p[j] * n1 * n1), lo, hi)
                out[i], out[j] = _clip(n0 * s, lb0, ub0), _clip(n1 * s, lb1, ub1)
            else:
                if lb0 > ub0 or lb1 > ub1:
                    return QP_INFEASIBLE
                out[i], out[j] = _clip(-gi / p[i], lb0, ub0), _clip(-gj / p[j], lb1, ub1)
        return QP_SOLVED


def casadi_reference(
    weights: Sequence[float] = (1.0, 1.0, 1.0, 1.0), lam: float = 0.01, mu: float = 0.1, plugin: str = "qpoases"
) -> Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray | None]:
    """Write the same QP in CasADi, solved with its ``plugin``: the reference the solvers are tested against.

    qpOASES is an active-set solver, exact at convergence, started cold for every problem. Returns ``solve(target,
    d_prev, lb, ub, rows) -> d`` (rows (2, 2) or flattened), or None when the solver reports no success (infeasible) or
    CasADi refuses the problem as ill-posed (a lower bound above an upper one).
    """
    import casadi as ca

    d = ca.SX.sym("d", 4)
    par = ca.SX.sym("p", 12)  # target (4), d_prev (4), rows (2 x 2)
    t, dp, rows = par[0:4], par[4:8], par[8:12]
    W = ca.diag(ca.DM(list(weights)))
    f = ca.mtimes([(d - t).T, W, (d - t)]) + lam * ca.dot(d, d) + mu * ca.dot(d - dp, d - dp)
    g = ca.vertcat(rows[0] * d[0] + rows[1] * d[1], rows[2] * d[2] + rows[3] * d[3])
    opts = {"error_on_fail": False}
    if plugin == "qpoases":
        # enableEqualities: the two rows are equalities (always active); without it qpOASES' initialisation
        # fails on a row with a ~1e-17 entry (a row along a joint axis), which it then calls unsolvable
        opts.update(printLevel="none", enableEqualities=True)
    elif plugin == "osqp":
        opts["osqp"] = {"verbose": False, "eps_abs": 1e-10, "eps_rel": 1e-10, "polish": True}
    problem = {"x": d, "p": par, "f": f, "g": g}
    solver = ca.qpsol("correction_qp", plugin, problem, opts)

    def solve(target, d_prev, lb, ub, rows_):
        nonlocal solver
        p = np.concatenate([np.asarray(target, float), np.asarray(d_prev, float), np.asarray(rows_, float).ravel()])
        lb, ub = np.asarray(lb, float), np.asarray(ub, float)
        if plugin == "qpoases":
            # a new solver per problem: qpOASES hot-starts from the previous one, which after a failed solve
            # fails every later call ("Unable to perform homotopy") and can also end on a wrong vertex
            # (1 in ~10^4 controller-like problems 0.17 rad/s off); a cold start costs ~0.5 ms
            solver = ca.qpsol("correction_qp", plugin, problem, opts)
        try:
            res = solver(x0=np.zeros(4), p=p, lbx=lb, ubx=ub, lbg=0.0, ubg=0.0)
        except RuntimeError as exc:  # CasADi's own check: "Ill-posed problem detected" (a lower bound above an upper)
            if "Ill-posed" in str(exc):
                return None
            raise
        if not solver.stats()["success"]:
            return None
        return np.asarray(res["x"]).ravel()

    return solve
