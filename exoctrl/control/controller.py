"""The tick: ``Controller.step(sensors) -> Commands``.

Per tick: sensor checks -> phase estimate (left leg; right = left + half a cycle) -> the correction's
target and constraint rows -> the box of admissible corrections -> the QP -> the final guard -> drive
commands. The hot path allocates nothing of its own (preallocated arrays, one reused ``Commands``).

Box of delta_u per joint (intersection, all in rad/s):
  velocity     -v_max - u          <= d <=  v_max - u
  range        (q_min - q)/dt - u  <= d <= (q_max - q)/dt - u      (q + (u + d) dt stays in range)
  torque       (-tau_b - ff)/D     <= d <= (tau_b - ff)/D          (|D d + ff| <= tau_b, |ff| clipped)
  rate         d_prev - r dt       <= d <= d_prev + r dt
with tau_b = tau_max - D velocity_tolerance (``AssistConfig``): room for the drive's own velocity measurement.

Guarantees (whatever the input), checked by the hypothesis property test:
- the velocity set-point is within +-v_max and keeps q + v dt inside the range (the guard clips it into the
  velocity and range box, which contains 0 whenever q is in range; q out of range is a fault with set-point 0);
- the drive torque D (v - u) + ff stays within +-tau_b (the guard lowers that joint's damping gain for the
  tick if needed; feed-forward is clipped to +-tau_b first);
- in every tick whose QP solved, |a . d| <= 1e-9 per leg and the rate limit holds. Where only the rate bound
  makes it infeasible (a phase change that turns the nullspace further than the rate limit can follow), that
  leg's rate bound is widened to the least value that reaches the new nullspace inside the hard box
  (``CorrectionQP.solve_tick``, FAULT_RATE_RELAXED, counted with the largest such jump): a smaller jump than
  the zero correction it would otherwise get (``rate_relaxation = False``). A QP whose hard box misses the
  nullspace line (e.g. the patient's own velocity already beyond a limit) gives zero correction that tick,
  flagged and counted; the guard still applies, so a set-point the patient's motion pushes beyond a limit is
  clipped (FAULT_LIMIT_GUARD) even though that may exceed the rate limit: limits first.
Faults: non-finite sensors, a joint out of range, stale sensors -> safe state (Mode.DAMPING: set-point 0,
safe_damping, no feed-forward; the CAN layer's own safe command); phase lost (for a correction that needs the phase)
-> zero correction. Each is flagged
in ``Commands.faults`` and counted; the next good tick recovers by itself.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from exoctrl.control.config import AssistConfig
from exoctrl.control.constraints import ConstraintModel
from exoctrl.control.corrections import Correction, NullspaceCorrection, Policy
from exoctrl.control.phase import EventPhaseEstimator, PhaseEstimator, phase_index
from exoctrl.control.qp import CorrectionQP
from exoctrl.control.types import (
    FAULT_LIMIT_GUARD,
    FAULT_NAMES,
    FAULT_NONFINITE,
    FAULT_PHASE_LOST,
    FAULT_QP_FAILED,
    FAULT_RANGE,
    FAULT_RATE_RELAXED,
    FAULT_STALE,
    QP_RATE_RELAXED,
    QP_SKIPPED,
    QP_SOLVED,
    Commands,
    Mode,
    Sensors,
)
from exoctrl.errors import InputError
from exoctrl.joints import JointLimits, limit_arrays

FeedForward = Callable[[np.ndarray, np.ndarray, np.ndarray], None]


def gravity_feedforward(dynamics) -> FeedForward:
    """Make the exo's gravity compensation ``out = g(q)`` (N m), a feed-forward for the controller.

    From an ``exoctrl.dynamics.Dynamics`` of the device (``part="exo"``; duck-typed, so this module never
    imports Pinocchio). About 1 us per tick.
    """

    def feedforward(q: np.ndarray, qd: np.ndarray, out: np.ndarray) -> None:
        out[:] = dynamics.gravity(q)

    return feedforward


_GUARD_TOL = 1e-12  # rad/s: clips smaller than this are rounding, not a guard event
_NO_FEEDFORWARD = (0.0, 0.0, 0.0, 0.0)  # read only: the feed-forward of a controller without one


class Controller:
    """Phase estimator + correction + QP + limits + command conversion, one ``step`` per tick.

    ``correction``: a ``Correction`` (NullspaceCorrection, Transparent, TemplateTracking, PathTracking).
    ``estimator``: a ``PhaseEstimator``. ``limits``: per-joint ``JointLimits`` (default
    exoctrl.joints.DEFAULT_LIMITS). ``feedforward(q, qd, out)``: optional torque feed-forward (N m), e.g. exo
    gravity compensation from exoctrl.dynamics, injected so this module never imports Pinocchio.
    """

    def __init__(
        self,
        correction: Correction,
        estimator: PhaseEstimator,
        config: AssistConfig | None = None,
        limits: dict[str, JointLimits] | None = None,
        feedforward: FeedForward | None = None,
    ) -> None:
        self.config = cfg = AssistConfig() if config is None else config
        self.correction = correction
        self.estimator = estimator
        self.feedforward = feedforward
        lim = limit_arrays(limits)
        self.q_min, self.q_max = lim["position_min"], lim["position_max"]
        self.v_max, self.tau_max = lim["velocity_max"], lim["torque_max"]
        if np.any(cfg.safe_damping * self.v_max > self.tau_max):
            raise InputError(
                f"assist config: safe_damping = {cfg.safe_damping} N m s/rad times a joint's velocity_max "
                "exceeds its torque_max: the safe state could exceed the torque limit"
            )
        self.qp = CorrectionQP(cfg.weights, cfg.lam, cfg.mu, solver=cfg.solver, rate_relaxation=cfg.rate_relaxation)
        self.boundaries = tuple(estimator.boundaries)
        wanted = getattr(correction, "phase_boundaries", None)
        if wanted is not None and tuple(wanted) != self.boundaries:
            raise InputError(
                f"phase estimator boundaries {self.boundaries} differ from the correction's {tuple(wanted)}"
            )
        # the hot path works on Python floats: 4-element numpy operations cost more than they save
        inv_dt = 1.0 / cfg.dt
        self._inv_dt = inv_dt
        self._qmin_dt = [float(v) * inv_dt for v in self.q_min]
        self._qmax_dt = [float(v) * inv_dt for v in self.q_max]
        self._vmax = [float(v) for v in self.v_max]
        # the torque bound keeps room for the velocity error the drive applies beyond the controller's (config)
        margin = cfg.damping * cfg.velocity_tolerance
        if np.any(self.tau_max <= margin):
            raise InputError(
                f"assist config: damping x velocity_tolerance = {margin:g} N m leaves no torque below a joint's "
                "torque_max"
            )
        self._tau_bound = self.tau_max - margin  # tau_b (module docstring); feed-forward is clipped to it too
        self._tmax = [float(v) for v in self._tau_bound]
        self._rate = cfg.rate_limit * cfg.dt
        self._damping = float(cfg.damping)
        self._torque_mode = cfg.command_mode == "torque"
        self.commands = Commands()
        self._target = [0.0] * 4
        self._rows = [0.0] * 4
        self._err = [0.0] * 2
        self._d = [0.0] * 4
        self._d_prev = [0.0] * 4
        self._lb = [0.0] * 4
        self._ub = [0.0] * 4
        self._vlo = [0.0] * 4
        self._vhi = [0.0] * 4
        self._v = [0.0] * 4
        self._damp = [0.0] * 4
        self._tau = [0.0] * 4
        self._ff = np.zeros(4)
        self.counts: dict[str, int] = {}
        self.reset()

    def reset(self) -> None:
        """Back to the state after construction (estimator, correction, counts; OSQP keeps its warm start)."""
        self.estimator.reset()
        self.correction.reset()
        self.qp.reset_stats()
        self._d_prev[:] = [0.0] * 4
        self._q_prev: list[float] = []
        self._qd_prev: list[float] = []
        self._t_prev = -math.inf
        self._n_same = 0
        self.counts = {"ticks": 0, **{name: 0 for name in FAULT_NAMES.values()}}

    def stats(self) -> dict:
        """Tick and fault counts (ticks with each fault bit), and the QP's counts."""
        qp = self.qp
        return {
            **self.counts,
            "qp_solved": qp.n_solved,
            "qp_failures": qp.n_failed,
            "qp_rate_relaxed": qp.n_rate_relaxed,
            "qp_max_rate_jump": qp.max_rate_jump,
            "qp_repaired": qp.n_repaired,
            "qp_fallback_exact": qp.n_fallback,
            "qp_max_eq_residual": qp.max_eq_residual,
        }

    def _finish(self, faults: int) -> Commands:
        c = self.commands
        c.faults = faults
        self.counts["ticks"] += 1
        if faults:
            for bit, name in FAULT_NAMES.items():
                if faults & bit:
                    self.counts[name] += 1
        return c

    def _safe_state(self, faults: int) -> Commands:
        c = self.commands
        c.mode.fill(Mode.DAMPING)
        c.velocity.fill(0.0)
        c.damping.fill(self.config.safe_damping)
        c.torque_ff.fill(0.0)
        c.delta_u.fill(0.0)
        c.error_norm.fill(0.0)
        c.qp_status = QP_SKIPPED
        self._d_prev[:] = [0.0] * 4
        # the estimator does not see the bad sample; its own lost-detection covers long outages
        return self._finish(faults)

    def step(self, sensors: Sensors) -> Commands:
        """Run one control tick (see the module docstring); return the controller's reused ``Commands``."""
        cfg = self.config
        t = sensors.t
        q = sensors.q.tolist()
        u = sensors.qd.tolist()
        contact = sensors.contact.tolist()
        if len(q) != 4 or len(u) != 4 or len(contact) != 2:
            raise InputError(f"sensors: need q (4), qd (4), contact (2) values, got {len(q)}, {len(u)}, {len(contact)}")
        if not math.isfinite(t + sum(q) + sum(u) + sum(contact)):
            return self._safe_state(FAULT_NONFINITE)
        faults = 0
        # stale: ticks in a row with identical sensors or time not advancing, for longer than stale_time
        if (q == self._q_prev and u == self._qd_prev) or not t > self._t_prev:
            self._n_same += 1
            if self._n_same * cfg.dt > cfg.stale_time:
                faults = FAULT_STALE
        else:
            self._n_same = 0
        self._q_prev, self._qd_prev = q, u
        if t > self._t_prev:
            self._t_prev = t
        # set-point box: velocity limit and range of motion over the next tick (empty: joint out of range)
        inv_dt, vmax, qmin_dt, qmax_dt = self._inv_dt, self._vmax, self._qmin_dt, self._qmax_dt
        vlo, vhi = self._vlo, self._vhi  # preallocated, filled in place
        for j in range(4):
            lo, hi, x = qmin_dt[j] - q[j] * inv_dt, qmax_dt[j] - q[j] * inv_dt, vmax[j]
            vlo[j] = lo if lo > -x else -x  # max(-x, lo) and min(x, hi), as the builtins compare
            vhi[j] = hi if hi < x else x
        if max(vlo) > 0.0 or min(vhi) < 0.0:
            faults |= FAULT_RANGE
        if faults:
            return self._safe_state(faults)
        c = self.commands
        est = self.estimator.update(t, sensors)
        frac = est.fraction
        k_l = est.k
        k_r = phase_index((frac + 0.5) % 1.0, self.boundaries)
        c.phase = frac
        c.k[0], c.k[1] = k_l, k_r
        if self.feedforward is not None:
            self.feedforward(sensors.q, sensors.qd, self._ff)
            np.clip(self._ff, -self._tau_bound, self._tau_bound, out=self._ff)
            ff = self._ff.tolist()
        else:
            ff = _NO_FEEDFORWARD
        d, err, D, tmax = self._d, self._err, self._damping, self._tmax
        status = QP_SKIPPED
        if self.correction.needs_phase and not (est.valid and est.confidence >= cfg.min_confidence):
            faults |= FAULT_PHASE_LOST
            d[0] = d[1] = d[2] = d[3] = 0.0
            err[0] = err[1] = 0.0
        elif self.correction.target(sensors, est, k_l, k_r, self._target, self._rows, err):
            lb, ub, dp = self._lb, self._ub, self._d_prev
            for j in range(4):
                # the hard box: max / min written out with the builtins' comparisons (same result, NaN included)
                x, z = vlo[j] - u[j], (-tmax[j] - ff[j]) / D
                lb[j] = z if z > x else x
                x, z = vhi[j] - u[j], (tmax[j] - ff[j]) / D
                ub[j] = z if z < x else x
            status = self.qp.solve_tick(self._target, dp, lb, ub, self._rate, self._rows, d)
            if status == QP_RATE_RELAXED:
                faults |= FAULT_RATE_RELAXED
            elif status != QP_SOLVED:
                faults |= FAULT_QP_FAILED
        else:
            d[0] = d[1] = d[2] = d[3] = 0.0
        c.qp_status = status
        # final guard: set-point inside the velocity/range box, torque inside its limit
        v, dv, damping, tau = self._v, self._d_prev, self._damp, self._tau
        for j in range(4):
            damping[j] = D
            want = u[j] + d[j]
            vj = vlo[j] if want < vlo[j] else vhi[j] if want > vhi[j] else want
            if abs(vj - want) > _GUARD_TOL:
                faults |= FAULT_LIMIT_GUARD
            v[j] = vj
            x = vj - u[j]
            dv[j] = x
            tj = D * x + ff[j]
            if abs(tj) > tmax[j]:  # lower this joint's damping for the tick so that |tau| = tau_b
                damping[j] = max(0.0, min(D, (tmax[j] - math.copysign(1.0, x) * ff[j]) / abs(x)))
                tj = damping[j] * x + ff[j]
            tau[j] = tj
        c.velocity[:] = v
        c.delta_u[:] = dv
        c.error_norm[:] = err
        if self._torque_mode:
            c.mode.fill(Mode.TORQUE)
            c.torque_ff[:] = tau
            c.damping.fill(0.0)
        else:
            c.mode.fill(Mode.VELOCITY)
            c.torque_ff[:] = ff
            c.damping[:] = damping
        return self._finish(faults)


def nullspace_controller(
    reference: Policy,
    constraints: ConstraintModel,
    config: AssistConfig | None = None,
    estimator: PhaseEstimator | None = None,
    limits: dict[str, JointLimits] | None = None,
    feedforward: FeedForward | None = None,
) -> Controller:
    """Build the assist-as-needed nullspace controller with its defaults.

    ``reference`` is an ``exoctrl.learning.ReferencePolicy`` (or anything with ``predict_one``; its ``phase_boundaries``
    and ``nullspace_spread`` are used), ``constraints`` e.g. ``PhaseConstraints.from_calibration(...)``, phase from foot
    contact (``EventPhaseEstimator`` on the reference's boundaries) unless ``estimator`` is given.
    """
    config = AssistConfig() if config is None else config
    correction = NullspaceCorrection(reference, constraints, config)
    if estimator is None:
        estimator = EventPhaseEstimator(correction.phase_boundaries)
    return Controller(correction, estimator, config, limits, feedforward)
