"""What a controller corrects, behind one interface.

The assist-as-needed nullspace correction and the baselines it is compared with in the closed loop.

``target(sensors, phase, k_left, k_right, out, rows, err) -> bool`` writes (into lists, for speed) the
target correction t (rad/s, 4 joints) that the QP tracks, the constraint rows (4: left a0, a1, right a0, a1;
zero rows = no equality) and a per-leg error norm (2; rad/s or rad) for diagnostics; False means no correction this
tick (the QP is skipped, delta_u = 0).
``needs_phase``: whether the controller must have a valid phase estimate.

- ``NullspaceCorrection``: e = N_k (pi_ref(x) - u) per leg, soft deadband, gain K_k (optionally adapted,
  Emken-style forgetting), A_k delta_u = 0 in the QP.
- ``Transparent``: zero assistance.
- ``TemplateTracking``: impedance towards the mean healthy trajectory indexed by time at a fixed cadence
  (classical position-controlled gait trainer) or by the estimated phase.
- ``PathTracking``: correction towards the nearest point of the mean hip-knee path, timing free, inside a
  tunnel of no correction (Lokomat-style path control).
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from exoctrl.control.config import AssistConfig
from exoctrl.control.constraints import ConstraintModel
from exoctrl.control.phase import DEFAULT_BOUNDARIES
from exoctrl.control.types import PhaseEstimate, Sensors
from exoctrl.errors import InputError


class Correction(Protocol):
    """What the controller asks every tick: the correction the QP should track.

    Attributes
    ----------
    needs_phase : bool
        Whether the correction needs a valid phase estimate (without one the controller skips it).
    """

    needs_phase: bool

    def target(
        self,
        sensors: Sensors,
        phase: PhaseEstimate,
        k_left: int,
        k_right: int,
        out: list[float],
        rows: list[float],
        err: list[float],
    ) -> bool:
        """Compute this tick's target correction, writing into lists (no allocation).

        Parameters
        ----------
        sensors : Sensors
            This tick's time (s), joint angles (rad) and velocities (rad/s).
        phase : PhaseEstimate
            The phase estimate (cycle fraction, stride frequency, validity).
        k_left, k_right : int
            Each leg's phase index.
        out : list of float, length 4
            Filled with the target correction t, rad/s, per joint.
        rows : list of float, length 4
            Filled with the constraint rows (left a0, a1, right a0, a1); zero rows: no equality in the QP.
        err : list of float, length 2
            Filled with a per-leg error norm for diagnostics (rad/s or rad).

        Returns
        -------
        bool
            False for no correction this tick (the QP is skipped, delta_u = 0).
        """
        ...

    def reset(self) -> None:
        """Forget any state carried between ticks (e.g. adaptation, time alignment)."""
        ...


class Policy(Protocol):
    """The reference policy pi_ref as the tick evaluates it (e.g. ``exoctrl.learning.ReferencePolicy``).

    A reference with one policy per phase (``per_phase`` true) also has ``predictor(k)``: phase k's ``predict_one``.
    """

    def predict_one(self, x: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Evaluate pi_ref at one leg state x (hip, knee), rad; rad/s (or rad per cycle), into ``out`` if given."""
        ...


def _spread_per_phase(policy: object, n_phases: int) -> list[float] | None:
    spread = getattr(policy, "nullspace_spread", None)
    if spread is None:
        return None
    s = np.asarray(spread, dtype=float).reshape(n_phases, -1)
    # per-component spreads combine to the spread of the error norm
    return [float(v) for v in np.sqrt((s**2).sum(axis=1))] if s.shape[1] > 1 else [float(v) for v in s[:, 0]]


class NullspaceCorrection:
    """Assist-as-needed nullspace correction (one leg at a time, both legs per tick).

    e_leg = N_k (pi_ref(x_leg) - u_leg) with N_k = I - a_k^T a_k from ``constraints`` (Eq. 2; the same
    quantity the APD of Eq. 9 accumulates); e is soft-thresholded by the phase's deadband
    (e_db = e max(0, 1 - db_k / |e|): no command inside the healthy variability, continuous outside) and
    scaled by alpha_leg K_k and faded to 0 near phase boundaries (``boundary_fade``; ``phase_boundaries``
    from the policy, default 0 / 0.5 / 0.73). ``policy`` needs ``predict_one(x, out=)``; the default deadband
    is ``deadband_scale`` times its ``nullspace_band`` (the healthy error per 5 % of the cycle, at the leg's
    own cycle fraction) or, for a reference without one, its ``nullspace_spread`` (per phase). A reference on
    phase-normalised actions (rad per cycle) and its band are scaled by the estimated stride frequency. See
    ``AssistConfig`` for every parameter.
    """

    needs_phase = True

    def __init__(self, policy: Policy, constraints: ConstraintModel, config: AssistConfig | None = None) -> None:
        actions = (getattr(policy, "metadata", None) or {}).get("actions", "velocity")
        if actions not in ("velocity", "phase"):
            raise InputError(f"the reference's actions {actions!r}: the controller knows 'velocity' and 'phase'")
        # A reference on phase-normalised actions (rad per cycle, dx/dphi) is cadence-free: the tick scales it
        # and its deadband by the estimated stride frequency, so a faster or slower walk is not corrected.
        self.per_cycle = actions == "phase"
        self.policy = policy
        self.constraints = constraints
        self.config = config = AssistConfig() if config is None else config
        K = constraints.n_phases
        self.gain = config.per_phase(config.gain, K, "gain")
        self._deadband_from_reference = config.deadband is None
        band = getattr(policy, "nullspace_band", None) if config.deadband is None else None
        # the phase-resolved healthy band (per 5 % of the cycle) replaces the per-phase deadband when known
        self.band = None if band is None else [config.deadband_scale * float(v) for v in band]
        if config.deadband is not None:
            self.deadband = config.per_phase(config.deadband, K, "deadband")
        else:
            spread = _spread_per_phase(policy, K)
            self.deadband = [config.deadband_scale * s for s in spread] if spread else [0.0] * K
        self._ref = (np.zeros(2), np.zeros(2))
        # pi_ref per phase k: a per-phase reference's pi_k, else the one pooled policy
        per_phase = getattr(policy, "per_phase", False)
        self._predict = tuple(policy.predictor(k) if per_phase else policy.predict_one for k in range(K))
        self.alpha = [1.0, 1.0]
        self.phase_boundaries = tuple(getattr(policy, "phase_boundaries", None) or DEFAULT_BOUNDARIES)
        if len(self.phase_boundaries) != K:
            raise InputError(f"phase boundaries {self.phase_boundaries} do not match the constraints' {K} phases")

    def _fade(self, fraction: float) -> float:
        """1 away from phase boundaries, falling linearly to 0 at a boundary (config.boundary_fade)."""
        width = self.config.boundary_fade
        if width <= 0.0:
            return 1.0
        dist = 1.0
        for b in self.phase_boundaries:
            d = abs((fraction - b + 0.5) % 1.0 - 0.5)
            if d < dist:
                dist = d
        return dist / width if dist < width else 1.0

    def reset(self) -> None:
        """Restart the adaptation: alpha = 1 on both legs."""
        self.alpha = [1.0, 1.0]

    def target(self, sensors, phase, k_left, k_right, out, rows, err) -> bool:
        """Compute t = alpha K_k fade e_db per leg (class docstring; see ``Correction.target``).

        Returns False (no correction) while a per-cycle reference has no stride frequency yet.
        """
        q, qd = sensors.q, sensors.qd
        self.constraints.rows(k_left, k_right, q, rows)
        cfg = self.config
        scale_ref = phase.stride_frequency if self.per_cycle else 1.0
        scale_db = scale_ref if self._deadband_from_reference else 1.0  # a deadband given in rad/s stays as given
        if not scale_ref > 0.0:  # no stride frequency yet: a per-cycle reference has no velocity
            err[0] = err[1] = 0.0
            return False
        for leg, k in ((0, k_left), (1, k_right)):
            i = 2 * leg
            fraction = (phase.fraction + 0.5 * leg) % 1.0
            fade = self._fade(fraction)
            ref = self._predict[k](q[i : i + 2], self._ref[leg])
            r0 = float(ref[0]) * scale_ref - float(qd[i])
            r1 = float(ref[1]) * scale_ref - float(qd[i + 1])
            a0, a1 = rows[i], rows[i + 1]
            s = a0 * r0 + a1 * r1
            e0, e1 = r0 - a0 * s, r1 - a1 * s
            norm = math.sqrt(e0 * e0 + e1 * e1)
            err[leg] = norm
            band = self.band
            db = (
                band[min(int(fraction * len(band)), len(band) - 1)] if band is not None else self.deadband[k]
            ) * scale_db
            scale = 0.0 if norm <= db else 1.0 - db / norm
            if cfg.forgetting:
                drive = min(norm * scale / cfg.error_ref, 1.0)
                alpha = self.alpha[leg] + cfg.dt * (cfg.growth * drive - self.alpha[leg] / cfg.forget_tau)
                self.alpha[leg] = alpha = min(max(alpha, 0.0), cfg.alpha_max)
                scale *= alpha
            g = self.gain[k] * scale * fade
            out[i] = g * e0
            out[i + 1] = g * e1
        return True


class Transparent:
    """Zero assistance: delta_u = 0 every tick (the drives only follow the patient)."""

    needs_phase = False

    def reset(self) -> None:
        """Do nothing: there is no state."""

    def target(self, sensors, phase, k_left, k_right, out, rows, err) -> bool:
        """Return False every tick (no correction), with zero errors."""
        err[0] = err[1] = 0.0
        return False


def mean_cycle(values: np.ndarray, fraction: np.ndarray, n_points: int = 100) -> np.ndarray:
    """Average ``values`` (n, d) in ``n_points`` equal bins of the cycle ``fraction`` (n,) in [0, 1).

    The result is a template for ``TemplateTracking`` / ``PathTracking`` (e.g. healthy (hip, knee) of one
    leg). ``ValueError`` when a bin has no sample.
    """
    values = np.asarray(values, dtype=float)
    fraction = np.asarray(fraction, dtype=float)
    if values.ndim == 1:
        values = values[:, None]
    if values.shape[0] != fraction.shape[0]:
        raise InputError(f"values has {values.shape[0]} rows, fraction {fraction.shape[0]}")
    b = np.clip((fraction * n_points).astype(np.int64), 0, n_points - 1)
    count = np.bincount(b, minlength=n_points)
    if np.any(count == 0):
        raise InputError(f"mean_cycle: bin {int(np.argmin(count))} of {n_points} has no sample")
    return np.stack(
        [np.bincount(b, weights=values[:, j], minlength=n_points) / count for j in range(values.shape[1])], axis=1
    )


def _check_template(template: np.ndarray, name: str) -> np.ndarray:
    t = np.asarray(template, dtype=float)
    if t.ndim != 2 or t.shape[1] != 2 or t.shape[0] < 8 or not np.all(np.isfinite(t)):
        raise InputError(f"{name} must be (n >= 8, 2) finite (hip, knee) in rad over one cycle, got {t.shape}")
    return t


class TemplateTracking:
    """Impedance towards the mean healthy trajectory: t = gain (qd_ref + stiffness (q_ref - q) - u) per joint.

    ``template`` (n, 2) one leg's (hip, knee) mean over one cycle from heel strike (rad, uniform in phase;
    the right leg uses it half a cycle later); ``period`` (s) the template's stride period; ``clock``
    "time": phase = time / period from the first valid phase estimate on (aligned once, then a fixed
    cadence: the patient's timing is overridden; no correction before that) or "phase": the estimated
    phase. ``stiffness`` (1/s), ``gain`` (-).
    """

    def __init__(
        self, template: np.ndarray, period: float, stiffness: float = 5.0, gain: float = 1.0, clock: str = "time"
    ) -> None:
        self.template = _check_template(template, "template")
        if clock not in ("time", "phase"):
            raise InputError(f"clock must be 'time' or 'phase', got {clock!r}")
        if not period > 0:
            raise InputError(f"period must be positive, got {period}")
        n = self.template.shape[0]
        self._q = [list(map(float, self.template[:, j])) for j in (0, 1)]
        dq = (np.roll(self.template, -1, axis=0) - np.roll(self.template, 1, axis=0)) * n / 2.0 / period
        self._qd = [list(map(float, dq[:, j])) for j in (0, 1)]
        self.period, self.stiffness, self.gain, self.clock = float(period), float(stiffness), float(gain), clock
        self.needs_phase = clock == "phase"
        self.reset()

    def reset(self) -> None:
        """Forget the time alignment: the next valid phase estimate aligns the template again."""
        self._t0 = math.nan

    def target(self, sensors, phase, k_left, k_right, out, rows, err) -> bool:
        """Compute the impedance correction per joint, no constraint rows (see ``Correction.target``).

        With ``clock="time"``, returns False until the first valid phase estimate aligns the template; ``err``
        is each leg's position error, rad.
        """
        rows[0] = rows[1] = rows[2] = rows[3] = 0.0
        if self.clock == "time":
            if self._t0 != self._t0:
                if phase is None or not phase.valid:
                    err[0] = err[1] = 0.0
                    return False
                self._t0 = sensors.t - phase.fraction * self.period
            frac = ((sensors.t - self._t0) / self.period) % 1.0
        else:
            frac = phase.fraction
        n = len(self._q[0])
        q, qd = sensors.q, sensors.qd
        for leg, shift in ((0, 0.0), (1, 0.5)):
            pos = ((frac + shift) % 1.0) * n
            i0 = int(pos) % n
            i1 = (i0 + 1) % n
            w = pos - int(pos)
            sq = 0.0
            for j in (0, 1):
                qr = (1 - w) * self._q[j][i0] + w * self._q[j][i1]
                vr = (1 - w) * self._qd[j][i0] + w * self._qd[j][i1]
                dq = qr - float(q[2 * leg + j])
                sq += dq * dq
                out[2 * leg + j] = self.gain * (vr + self.stiffness * dq - float(qd[2 * leg + j]))
            err[leg] = math.sqrt(sq)
        return True


class PathTracking:
    """Path control: t = gain stiffness max(0, 1 - tunnel / |p - x|) (p - x) per leg.

    p is the nearest point of the closed mean (hip, knee) ``path`` (n, 2, rad) to the leg state x; no timing,
    no correction inside the ``tunnel`` (rad). ``stiffness`` (1/s), ``gain`` (-).
    """

    needs_phase = False

    def __init__(
        self, path: np.ndarray, stiffness: float = 5.0, tunnel: float = float(np.deg2rad(2.0)), gain: float = 1.0
    ) -> None:
        self.path = _check_template(path, "path")
        self._a = self.path
        self._seg = np.roll(self.path, -1, axis=0) - self.path
        self._len2 = np.maximum((self._seg**2).sum(axis=1), 1e-18)
        self.stiffness, self.tunnel, self.gain = float(stiffness), float(tunnel), float(gain)

    def reset(self) -> None:
        """Do nothing: path control keeps no state."""

    def nearest(self, x: np.ndarray) -> np.ndarray:
        """Find the nearest point of the closed path to x (2,), rad."""
        s = np.clip(((x - self._a) * self._seg).sum(axis=1) / self._len2, 0.0, 1.0)
        p = self._a + s[:, None] * self._seg
        return p[int(np.argmin(((p - x) ** 2).sum(axis=1)))]

    def target(self, sensors, phase, k_left, k_right, out, rows, err) -> bool:
        """Compute the correction towards the path per leg, no constraint rows (see ``Correction.target``).

        ``err`` is each leg's distance to the path, rad.
        """
        rows[0] = rows[1] = rows[2] = rows[3] = 0.0
        q = sensors.q
        for leg in (0, 1):
            x = q[2 * leg : 2 * leg + 2]
            p = self.nearest(x)
            v0, v1 = float(p[0] - x[0]), float(p[1] - x[1])
            dist = math.sqrt(v0 * v0 + v1 * v1)
            err[leg] = dist
            g = 0.0 if dist <= self.tunnel else self.gain * self.stiffness * (1.0 - self.tunnel / dist)
            out[2 * leg] = g * v0
            out[2 * leg + 1] = g * v1
        return True
