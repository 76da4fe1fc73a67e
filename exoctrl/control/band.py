"""The nullspace controller's deadband, calibrated on a walk as the controller itself measures it.

A reference's ``nullspace_band`` is learnt from its training data: Step 1's smoothed nullspace component of
100 Hz recordings, against pi_ref. The controller compares pi_ref with the raw joint velocities of every tick,
which also carry what the smoothing removed (motor noise, stride-to-stride variation, the phase estimate's
timing error). A band from the training residual is then narrower than a healthy leg's error at the tick, and
the controller corrects healthy motion (README "Findings": the sound-side reference gives a healthy walker
1-1.6 N m).

:func:`walk_errors` replays a recorded walk (the device's own samples: time, joint angles, velocities, foot
contact) through a phase estimator and :class:`~exoctrl.control.corrections.NullspaceCorrection`, so each error is
the one the tick would compute. :func:`calibrated_band` takes the band of one leg from it, in the reference's
units: the ``BAND_QUANTILE`` of that leg's error per ``BAND_BINS`` bin of its own cycle. For a reference learnt from
the patient's sound leg, that leg's errors in the same calibration walk are its healthy variability as the device
sees it; for a population reference (the simulation's default, ``sim.rehab.sound_leg_band``) they are also how far
this person's sound leg departs from the population's pi. The impaired leg is never used (its errors are the
pathology to correct).
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np

from exoctrl.control.config import AssistConfig
from exoctrl.control.constraints import ConstraintModel
from exoctrl.control.corrections import NullspaceCorrection, Policy
from exoctrl.control.phase import EventPhaseEstimator, PhaseEstimator, phase_index
from exoctrl.control.types import Sensors
from exoctrl.errors import InputError
from exoctrl.joints import LEGS


def walk_errors(
    policy: Policy,
    constraints: ConstraintModel,
    time: np.ndarray,
    q: np.ndarray,
    qd: np.ndarray,
    contact: np.ndarray,
    estimator: PhaseEstimator | None = None,
) -> dict[str, np.ndarray]:
    """Replay a walk through the phase estimator and the nullspace error of the controller tick.

    Parameters
    ----------
    policy, constraints
        The reference and the patient's constraints, as ``nullspace_controller`` takes them.
    time : ndarray, shape (n,)
        Sample times, s, increasing (the controller's ticks).
    q, qd : ndarray, shape (n, 4)
        Joint angles (rad) and velocities (rad/s), ``JOINTS`` order.
    contact : ndarray, shape (n, 2)
        Foot contact (left, right).
    estimator : PhaseEstimator, optional
        Default: ``EventPhaseEstimator`` on the policy's phase boundaries, as the controller builds it.

    Returns
    -------
    dict
        ``valid`` (n,) bool: a phase estimate the tick corrects with (valid, confident, with a stride frequency);
        ``error`` (n, 2): each leg's error norm |N_k (pi_ref(x) - u)| as the tick computes it (rad/s);
        ``fraction`` (n, 2): each leg's cycle fraction; ``scale`` (n,): what the tick multiplies the reference's
        band by (the stride frequency for a reference on phase-normalised actions, else 1). Rows that are not
        ``valid`` hold zeros.
    """
    time = np.asarray(time, dtype=float)
    n = time.shape[0]
    q, qd = np.asarray(q, dtype=float), np.asarray(qd, dtype=float)
    contact = np.asarray(contact, dtype=float)
    if q.shape != (n, 4) or qd.shape != (n, 4) or contact.shape != (n, 2):
        raise InputError(
            f"walk: need time (n,), q (n, 4), qd (n, 4), contact (n, 2), got {time.shape}, {q.shape}, {qd.shape}, "
            f"{contact.shape}"
        )
    if not (np.isfinite(time).all() and np.isfinite(q).all() and np.isfinite(qd).all()):
        raise InputError("walk: time, q and qd must be finite")
    # no deadband, gain 1, no adaptation or fade: only the error norm is read
    config = AssistConfig(deadband=(0.0,), boundary_fade=0.0)
    correction = NullspaceCorrection(policy, constraints, config)
    boundaries = correction.phase_boundaries
    estimator = estimator or EventPhaseEstimator(boundaries)
    sensors = Sensors()
    target, rows, err = [0.0] * 4, [0.0] * 4, [0.0, 0.0]
    valid = np.zeros(n, dtype=bool)
    error, fraction, scale = np.zeros((n, 2)), np.zeros((n, 2)), np.zeros(n)
    for i in range(n):
        sensors.t = t = float(time[i])
        sensors.q[:], sensors.qd[:], sensors.contact[:] = q[i], qd[i], contact[i]
        est = estimator.update(t, sensors)
        if not (est.valid and est.confidence >= config.min_confidence):  # the tick's test (Controller.step)
            continue
        k_right = phase_index((est.fraction + 0.5) % 1.0, boundaries)
        if not correction.target(sensors, est, est.k, k_right, target, rows, err):
            continue
        valid[i] = True
        error[i] = err
        fraction[i] = est.fraction, (est.fraction + 0.5) % 1.0
        scale[i] = est.stride_frequency if correction.per_cycle else 1.0
    return {"valid": valid, "error": error, "fraction": fraction, "scale": scale}


def calibrated_band(
    policy: Any,
    constraints: ConstraintModel,
    time: np.ndarray,
    q: np.ndarray,
    qd: np.ndarray,
    contact: np.ndarray,
    *,
    leg: str,
    after: float = 0.0,
) -> Any:
    """Return a copy of ``policy`` whose ``nullspace_band`` is ``leg``'s error in this walk (module docstring).

    ``after`` (s): samples before it are not used (the start of the walk). The copy's ``metadata["band"]`` says
    where the band came from. ``InputError`` when the leg is not ``left`` / ``right`` or the walk leaves a bin of
    the cycle without a corrected sample.
    """
    from exoctrl.learning.reference import BAND_BINS, band_quantiles, cycle_bins

    if leg not in LEGS:
        raise InputError(f"leg {leg!r}: use left or right")
    j = list(LEGS).index(leg)
    walk = walk_errors(policy, constraints, time, q, qd, contact)
    keep = walk["valid"] & (np.asarray(time, dtype=float) >= after)
    fraction = walk["fraction"][keep, j]
    bins = cycle_bins(fraction)
    if np.unique(bins).size < BAND_BINS:
        raise InputError(
            f"calibration walk: the {leg} leg has corrected samples in {np.unique(bins).size} of the {BAND_BINS} bins "
            "of the cycle; walk longer"
        )
    band = band_quantiles(walk["error"][keep, j] / walk["scale"][keep], fraction)
    calibrated = copy.copy(policy)  # shares the fitted arrays; only the band and the metadata are its own
    calibrated.nullspace_band = band
    calibrated.metadata = {
        **(getattr(policy, "metadata", None) or {}),
        "band": f"calibration walk, {leg} leg, {int(keep.sum())} controller ticks",
    }
    return calibrated
