"""From prepared trials to the learning arrays of the seed paper (Section V-B1).

x = (hip, knee) angles (rad), u = (hip, knee) velocities (rad/s), with per-sample subject, phase k and cycle
labels.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from exoctrl.errors import InputError
from exoctrl.gait.model import GaitTrial
from exoctrl.gait.preprocess import PreparedTrial
from exoctrl.kinematics import FOOT_AXES, LegChain
from exoctrl.learning.reference import cycle_bins

DEFAULT_HEIGHT = 1.75  # m; only the thigh/shank ratio of Winter's fractions matters for the task rows


@dataclass
class GaitArrays:
    """Samples of many trials, legs pooled: the learning arrays of the seed paper (Section V-B1).

    Each leg is in its own phase: the left heel strike is 0 % for the left leg, the right heel strike for the
    right leg.

    Attributes
    ----------
    X : ndarray, shape (n, 2)
        (hip, knee) angles, rad.
    U : ndarray, shape (n, 2)
        (hip, knee) velocities, rad/s.
    subject : ndarray of int, shape (n,)
        Index into ``subject_names``.
    phase : ndarray of int, shape (n,)
        Phase k.
    cycle : ndarray of int, shape (n,)
        Global cycle id.
    trial : ndarray of int, shape (n,)
        Index into ``trials``.
    side : ndarray of int, shape (n,)
        0 left, 1 right.
    fraction : ndarray, shape (n,)
        Fraction of the cycle, 0..1.
    subject_names : list of str
    trials : list of dict
        One entry per prepared trial (``trial_info``): its subject, trial, condition, speed, cadence, source,
        leg chain, ...
    """

    X: np.ndarray
    U: np.ndarray
    subject: np.ndarray
    phase: np.ndarray
    cycle: np.ndarray
    trial: np.ndarray
    side: np.ndarray
    fraction: np.ndarray
    subject_names: list[str]
    trials: list[dict]

    @property
    def groups(self) -> np.ndarray:
        """(n, 2) integer (subject id, phase k): the ``groups`` argument of ``learn_reference``."""
        return np.column_stack([self.subject, self.phase]).astype(int)

    @property
    def named_groups(self) -> np.ndarray:
        """(n, 2) object array (subject name, phase k): the same groups with readable subject labels."""
        g = np.empty((self.n_samples, 2), dtype=object)
        g[:, 0] = np.asarray(self.subject_names, dtype=object)[self.subject]
        g[:, 1] = self.phase
        return g

    @property
    def n_samples(self) -> int:
        """Number of samples n."""
        return len(self.X)

    @property
    def n_cycles(self) -> int:
        """Number of distinct cycles."""
        return len(np.unique(self.cycle))

    def select(self, mask: np.ndarray) -> GaitArrays:
        """Select the samples where ``mask`` holds.

        Parameters
        ----------
        mask : ndarray of bool, shape (n,)

        Returns
        -------
        GaitArrays
            Labels and tables (``subject_names``, ``trials``) kept as they are.
        """
        return GaitArrays(
            self.X[mask],
            self.U[mask],
            self.subject[mask],
            self.phase[mask],
            self.cycle[mask],
            self.trial[mask],
            self.side[mask],
            self.fraction[mask],
            self.subject_names,
            self.trials,
        )

    def offsets_aligned(self, target: ArrayLike) -> GaitArrays:
        """Shift each recorded leg's angles by its static offset from ``target``: sensor offsets removed.

        Each (trial, side) is one recording of one leg, so one sensor placement. Its offset is the mean, over the
        bins of the gait cycle, of its mean angle in each bin minus ``target``'s (B equal bins of the cycle
        fraction; the bins both cover): the constant that best moves its mean curve onto the target curve, however
        unevenly its samples cover the cycle (a step window covers part of one). The angles are moved by minus that
        offset; the velocities are unchanged. This takes out static offsets that a standing calibration would have
        zeroed (IMU angles, ``nonan-gaitprint``), and with them any true constant offset of the posture (a fixed
        flexion): only the shape of the motion is left to compare.

        Parameters
        ----------
        target : array_like, shape (B, 2)
            (hip, knee) mean angle per bin of the cycle, rad (NaN: a bin without data), e.g. a reference's
            ``training_summary["state_curve"]``. One row (B = 1) is a single mean angle for the whole cycle.

        Returns
        -------
        GaitArrays
            A copy with the shifted angles; labels and tables kept.

        Raises
        ------
        InputError
            For a target of another shape or without any finite bin, or a leg that covers none of its bins.
        """
        curve = np.asarray(target, dtype=float)
        if curve.ndim != 2 or curve.shape[1] != self.X.shape[1] or not np.isfinite(curve).all(axis=1).any():
            raise InputError(
                f"offset target must be a (bins, {self.X.shape[1]}) curve of angles with a finite bin, got shape "
                f"{curve.shape}" + ("" if curve.ndim != 2 or curve.shape[1] != self.X.shape[1] else " without one")
            )
        n_bins = len(curve)
        bins = cycle_bins(self.fraction, n_bins)
        legs, leg = np.unique(np.column_stack([self.trial, self.side]), axis=0, return_inverse=True)
        leg = leg.ravel()
        sums = np.zeros((len(legs), n_bins, curve.shape[1]))
        np.add.at(sums, (leg, bins), self.X)
        counts = np.zeros((len(legs), n_bins))
        np.add.at(counts, (leg, bins), 1.0)
        both = (counts > 0) & np.isfinite(curve).all(axis=1)  # (legs, bins) covered by the leg and the target
        if not both.any(axis=1).all():
            t, side = legs[np.flatnonzero(~both.any(axis=1))[0]]
            raise InputError(
                f"trial {self.trials[t].get('source', t)!r} side {side}: covers no bin of the offset target"
            )
        diff = np.where(both[..., None], sums / np.maximum(counts, 1.0)[..., None] - np.nan_to_num(curve), 0.0)
        offset = diff.sum(axis=1) / both.sum(axis=1)[:, None]  # per leg: the mean over its covered bins
        return dataclasses.replace(self, X=self.X - offset[leg])

    def samples_per_phase(self, n_phases: int) -> list[int]:
        """Count the samples in each phase.

        Parameters
        ----------
        n_phases : int

        Returns
        -------
        list of int
        """
        return [int(np.sum(self.phase == k)) for k in range(n_phases)]

    def actions(self, kind: str = "velocity") -> np.ndarray:
        """Return the learning actions.

        Parameters
        ----------
        kind : {"velocity", "phase"}, default "velocity"
            ``velocity``: the joint velocities u (rad/s, the paper's). ``phase``: phase-normalised
            dx/d(cycle fraction) = u x stride time (rad per cycle), which takes the cadence out of the velocity
            scale (at a faster cadence the same curve is traversed faster).

        Returns
        -------
        ndarray, shape (n, 2)

        Raises
        ------
        InputError
            For an unknown ``kind``, or ``phase`` with a trial without cadence (naming it).
        """
        if kind == "velocity":
            return self.U
        if kind != "phase":
            raise InputError(f"actions {kind!r}: use velocity or phase")
        stride = np.array([120.0 / t["cadence"] if t["cadence"] else np.nan for t in self.trials])
        if self.n_samples and np.any(np.isnan(stride[self.trial])):
            bad = next(t for t in self.trials if not t["cadence"])
            raise InputError(
                f"{bad['source']}: subject {bad['subject']!r} trial {bad['trial']!r}: no cadence or "
                f"stride time for phase-normalised actions"
            )
        return self.U * stride[self.trial][:, None]

    def task_rows(self, axes: tuple[int, ...] = FOOT_AXES) -> np.ndarray:
        """Compute the unit task row a_k(x) of every sample from its trial's leg chain (``exoctrl.kinematics``).

        Parameters
        ----------
        axes : tuple of int, default FOOT_AXES
            Per phase the ankle velocity component of the task.

        Returns
        -------
        ndarray, shape (n, 2)
        """
        rows = np.zeros((self.n_samples, 2))
        for t, info in enumerate(self.trials):
            m = self.trial == t
            if m.any():
                rows[m] = LegChain(**info["leg_chain"]).task_rows(self.X[m], self.phase[m], axes)
        return rows


def leg_chain_of(trial: GaitTrial) -> tuple[LegChain, str]:
    """Return a trial's sagittal leg chain and where its lengths came from.

    Parameters
    ----------
    trial : GaitTrial

    Returns
    -------
    chain : LegChain
        ``thigh_length`` and ``shank_length`` of the data, else ``leg_length`` split by Winter's fractions (a
        C3D ``LegLength`` in mm is converted), else Winter's fractions of a 1.75 m adult (the task rows depend
        only on the thigh/shank ratio).
    source : str
        Which of the three.

    Raises
    ------
    InputError
        Naming the trial, for one segment length without the other or implausible lengths.
    """
    where = trial.source or trial.label
    try:
        if trial.thigh_length is not None or trial.shank_length is not None:
            if trial.thigh_length is None or trial.shank_length is None:
                missing = "shank_length" if trial.shank_length is None else "thigh_length"
                raise InputError(f"{missing} missing beside the other segment length")
            return LegChain(trial.thigh_length, trial.shank_length), "data (thigh_length, shank_length)"
        if trial.leg_length is not None:
            length = trial.leg_length / 1000.0 if trial.leg_length > 10 else trial.leg_length
            return LegChain.from_leg_length(length), "data (leg_length, Winter's thigh/shank split)"
    except InputError as exc:
        raise InputError(f"{where}: subject {trial.subject!r} trial {trial.trial!r}: {exc}") from None
    return LegChain.from_height(DEFAULT_HEIGHT), "anthropometric default (Winter's thigh/shank ratio)"


def trial_info(prepared: PreparedTrial) -> dict:
    """Build the table entry of one prepared trial in ``GaitArrays.trials``.

    Parameters
    ----------
    prepared : PreparedTrial

    Returns
    -------
    dict
        ``subject``, ``trial``, ``condition``, ``speed``, ``cadence`` (from the data, else from the median stride
        time between heel strikes), ``cadence_source``, ``source``, ``legs``, ``event_source``, ``notes``,
        ``leg_chain`` (thigh, shank, pelvic_tilt) and ``leg_chain_source``.
    """
    t = prepared.trial
    chain, chain_source = leg_chain_of(t)
    cadence = t.cadence
    if cadence is None:  # from the stride times between heel strikes of the same leg
        strides = np.concatenate([np.diff(leg.heel_strikes) for leg in prepared.legs]) if prepared.legs else []
        cadence = float(120.0 / np.median(strides)) if len(strides) else None
    return {
        "subject": t.subject,
        "trial": t.trial,
        "condition": t.condition,
        "speed": t.speed,
        "cadence": cadence,
        "cadence_source": "data" if t.cadence is not None else "heel strikes",
        "source": t.source,
        "legs": [leg.side for leg in prepared.legs],
        "event_source": sorted({leg.event_source for leg in prepared.legs}),
        "notes": t.notes + prepared.notes,
        "leg_chain": {"thigh": chain.thigh, "shank": chain.shank, "pelvic_tilt": chain.pelvic_tilt},
        "leg_chain_source": chain_source,
    }


def build_arrays(prepared: Iterable[PreparedTrial], subject_names: Sequence[str] | None = None) -> GaitArrays:
    """Stack the legs of prepared trials into learning arrays.

    Parameters
    ----------
    prepared : iterable of PreparedTrial
    subject_names : sequence of str, optional
        Fixes the subject numbering (default: order of first appearance; new subjects are appended).

    Returns
    -------
    GaitArrays
    """
    names = list(subject_names) if subject_names is not None else []
    parts: dict[str, list[np.ndarray]] = {
        k: [] for k in ("X", "U", "subject", "phase", "cycle", "trial", "side", "fraction")
    }
    trials = []
    next_cycle = 0
    for t_index, p in enumerate(prepared):
        trials.append(trial_info(p))
        if p.trial.subject not in names:
            names.append(p.trial.subject)
        s = names.index(p.trial.subject)
        for leg in p.legs:
            n = len(leg.time)
            local = np.unique(leg.cycle)
            ids = next_cycle + np.searchsorted(local, leg.cycle)
            next_cycle += len(local)
            parts["X"].append(leg.x)
            parts["U"].append(leg.u)
            parts["subject"].append(np.full(n, s))
            parts["phase"].append(leg.phase)
            parts["cycle"].append(ids)
            parts["trial"].append(np.full(n, t_index))
            parts["side"].append(np.full(n, 0 if leg.side == "left" else 1))
            parts["fraction"].append(leg.fraction)
    if not parts["X"]:
        empty = np.empty(0, dtype=int)
        return GaitArrays(
            np.empty((0, 2)), np.empty((0, 2)), empty, empty, empty, empty, empty, np.empty(0), names, trials
        )
    cat = {k: np.concatenate(v) for k, v in parts.items()}
    return GaitArrays(
        cat["X"],
        cat["U"],
        cat["subject"].astype(int),
        cat["phase"].astype(int),
        cat["cycle"].astype(int),
        cat["trial"].astype(int),
        cat["side"].astype(int),
        cat["fraction"],
        names,
        trials,
    )
