"""``AssistConfig``: every parameter of the assist-as-needed controller, with its default and unit."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

from exoctrl.errors import InputError


@dataclass(frozen=True)
class AssistConfig:
    """Parameters of ``Controller`` and ``NullspaceCorrection`` (units in brackets).

    Tick and limits
      dt [s] = 0.001: tick period; the range-of-motion look-ahead and the rate limit use it.
      rate_limit [rad/s^2] = 200: |delta_u - delta_u_prev| <= rate_limit * dt per joint.
      rate_relaxation = True: where a phase change turns the nullspace further than the rate limit can follow,
        the leg's rate bound is widened to the least value that reaches the new nullspace within the velocity,
        range and torque limits (flagged rate_relaxed; the jump is never larger than the zero correction's).
        False: that tick's QP is infeasible, zero correction, a QP failure (the behaviour until 2026-12-15).
      damping [N m s/rad] = 10: drive velocity-loop gain D; torque = D (set-point - velocity) + feed-forward,
        so the torque limit maps to |D delta_u + tau_ff| <= torque_max.
      safe_damping [N m s/rad] = 2: damping of the safe state (sensor faults), as exoctrl.can's default.
      velocity_tolerance [rad/s] = 0: how far the velocity error the drive's torque law applies may be from the one
        the controller computed (measurement and command resolution, latency); the torque bound of the QP and of
        the final guard is torque_max - damping * velocity_tolerance, so a correction held at the bound does not
        ask the drive for more than torque_max. The simulation sets it from the DBC (half the Feedback and
        Command Velocity steps: 0.0055 rad/s, ``exoctrl.can.messages.velocity_tolerance``).
      command_mode = "velocity": drive commands as velocity set-point + damping, or "torque"
        (torque_ff = D delta_u + feed-forward, damping 0).
    QP (Eq.: |d - K e|^2_W + lam |d|^2 + mu |d - d_prev|^2)
      weights [-] = (1, 1, 1, 1): W per joint (JOINTS order).
      lam [-] = 0.01: effort regularisation lambda.  mu [-] = 0.1: smoothness mu.
      solver = "exact": the closed form of the QP (equal to OSQP and to CasADi's qpOASES to 1e-9 on 10^5
        controller-like problems wherever they answer, infeasible ones flagged alike: tests/control/test_qp.py),
        or "osqp" (OSQP set up once, warm-started, polished; the closed form answers where OSQP stops at
        max_iter).
    Assist-as-needed
      gain [-] = (1.0,): K per phase k (one value: all phases); target correction = K_k e (rad/s per rad/s).
      deadband [rad/s] = None: per-phase deadband on |e| per leg; None: deadband_scale * the reference's
        nullspace_band or nullspace_spread (0 if it has neither; the simulation calibrates it from the sound
        leg).  deadband_scale [-] = 1. Gain 1 with deadband_scale 1 is what ``exoctrl tune --config
        examples/tune-defaults.toml`` recommends on held-out subjects (S5, S7, at style 0 and 0.8; README
        "Findings", "The sound leg's band"): the largest gps_own reduction that keeps every joint of the healthy
        walker under 1 N m RMS with no limit hit, no QP failure and <= 1 % saturation. Gain 2 reduces gps_own
        more at style 0 (-6.8 % against -4.2 % held out) but saturates a styled patient's drives (S7, ankle
        mass, 1.1 % of the ticks); smaller deadbands give the healthy walker 4.6-25 N m.
      forgetting = False: Emken-style gain adaptation per leg, alpha' = growth * min(|e_db| / error_ref, 1)
        - alpha / forget_tau, alpha in [0, alpha_max], starting at 1; the gain used is alpha * K_k.
      forget_tau [s] = 5.  growth [1/s] = 0.4.  alpha_max [-] = 2.  error_ref [rad/s] = 0.2.
      boundary_fade [cycle fraction] = 0.02: the target fades linearly to 0 within this distance of a phase
        boundary (0: off). At a boundary A_k turns, and no correction in the new nullspace is within the
        rate limit of a large previous one: with the fade the correction is ~0 when A_k changes, so the rate
        bound rarely needs widening (rate_relaxation) and the correction does not jump.
    Safety
      min_confidence [-] = 0.3: phase estimates below it count as lost.
      stale_time [s] = 0.05: sensors bit-identical (or time not advancing) for longer -> stale fault.
    """

    dt: float = 0.001
    rate_limit: float = 200.0
    rate_relaxation: bool = True
    damping: float = 10.0
    safe_damping: float = 2.0
    velocity_tolerance: float = 0.0
    command_mode: str = "velocity"
    weights: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0)
    lam: float = 0.01
    mu: float = 0.1
    solver: str = "exact"
    gain: tuple[float, ...] = (1.0,)
    deadband: tuple[float, ...] | None = None
    deadband_scale: float = 1.0
    forgetting: bool = False
    forget_tau: float = 5.0
    growth: float = 0.4
    alpha_max: float = 2.0
    error_ref: float = 0.2
    boundary_fade: float = 0.02
    min_confidence: float = 0.3
    stale_time: float = 0.05

    def __post_init__(self) -> None:
        def bad(key: str, why: str) -> InputError:
            return InputError(f"assist config: {key} = {getattr(self, key)!r}: {why}")

        for key in ("dt", "rate_limit", "damping", "safe_damping", "forget_tau", "error_ref", "stale_time"):
            v = getattr(self, key)
            if not isinstance(v, (int, float)) or not v > 0:
                raise bad(key, "must be a positive number")
        for key in ("lam", "mu", "deadband_scale", "growth", "alpha_max", "velocity_tolerance"):
            v = getattr(self, key)
            if not isinstance(v, (int, float)) or not v >= 0:
                raise bad(key, "must be a number >= 0")
        for key in ("weights", "gain", "deadband"):
            v = getattr(self, key)
            if v is not None and not (
                isinstance(v, tuple)
                and all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v)
            ):
                raise bad(key, "must be a list of numbers")
        for key in ("rate_relaxation", "forgetting"):
            if not isinstance(getattr(self, key), bool):
                raise bad(key, "must be true or false")
        if not 0 <= self.boundary_fade < 0.5:
            raise bad("boundary_fade", "must be in [0, 0.5) (fraction of the cycle)")
        if not 0 <= self.min_confidence <= 1:
            raise bad("min_confidence", "must be in [0, 1]")
        if self.command_mode not in ("velocity", "torque"):
            raise bad("command_mode", "must be 'velocity' or 'torque'")
        if self.solver not in ("osqp", "exact"):
            raise bad("solver", "must be 'osqp' or 'exact'")
        if len(self.weights) != 4 or not all(w > 0 for w in self.weights):
            raise bad("weights", "needs 4 positive values (JOINTS order)")
        if not self.gain or not all(g >= 0 for g in self.gain):
            raise bad("gain", "needs one value >= 0 per phase (or one for all)")
        if self.deadband is not None and not all(d >= 0 for d in self.deadband):
            raise bad("deadband", "needs values >= 0 (rad/s)")

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> AssistConfig:
        """From a mapping (e.g. a scenario file's table); unknown keys are an error naming the key."""
        known = {f.name for f in fields(cls)}
        for key in values:
            if key not in known:
                raise InputError(f"assist config: unknown key {key!r} (known: {', '.join(sorted(known))})")
        per_phase = {"weights", "gain", "deadband"}  # a single number means the same for every phase / joint
        kw = {
            k: (
                tuple(v)
                if isinstance(v, list)
                else (v,)
                if k in per_phase and isinstance(v, (int, float)) and not isinstance(v, bool)
                else v
            )
            for k, v in values.items()
        }
        return cls(**kw)

    def per_phase(self, values: tuple[float, ...], n_phases: int, key: str) -> list[float]:
        """Broadcast a per-phase tuple to ``n_phases`` values (one value: every phase); ``InputError`` otherwise."""
        if len(values) == 1:
            return [float(values[0])] * n_phases
        if len(values) != n_phases:
            raise InputError(f"assist config: {key} has {len(values)} values for {n_phases} phases")
        return [float(v) for v in values]
