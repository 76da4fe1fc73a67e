"""Data passed through the tick: sensor sample in, drive commands out, phase estimate, fault bits.

All arrays are in ``exoctrl.joints.JOINTS`` order (hip_l, knee_l, hip_r, knee_r); SI units (s, rad, rad/s,
N m, N m s/rad). ``Commands`` holds exactly the per-joint arrays the CAN layer sends (``mode``,
``velocity``, ``damping``, ``torque_ff``) plus the fault bits, so an integrator passes them straight through.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

N_JOINTS = 4


class Mode(IntEnum):
    """Drive mode per joint: the codes of the command frame's ``Mode`` signal (the CAN layer sends these).

    DAMPING: tau = -damping * measured velocity (the safe state). VELOCITY: the drive tracks ``velocity``
    with gain ``damping`` and adds ``torque_ff`` (tau = damping * (velocity - measured velocity) +
    torque_ff). TORQUE: the drive applies ``torque_ff`` only (``velocity`` is informative, ``damping`` 0).
    """

    ZERO_TORQUE = 0  # tau = 0
    DAMPING = 1
    VELOCITY = 2
    TORQUE = 3


# Fault / event bits in ``Commands.faults`` (a bit set means: this tick had it).
FAULT_NONFINITE = 1 << 0  # NaN or inf in a sensor value
FAULT_RANGE = 1 << 1  # a joint angle outside the physical range
FAULT_STALE = 1 << 2  # sensor values unchanged (or time not advancing) for longer than ``stale_time``
FAULT_PHASE_LOST = 1 << 3  # the phase estimator is not valid
FAULT_QP_FAILED = 1 << 4  # the correction QP was infeasible or failed: zero correction this tick
FAULT_LIMIT_GUARD = 1 << 5  # the final guard had to change the command (patient's own motion beyond limits)
FAULT_RATE_RELAXED = 1 << 6  # a phase change turned the nullspace beyond the rate limit: the least jump it forces
SAFE_STATE_FAULTS = FAULT_NONFINITE | FAULT_RANGE | FAULT_STALE
FAULT_NAMES: dict[int, str] = {
    FAULT_NONFINITE: "nonfinite",
    FAULT_RANGE: "range",
    FAULT_STALE: "stale",
    FAULT_PHASE_LOST: "phase_lost",
    FAULT_QP_FAILED: "qp_failed",
    FAULT_LIMIT_GUARD: "limit_guard",
    FAULT_RATE_RELAXED: "rate_relaxed",
}

# QP status in ``Commands.qp_status``.
QP_SOLVED = 0
QP_INFEASIBLE = 1
QP_FAILED = 2
QP_SKIPPED = 3  # no QP this tick (fault, or a correction that needs none)
QP_RATE_RELAXED = 4  # solved with a leg's rate bound widened to the least value reaching its nullspace line


def fault_names(bits: int) -> list[str]:
    """Names of the bits set in a ``faults`` value."""
    return [name for bit, name in FAULT_NAMES.items() if bits & bit]


@dataclass
class Sensors:
    """One sensor sample, as the controller reads it each tick.

    ``t`` in s, ``q`` joint angles (rad), ``qd`` joint velocities (rad/s), ``contact`` foot contact (left,
    right), 1 = on the ground.
    """

    t: float = 0.0
    q: np.ndarray = field(default_factory=lambda: np.zeros(N_JOINTS))
    qd: np.ndarray = field(default_factory=lambda: np.zeros(N_JOINTS))
    contact: np.ndarray = field(default_factory=lambda: np.zeros(2))


@dataclass
class PhaseEstimate:
    """Gait phase of the LEFT leg, as a phase estimator reports it.

    ``fraction`` of the cycle in [0, 1) (left heel strike = 0), phase index ``k``, ``confidence`` in [0, 1], ``valid``
    False while the estimator has no lock, and ``stride_frequency`` (strides/s, the estimator's current rate; 0 while
    unknown), which scales a reference learned on phase-normalised actions (rad per cycle) to joint velocities.
    """

    fraction: float = 0.0
    k: int = 0
    confidence: float = 0.0
    valid: bool = False
    stride_frequency: float = 0.0


@dataclass
class Commands:
    """Drive commands of one tick plus diagnostics.

    The controller reuses ONE instance (no per-tick allocation): copy what you keep.

    ``mode`` int8[4], ``velocity`` set-point (rad/s), ``damping`` gain (N m s/rad), ``torque_ff`` (N m),
    ``faults`` bit set (FAULT_*), ``delta_u`` the correction (rad/s), ``phase`` left-leg fraction,
    ``k`` phase index per leg, ``error_norm`` nullspace error norm per leg (rad/s), ``qp_status`` QP_*.
    """

    mode: np.ndarray = field(default_factory=lambda: np.zeros(N_JOINTS, dtype=np.int8))
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(N_JOINTS))
    damping: np.ndarray = field(default_factory=lambda: np.zeros(N_JOINTS))
    torque_ff: np.ndarray = field(default_factory=lambda: np.zeros(N_JOINTS))
    faults: int = 0
    delta_u: np.ndarray = field(default_factory=lambda: np.zeros(N_JOINTS))
    phase: float = 0.0
    k: np.ndarray = field(default_factory=lambda: np.zeros(2, dtype=np.int64))
    error_norm: np.ndarray = field(default_factory=lambda: np.zeros(2))
    qp_status: int = QP_SKIPPED

    def copy(self) -> Commands:
        """Return a deep copy (new arrays), to keep beyond the tick."""
        return Commands(
            self.mode.copy(),
            self.velocity.copy(),
            self.damping.copy(),
            self.torque_ff.copy(),
            self.faults,
            self.delta_u.copy(),
            self.phase,
            self.k.copy(),
            self.error_norm.copy(),
            self.qp_status,
        )
