"""The simulated patient's own healthy nullspace policy as the controller's reference: an oracle pi_ref.

``exoctrl bench assist-bound`` runs the nullspace controller with this reference to separate "the learned
reference is wrong" from "a nullspace-only correction within the torque limit cannot do more". The patient
(``sim.patient``, template policy) intends ``pi(x) = f dx*/dphi + K (x*(phi) - x)`` per leg, with ``phi``
its metronome phase (the right leg half a cycle later), ``f`` its stride frequency, ``K = NULLSPACE_GAIN``
and ``x*`` the healthy curves; a stiff knee lowers the left knee's ``x*`` in swing, motor noise is added on
top. The oracle returns the *healthy* pi (``x*`` the patient's unaltered reference curves, no noise) at the
measured state and the patient's current phase: what the shipped reference tries to learn.

It satisfies ``exoctrl.control.corrections.Policy`` (``predict_one(x, out=)``) and carries what
``NullspaceCorrection`` reads from a reference (``metadata``, ``phase_boundaries``, ``nullspace_band``), so
the controller is the same one as with the shipped reference. ``predict_one`` gets the leg's state but not
which leg it is: the correction asks for the left leg then the right one in every tick, so the oracle
counts the calls within a tick (one tick = one value of the patient's simulated time).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from exoctrl.sim.patient import NULLSPACE_GAIN, PHASE_BOUNDARIES, PatientSim

from exoctrl.errors import InputError


class HealthyPolicyOracle:
    """The patient's healthy pi (rad/s) at its current phase, as a reference policy for the controller.

    Parameters
    ----------
    cadence : float
        The walk's cadence (steps/min): converts a per-cycle deadband band to rad/s.
    band_from : object, optional
        A reference policy whose ``nullspace_band`` (rad per cycle for a reference on phase-normalised
        actions, else rad/s) the oracle takes over, so that ``deadband_scale`` means the same deadband as
        with that reference; without one the deadband is 0.

    Attributes
    ----------
    metadata : dict
        ``{"actions": "velocity"}``: pi in rad/s, not scaled by the estimated stride frequency.
    phase_boundaries : tuple of float
        The patient's own phase boundaries.
    nullspace_band : list of float or None
        The deadband band in rad/s per 5 % of the cycle (see ``band_from``).
    patient : PatientSim or None
        The patient whose phase and stride frequency are read; set by :meth:`attach`.
    """

    def __init__(self, cadence: float, band_from: Any = None) -> None:
        self.metadata = {"actions": "velocity"}
        self.phase_boundaries = PHASE_BOUNDARIES
        band = getattr(band_from, "nullspace_band", None)
        per_cycle = (getattr(band_from, "metadata", None) or {}).get("actions") == "phase"
        scale = cadence / 120.0 if per_cycle else 1.0
        self.nullspace_band = None if band is None else [float(v) * scale for v in band]
        self.patient: PatientSim | None = None
        self._time = math.nan
        self._next_leg = 0

    def attach(self, patient: PatientSim) -> HealthyPolicyOracle:
        """Read the phase of ``patient`` (template policy) from now on; returns the oracle.

        Raises
        ------
        InputError
            For a patient on another policy (the limit-cycle pi has no metronome phase).
        """
        if patient.policy != "template":
            raise InputError(f"oracle reference: the patient's policy {patient.policy!r} is not 'template'")
        self.patient = patient
        self._time, self._next_leg = math.nan, 0
        return self

    def healthy_pi(self, leg: int, x: np.ndarray) -> np.ndarray:
        """Return the patient's healthy pi (rad/s) of ``leg`` (0 left, 1 right) at state ``x`` (hip, knee), rad.

        The phase is the patient's metronome phase now (the right leg's half a cycle later).
        """
        if self.patient is None:
            raise InputError("oracle reference: attach a patient first")
        patient = self.patient
        phi = (patient.metronome_phase + 0.5 * leg) % 1.0
        f = patient.cadence / 120.0
        curves = patient.reference
        at = np.array([phi])
        star = np.array([curves["hip"](at)[0], curves["knee"](at)[0]])
        slope = np.array([curves["hip"].derivative(at)[0], curves["knee"].derivative(at)[0]])
        return f * slope + NULLSPACE_GAIN * (star - np.asarray(x, dtype=float))

    def predict_one(self, x: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Evaluate the healthy pi at one leg state: the left leg on a tick's first call, the right on its second.

        Raises
        ------
        InputError
            Without an attached patient, or on a third call within one tick.
        """
        if self.patient is None:
            raise InputError("oracle reference: attach a patient first")
        now = self.patient.time
        if now != self._time:
            self._time, self._next_leg = now, 0
        leg = self._next_leg
        if leg > 1:
            raise InputError("oracle reference: more than two legs asked for in one tick")
        self._next_leg += 1
        pi = self.healthy_pi(leg, x)
        if out is None:
            return pi
        out[:] = pi
        return out
