"""What ``exoctrl learn`` stores beside the learned policy.

Where the data came from, the normative curves of the training subjects, and the calibration of the
abnormality score.

**Score** (``RULES["combined"]``, the default): with a = APD / APD_threshold, g = GPS / GPS_threshold and
s = GPS_shape / GPS_shape_threshold (the GPS of offset-free curves), ``score = max(sqrt(a * g), s)``; a group
is abnormal when ``score > 1``. APD (Eq. 9) sees the nullspace motion the task leaves free and GPS (Baker et
al. 2009) the joint curves against speed-matched norms: their geometric mean needs both raised, so a healthy
person unusual in one of them (states the reference never saw, a static offset) is not flagged on that
alone; the shape term catches a changed curve shape (a stiff knee) that static offsets between healthy
people hide from GPS. The other rules stay selectable (``exoctrl learn --score-rule``). Why this one:
README, "Abnormality score", with the measurement (``exoctrl bench assessment``) that chose it.

**Thresholds** (documented, not fitted to any test): ``10 ** (mean + 2 * max(std, 0.15))`` of the log10 values
of the training subjects' *leave-one-subject-out* APD (Step 2 refitted without them) and GPS (against the
normative curves of the other subjects), i.e. two standard deviations above the healthy geometric mean and
at least a factor 2. Leave-one-out values are what a new healthy person gets, so the thresholds are not
optimistic. ``exoctrl assess --threshold`` overrides the score threshold (1).
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from exoctrl.errors import InputError
from exoctrl.gait.dataset import GaitArrays
from exoctrl.gait.indices import NormativeEntry, NormativeSet
from exoctrl.gait.pipeline import LoadResult

if TYPE_CHECKING:
    from exoctrl.learning import ReferencePolicy

MIN_LOG_STD = 0.15
# Each rule maps the normalised (APD, GPS, offset-free GPS) ratios to one score; > 1 is abnormal.
RULES = {
    "combined": lambda a, g, s: max(math.sqrt(a * g), s),
    "geometric": lambda a, g, s: math.sqrt(a * g),
    "geometric-shape": lambda a, g, s: math.sqrt(a * s),
    "max": lambda a, g, s: max(a, g),
    "apd": lambda a, g, s: a,
    "gps": lambda a, g, s: g,
    "gps-shape": lambda a, g, s: s,
}
DEFAULT_RULE = "combined"
DEFAULT_ACTIONS = "phase"
STEP2_POLICIES = ("pooled", "per-phase")  # Step 2's form: Eq. 7 pooled over the phases, or one pi_k per phase


def training_metadata(
    args: argparse.Namespace, loaded: LoadResult, arrays: GaitArrays, phases: tuple[float, ...]
) -> dict:
    """Describe the training data as ``exoctrl learn`` stores it in the reference's metadata.

    Parameters
    ----------
    args : argparse.Namespace
        The command's arguments (reading and preprocessing options).
    loaded : LoadResult
    arrays : GaitArrays
    phases : tuple of float

    Returns
    -------
    dict
        Files read and failed, subjects, cycles, phase boundaries, preprocessing and leg chains.
    """
    return {
        "created_by": "exoctrl learn",
        "units": {"x": "rad", "u": "rad/s"},
        "files": loaded.files_read,
        "files_failed": loaded.failures,
        "subjects": arrays.subject_names,
        "n_cycles": arrays.n_cycles,
        "phase_boundaries": list(phases),
        "preprocessing": {
            "cutoff_hz": args.cutoff,
            "partial_cycles": args.partial_cycles,
            "samples_per_cycle": args.samples_per_cycle,
            "velocity": "central differences",
            "knee": args.knee,
            "units_csv": args.units,
        },
        "leg_chains": {
            f"{t['subject']}/{t['trial']}": {**t["leg_chain"], "source": t["leg_chain_source"]} for t in arrays.trials
        },
    }


def threshold_from(values: list[float]) -> float:
    """``10 ** (mean + 2 * max(std, MIN_LOG_STD))`` of the log10 values (see the module doc).

    Parameters
    ----------
    values : list of float

    Returns
    -------
    float
    """
    logs = np.log10(np.maximum(np.asarray(values, dtype=float), 1e-12))
    return float(10 ** (logs.mean() + 2 * max(float(logs.std()), MIN_LOG_STD)))


def training_apds(reference: object) -> dict[str, float]:
    """In-sample APD (Eq. 9) of each training subject over all its phases.

    From Algorithm 1's per-group nullspace errors (``training_summary["groups"]``: samples and RMS of
    ``|u_ns_hat - N_hat pi_ref|``).

    Parameters
    ----------
    reference : ReferencePolicy

    Returns
    -------
    dict of str to float
    """
    sums: dict[str, list[float]] = {}
    for g in reference.training_summary["groups"]:  # type: ignore[attr-defined]
        acc = sums.setdefault(str(g["subject"]), [0.0, 0.0])
        acc[0] += g["n_samples"] * g["nullspace_error_rms"] ** 2
        acc[1] += g["n_samples"]
    return {s: total / (n * reference.variance) for s, (total, n) in sums.items()}  # type: ignore[attr-defined]


def calibrate_threshold(reference: object) -> dict:
    """Calibrate the APD threshold alone, from the training subjects' in-sample APDs.

    For APD-only uses such as the simulated cohort of ``exoctrl reproduce``.

    Parameters
    ----------
    reference : ReferencePolicy

    Returns
    -------
    dict
        ``apd_threshold``, ``training_apd``, ``threshold_rule``.
    """
    apds = training_apds(reference)
    return {
        "apd_threshold": threshold_from(list(apds.values())),
        "training_apd": apds,
        "threshold_rule": "10**(mean + 2*max(std, 0.15)) of log10 in-sample APD of the training subjects",
    }


def normative_from(arrays: GaitArrays, group_by: str = "condition", source: str = "training subjects") -> NormativeSet:
    """Normative curves of the training subjects.

    Parameters
    ----------
    arrays : GaitArrays
    group_by : str, default "condition"
    source : str, default "training subjects"

    Returns
    -------
    NormativeSet
        One entry per training (subject, condition): the mean of both sides' mean curves.
    """
    from exoctrl.gait.assessment import _mean_meta, groups, side_curves

    entries = []
    for subject, label, mask in groups(arrays, group_by):
        curves = list(side_curves(arrays, mask).values())
        with np.errstate(invalid="ignore"):
            curve = np.nanmean(np.array(curves), axis=0) if len(curves) > 1 else curves[0]
        entries.append(
            NormativeEntry(f"{subject}/{label}" if label else subject, curve, _mean_meta(arrays, mask, "cadence"))
        )
    return NormativeSet(entries, source)


def loo_gps(
    arrays: GaitArrays, normative: NormativeSet, group_by: str = "condition"
) -> tuple[dict[str, float], dict[str, float]]:
    """GPS and offset-free GPS of each training group against the other subjects' normative curves, speed-matched.

    Parameters
    ----------
    arrays : GaitArrays
    normative : NormativeSet
    group_by : str, default "condition"

    Returns
    -------
    gps, gps_shape : dict of str to float
        Keyed ``subject`` or ``subject/label``.
    """
    from exoctrl.gait.assessment import _mean_meta, clinical_indices, groups, side_curves

    gps, shape = {}, {}
    for subject, label, mask in groups(arrays, group_by):
        if len({e.label.split("/")[0] for e in normative.entries} - {subject}) == 0:
            continue
        norm = normative.matched(_mean_meta(arrays, mask, "cadence"), exclude=subject)
        ind = clinical_indices(side_curves(arrays, mask), norm)
        key = f"{subject}/{label}" if label else subject
        if ind.gps is not None and np.isfinite(ind.gps):
            gps[key] = ind.gps
        if ind.gps_shape is not None and np.isfinite(ind.gps_shape):
            shape[key] = ind.gps_shape
    return gps, shape


def calibrate(reference: object, arrays: GaitArrays, rule: str = DEFAULT_RULE) -> dict:
    """Compute the ``normative`` and ``score`` metadata of a reference learned on ``arrays`` (module doc).

    Parameters
    ----------
    reference : ReferencePolicy
    arrays : GaitArrays
        Its training data.
    rule : str, default DEFAULT_RULE
        A key of ``RULES``; with a single subject (no leave-one-out GPS) it falls back to ``apd``.

    Returns
    -------
    dict
        ``apd_threshold``, ``normative`` and ``score``.

    Raises
    ------
    InputError
        For an unknown ``rule``.
    """
    if rule not in RULES:
        raise InputError(f"--score-rule {rule!r}: use one of {', '.join(RULES)}")
    normative = normative_from(arrays)
    apds = reference.training_summary.get("loo_apd") or training_apds(reference)  # type: ignore[attr-defined]
    gps, shape = loo_gps(arrays, normative)
    kind = "leave-one-subject-out" if reference.training_summary.get("loo_apd") else "in-sample"  # type: ignore
    apd_threshold = threshold_from(list(apds.values()))
    gps_threshold = threshold_from(list(gps.values())) if len(gps) >= 2 else None
    shape_threshold = threshold_from(list(shape.values())) if len(shape) >= 2 else None
    if (gps_threshold is None or shape_threshold is None) and rule != "apd":
        rule = "apd"  # one subject: no leave-one-out GPS to calibrate against
    return {
        "apd_threshold": apd_threshold,
        "normative": normative.to_state(),
        "score": {
            "rule": rule,
            "apd_threshold": apd_threshold,
            "gps_threshold": gps_threshold,
            "gps_shape_threshold": shape_threshold,
            "threshold": 1.0,
            "training_apd": apds,
            "training_gps": gps,
            "training_gps_shape": shape,
            "calibration": kind,
            "threshold_rule": "10**(mean + 2*max(std, 0.15)) of log10 leave-one-subject-out values",
        },
    }


def learn_from_arrays(
    arrays: GaitArrays,
    *,
    constraints: str = "kinematic",
    rule: str = DEFAULT_RULE,
    actions: str = DEFAULT_ACTIONS,
    phases: tuple[float, ...] | None = None,
    n_basis: int | str = "auto",
    random_state: int = 0,
    metadata: dict | None = None,
    policy: str = "pooled",
) -> ReferencePolicy:
    """Learn a reference from read data, as ``exoctrl learn`` does after reading.

    Algorithm 1 with the chosen constraint source and leave-one-subject-out APDs on the chosen actions, then
    the normative curves and the score calibration in the metadata.

    Parameters
    ----------
    arrays : GaitArrays
    constraints : {"learned", "kinematic", "auto"}, default "kinematic"
    rule : str, default DEFAULT_RULE
        The score rule (``RULES``).
    actions : {"velocity", "phase"}, default DEFAULT_ACTIONS
        See ``GaitArrays.actions``.
    phases : tuple of float, optional
        Phase boundaries (default: the reference's).
    n_basis : int or "auto", default "auto"
    random_state : int, default 0
    metadata : dict, optional
        Stored beside the calibration.
    policy : {"pooled", "per-phase"}, default "pooled"
        Step 2's form (``learn_reference``'s ``policy_per_phase``).

    Returns
    -------
    ReferencePolicy

    Raises
    ------
    InputError
        For an unknown ``rule`` or what Algorithm 1 refuses.
    """
    from exoctrl.learning import learn_reference
    from exoctrl.learning.reference import DEFAULT_PHASE_BOUNDARIES

    if rule not in RULES:
        raise InputError(f"--score-rule {rule!r}: use one of {', '.join(RULES)}")
    if policy not in STEP2_POLICIES:
        raise InputError(f"--policy {policy!r}: use one of {', '.join(STEP2_POLICIES)}")
    meta = {**(metadata or {}), "actions": actions}
    if actions == "phase":
        meta["units"] = {"x": "rad", "u": "rad per cycle (u x stride time)"}
    reference = learn_reference(
        arrays.X,
        arrays.actions(actions),
        arrays.named_groups,
        phase_boundaries=phases or DEFAULT_PHASE_BOUNDARIES,
        n_basis=n_basis,
        random_state=random_state,
        metadata=meta,
        constraints=constraints,
        leave_one_out=True,
        fractions=arrays.fraction,
        task_rows=None if constraints == "learned" else arrays.task_rows(),
        policy_per_phase=policy == "per-phase",
    )
    reference.metadata.update(calibrate(reference, arrays, rule))
    return reference


def learn_sound_side(
    time: np.ndarray,
    hip: np.ndarray,
    knee: np.ndarray,
    heel_strikes: np.ndarray,
    *,
    side: str,
    cadence: float,
    thigh_length: float,
    shank_length: float,
    phases: tuple[float, ...] | None = None,
    random_state: int = 0,
    subject: str = "patient",
) -> ReferencePolicy:
    """Learn a personal reference from the patient's sound leg in one walk (Algorithm 1 on one person).

    A population reference carries its training subjects' way of walking, and the nullspace controller would
    correct a patient towards it (README "Findings": style). With one leg impaired, the other leg's nullspace
    motion is the patient's own healthy characteristic; pi is one policy of a leg's state, so the one learnt
    from the sound leg applies to the impaired one. The walk is what the device records in its unassisted
    calibration walk: joint angles ``hip``, ``knee`` (rad, flexion positive) at ``time`` (s), the sound leg's
    ``heel_strikes`` (s, its foot switch), the commanded ``cadence`` (steps/min) and the device's leg model
    (``thigh_length``, ``shank_length``, m: the kinematic constraints). ``side`` is the sound leg, ``"left"``
    or ``"right"``. The band and the score thresholds come from this one person in sample (no other subject
    to leave out).
    """
    from exoctrl.gait.dataset import build_arrays
    from exoctrl.gait.model import GaitTrial
    from exoctrl.gait.phases import DEFAULT_PHASES
    from exoctrl.gait.preprocess import PreprocessConfig, prepare_trial

    if side not in ("left", "right"):
        raise InputError(f"side {side!r}: use left or right")
    suffix = side[0]
    trial = GaitTrial(
        subject=subject,
        trial="sound-side",
        time=time,
        angles={f"hip_{suffix}": hip, f"knee_{suffix}": knee},
        heel_strikes={side: np.asarray(heel_strikes, dtype=float)},
        condition="normal",
        cadence=cadence,
        leg_length=thigh_length + shank_length,
        thigh_length=thigh_length,
        shank_length=shank_length,
        source=f"{side} leg of the calibration walk",
        event_source="foot switch",
    )
    phases = phases or DEFAULT_PHASES
    arrays = build_arrays([prepare_trial(trial, PreprocessConfig(phase_boundaries=phases))])
    return learn_from_arrays(
        arrays,
        constraints="kinematic",
        phases=phases,
        random_state=random_state,
        metadata={"created_by": "learn_sound_side", "subjects": [subject], "sound_side": side},
    )


@dataclass
class ScoreRule:
    """A reference's abnormality score, its threshold and normative curves.

    Attributes
    ----------
    rule : str
        A key of ``RULES``.
    apd_threshold, gps_threshold, shape_threshold : float or None
        The normalisers of APD, GPS and offset-free GPS.
    threshold : float or None
        Score above which a group is abnormal (1; None without an APD threshold).
    normative : NormativeSet or None
    """

    rule: str
    apd_threshold: float | None
    gps_threshold: float | None
    shape_threshold: float | None
    threshold: float | None
    normative: NormativeSet | None

    @classmethod
    def of(cls, reference: object) -> ScoreRule:
        """Read the score rule stored in a reference's metadata.

        Parameters
        ----------
        reference : ReferencePolicy

        Returns
        -------
        ScoreRule
            An older reference without a score gets the APD against its calibrated APD threshold.
        """
        meta = reference.metadata  # type: ignore[attr-defined]
        score = meta.get("score")
        normative = NormativeSet.from_state(meta["normative"], "reference") if meta.get("normative") else None
        if score is None:  # an older reference: APD against its calibrated APD threshold only
            apd_thr = meta.get("apd_threshold")
            return cls("apd", apd_thr, None, None, None if apd_thr is None else 1.0, normative)
        return cls(
            score["rule"],
            score["apd_threshold"],
            score.get("gps_threshold"),
            score.get("gps_shape_threshold"),
            score["threshold"],
            normative,
        )

    def score(self, apd: float, gps: float | None, gps_shape: float | None = None) -> float | None:
        """Compute the abnormality score of one group.

        Parameters
        ----------
        apd : float
        gps, gps_shape : float or None
            deg.

        Returns
        -------
        float or None
            ``RULES[rule]`` of the normalised values; the normalised APD alone when the rule is ``apd`` or a GPS or
            its threshold is missing; None without an APD threshold.
        """
        if self.apd_threshold is None:
            return None
        a = apd / self.apd_threshold
        if self.rule == "apd" or None in (gps, gps_shape, self.gps_threshold, self.shape_threshold):
            return a
        return float(RULES[self.rule](a, gps / self.gps_threshold, gps_shape / self.shape_threshold))
