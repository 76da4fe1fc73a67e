"""Algorithm 2 per subject (and per condition or trial label) on prepared gait data.

Computed: APD (Eq. 9) overall and per phase, the constraint angles theta_k (Eq. 8, or the kinematic rows'
mean), the paper's baselines (Section V-B5, joint-space difference of direct policy learning), the clinical
kinematic indices (GVS per joint and side, GPS, against speed-matched normative curves), the fraction of states
outside the reference's training support, the abnormality ``score`` and a verdict (see
``exoctrl.gait.training`` for how the score and its threshold are defined).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from exoctrl.errors import InputError
from exoctrl.gait.dataset import GaitArrays
from exoctrl.gait.indices import (
    INDEX_JOINTS,
    NormativeCurves,
    NormativeSet,
    cycle_curves,
    gait_profile_score,
    mean_curve,
    partial_gvs,
)
from exoctrl.progress import progress

GROUP_BY = ("condition", "trial", "subject")


@dataclass
class GroupResult:
    """The assessment of one group (subject, and condition or trial label), as ``assess`` returns it.

    Attributes
    ----------
    subject : str
    condition : str or None
        The group's label (condition, or condition/trial), None when grouped per subject or unlabelled.
    apd : float
        Eq. 9 over the group's samples.
    apd_per_phase : list of float or None
        Eq. 9 per phase (None where the group has no samples).
    theta : list of float or None
        Constraint angle per phase, rad (Eq. 8, or the mean of the kinematic rows).
    baselines : dict of str to float
        Joint-space difference to each of the reference's direct-policy baselines (Section V-B5).
    abnormal : bool or None
        ``score > threshold``; None when there is no score or threshold.
    n_samples : int
    score, threshold : float or None
        The abnormality score and the limit it was compared with (``exoctrl.gait.training``).
    gps, gps_shape : float or None
        Gait profile score over the available GVS, and of the offset-free curves, deg.
    gvs : dict of str to float or None
        GVS per joint and side (``hip_l``, ``knee_l``, ``hip_r``, ``knee_r``), deg.
    out_of_support, apd_in_support : float or None
        See ``APDResult``.
    apd_per_side : dict of str to float or None
        Eq. 9 over each side's samples (``l``, ``r``).
    constraints : list of str or None
        The constraint route used per phase.
    evidence : dict
        What the result rests on: ``samples``, ``cycles``, ``cycle_coverage``, ``phases_missing``.
    curves : dict of str to ndarray
        Mean (hip, knee) curve per side, (101, 2) rad.
    normative : NormativeCurves or None
        The speed-matched curves the GVS were scored against.
    speed, cadence : float or None
        Mean over the group's trials (m/s, steps/min).
    state : str or None
        The trials' condition label (normal / abnormal / ...) when they share one, whatever the grouping.
    mask : ndarray of bool
        The group's samples in the assessed ``GaitArrays``.
    details : APDResult
        Algorithm 2's full result.
    """

    subject: str
    condition: str | None
    apd: float
    apd_per_phase: list[float | None]
    theta: list[float | None]
    baselines: dict[str, float]
    abnormal: bool | None
    n_samples: int
    score: float | None = None
    threshold: float | None = None
    gps: float | None = None
    gps_shape: float | None = None
    gvs: dict[str, float | None] = field(default_factory=dict)
    out_of_support: float | None = None
    apd_in_support: float | None = None
    apd_per_side: dict[str, float | None] = field(default_factory=dict)
    constraints: list[str | None] = field(default_factory=list)
    evidence: dict = field(default_factory=dict)
    curves: dict = field(default_factory=dict, repr=False)
    normative: object = field(default=None, repr=False)
    speed: float | None = None
    cadence: float | None = None
    state: str | None = None  # the trials' condition label (normal / abnormal / ...), whatever the grouping
    mask: np.ndarray = field(default=None, repr=False)  # type: ignore[assignment]
    details: object = field(default=None, repr=False)

    def to_json(self) -> dict:
        """Return the result as ``exoctrl assess --json`` prints it.

        Returns
        -------
        dict
            Exactly the keys of ``exoctrl assess --json`` (no curves, mask or details).
        """
        return {
            "subject": self.subject,
            "condition": self.condition,
            "apd": self.apd,
            "apd_per_phase": self.apd_per_phase,
            "theta": self.theta,
            "baselines": self.baselines,
            "score": self.score,
            "threshold": self.threshold,
            "gps": self.gps,
            "gps_shape": self.gps_shape,
            "gvs": self.gvs,
            "out_of_support": self.out_of_support,
            "apd_in_support": self.apd_in_support,
            "apd_per_side": self.apd_per_side,
            "constraints": self.constraints,
            "evidence": self.evidence,
            "abnormal": self.abnormal,
        }


def _label(info: dict, group_by: str) -> str | None:
    if group_by == "subject":
        return None
    if group_by == "trial":
        return f"{info['condition']}/{info['trial']}" if info["condition"] else info["trial"]
    return info["condition"]


def groups(arrays: GaitArrays, group_by: str = "condition") -> list[tuple[str, str | None, np.ndarray]]:
    """Split the samples into the groups to assess, in order of appearance.

    Parameters
    ----------
    arrays : GaitArrays
    group_by : {"condition", "trial", "subject"}, default "condition"
        ``condition``: per subject and condition label (None when unlabelled); ``trial``: per subject and trial;
        ``subject``: per subject.

    Returns
    -------
    list of (str, str or None, ndarray of bool)
        (subject, label, sample mask), for the groups that have samples.

    Raises
    ------
    InputError
        For an unknown ``group_by``.
    """
    if group_by not in GROUP_BY:
        raise InputError(f"--group-by {group_by!r}: use one of {', '.join(GROUP_BY)}")
    keys: dict[tuple[str, str | None], list[int]] = {}
    for t_index, info in enumerate(arrays.trials):
        keys.setdefault((info["subject"], _label(info, group_by)), []).append(t_index)
    masks = [(subject, label, np.isin(arrays.trial, idx)) for (subject, label), idx in keys.items()]
    # GaitArrays.select keeps the whole trial table: a group whose trials were all selected away is no group
    return [(subject, label, mask) for subject, label, mask in masks if mask.any()]


def _mean_meta(arrays: GaitArrays, mask: np.ndarray, key: str) -> float | None:
    values = [arrays.trials[t][key] for t in np.unique(arrays.trial[mask]) if arrays.trials[t][key] is not None]
    return float(np.mean(values)) if values else None


def _sources(arrays: GaitArrays, mask: np.ndarray) -> str:
    files = list(dict.fromkeys(arrays.trials[t]["source"] for t in np.unique(arrays.trial[mask])))
    return ", ".join(files[:2]) + (f" and {len(files) - 2} more" if len(files) > 2 else "")


def _common_condition(arrays: GaitArrays, mask: np.ndarray) -> str | None:
    labels = {arrays.trials[t]["condition"] for t in np.unique(arrays.trial[mask])}
    return labels.pop() if len(labels) == 1 else None


def side_curves(arrays: GaitArrays, mask: np.ndarray) -> dict[str, np.ndarray]:
    """Mean (hip, knee) curve per side over a group's cycles.

    Parameters
    ----------
    arrays : GaitArrays
    mask : ndarray of bool
        The group's samples.

    Returns
    -------
    dict of str to ndarray
        ``l`` and/or ``r``: (101, 2) rad over 0..100 % of the cycle, NaN where no cycle covers.
    """
    out = {}
    for side, name in ((0, "l"), (1, "r")):
        m = mask & (arrays.side == side)
        if m.any():
            out[name] = mean_curve(cycle_curves(arrays.fraction[m], arrays.X[m], arrays.cycle[m]))
    return out


@dataclass
class ClinicalIndices:
    """The clinical kinematic indices of one group.

    Attributes
    ----------
    gvs : dict of str to float or None
        GVS (deg) keyed hip_l, knee_l, hip_r, knee_r (None for a side without data).
    gps : float or None
        The GPS over the available GVS.
    gps_shape : float or None
        The GPS of the offset-free curves (see ``partial_gvs``).
    coverage : float
        The cycle coverage the scores rest on (mean over sides, 0..1).
    """

    gvs: dict[str, float | None]
    gps: float | None
    gps_shape: float | None
    coverage: float


def clinical_indices(curves: dict[str, np.ndarray], normative: NormativeCurves) -> ClinicalIndices:
    """GVS, GPS and coverage of a group's mean curves against normative ones.

    Parameters
    ----------
    curves : dict of str to ndarray
        Mean (hip, knee) curve per side, (101, 2) rad (``side_curves``).
    normative : NormativeCurves
        The normative mean to score against.

    Returns
    -------
    ClinicalIndices
    """
    gvs: dict[str, float | None] = {f"{j}_{s}": None for s in ("l", "r") for j in INDEX_JOINTS}
    shape, coverage = [], []
    for side, curve in curves.items():
        values, offset_free, cov = partial_gvs(curve, normative.mean)
        coverage.append(cov)
        for j, v, w in zip(INDEX_JOINTS, values, offset_free):
            gvs[f"{j}_{side}"] = None if not np.isfinite(v) else float(v)
            if np.isfinite(w):
                shape.append(float(w))
    present = [v for v in gvs.values() if v is not None]
    return ClinicalIndices(
        gvs,
        gait_profile_score(present) if present else None,
        gait_profile_score(shape) if shape else None,
        float(np.mean(coverage)) if coverage else 0.0,
    )


def assess(
    arrays: GaitArrays,
    reference: object,
    *,
    threshold: float | None = None,
    group_by: str = "condition",
    n_basis: int | str = "auto",
    random_state: int = 0,
    quiet: bool = True,
    constraints: str = "kinematic",
    normative: NormativeSet | None = None,
    on_error: Callable[[str], None] | None = None,
    offsets: str = "keep",
) -> list[GroupResult]:
    """Algorithm 2 and the clinical indices for each group of ``arrays``.

    Parameters
    ----------
    arrays : GaitArrays
        Gait data prepared with the reference's phase boundaries.
    reference : ReferencePolicy
        From ``exoctrl learn`` (``exoctrl.gait.training``).
    threshold : float, optional
        Overrides the reference's score threshold (score > threshold: abnormal).
    group_by : {"condition", "trial", "subject"}, default "condition"
        See :func:`groups`.
    n_basis : int or "auto", default "auto"
        Step 1's number of basis functions per phase (``auto``: held-out choice).
    random_state : int, default 0
    constraints : {"learned", "kinematic", "auto"}, default "kinematic"
        learned (the paper), kinematic (each sample's task row from its trial's leg chain) or auto.
    normative : NormativeSet, optional
        The curves to score GVS/GPS against (default: those stored by ``exoctrl learn``).
    quiet : bool, default True
        No progress bar.
    on_error : callable, optional
        ``on_error(message)`` for a group that cannot be assessed, which is then left out; without it such a
        group raises.
    offsets : {"keep", "align"}, default "keep"
        ``align``: before Algorithm 2 and the baselines, each recorded leg's angles are moved by their static offset
        from the reference's training mean curve (:meth:`GaitArrays.offsets_aligned`), for sensors whose offsets
        were not zeroed (IMU angles without a standing calibration). A constant offset of the posture is then no
        longer scored. GVS and GPS keep the recorded angles (``gps_shape`` is their offset-free form).

    Returns
    -------
    list of GroupResult

    Raises
    ------
    InputError
        For a group that cannot be assessed (naming it and its files), unless ``on_error`` is given; for an
        unknown ``offsets``, or ``align`` with a reference that has no training mean curve (learnt before it was
        stored).

    Warns
    -----
    UserWarning
        When phases or cycle parts have no samples, saying what the result rests on; Algorithm 2's warnings are
        passed on with the group named.
    """
    from exoctrl.gait.training import ScoreRule
    from exoctrl.learning import approximate_policy_difference

    n_phases = len(reference.phase_boundaries)  # type: ignore[attr-defined]
    recorded = arrays  # the clinical indices are of the recorded angles
    if offsets == "align":
        target = (getattr(reference, "training_summary", None) or {}).get("state_curve")
        if target is None:
            raise InputError(
                "offsets 'align': the reference has no training mean curve (learnt before exoctrl stored it); "
                "learn it again, or keep the offsets"
            )
        arrays = arrays.offsets_aligned(target)  # an empty bin is None in the file: NaN as floats
    elif offsets != "keep":
        raise InputError(f"offsets {offsets!r}: use keep or align")
    rule = ScoreRule.of(reference)
    if normative is None:
        normative = rule.normative
    rows = arrays.task_rows() if constraints != "learned" else None
    actions = arrays.actions(reference.metadata.get("actions", "velocity"))  # type: ignore[attr-defined]
    out = []
    todo = groups(arrays, group_by)
    for subject, label, mask in progress(todo, total=len(todo), desc="assessing", quiet=quiet):
        X, U, phase = arrays.X[mask], actions[mask], arrays.phase[mask]
        where = f"subject {subject!r}" + (f" {label!r}" if label else "")
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                res = approximate_policy_difference(
                    X,
                    U,
                    phase,
                    reference,
                    return_details=True,
                    n_basis=n_basis,
                    random_state=random_state,
                    constraints=constraints,
                    task_rows=None if rows is None else rows[mask],
                )
            for w in caught:  # the learning core names the phase; add the group
                warnings.warn(f"{where}: {w.message}", w.category, stacklevel=2)
        except ValueError as exc:
            error = InputError(f"{where} ({_sources(arrays, mask)}): {exc}")
            if on_error is None:
                raise error from None
            on_error(str(error))
            continue
        baselines = {
            name: float(model.difference(X, U))  # type: ignore[attr-defined]
            for name, model in reference.baselines.items()
        }  # type: ignore[attr-defined]
        side = arrays.side[mask]
        per_side = {
            name: (
                float(res.sample_errors[side == i].mean() / reference.variance)  # type: ignore
                if np.any(side == i)
                else None
            )
            for i, name in ((0, "l"), (1, "r"))
        }
        cadence = _mean_meta(arrays, mask, "cadence")
        curves = side_curves(recorded, mask)
        norm = None if normative is None else normative.matched(cadence)
        ind = clinical_indices(curves, norm) if norm is not None else ClinicalIndices({}, None, None, 0.0)
        gvs, gps, coverage = ind.gvs, ind.gps, ind.coverage
        n_cycles = int(len(np.unique(arrays.cycle[mask])))
        missing = [k for k in range(n_phases) if res.n_samples[k] == 0]
        evidence = {
            "samples": int(mask.sum()),
            "cycles": n_cycles,
            "cycle_coverage": round(coverage, 3),
            "phases_missing": missing,
        }
        if n_cycles < 2 or coverage < 0.95 or missing:
            warnings.warn(
                f"{where}: the result rests on little evidence: {int(mask.sum())} samples, {n_cycles} "
                f"(part-)cycle(s), {coverage:.0%} of the cycle covered"
                + (f", no samples in phase(s) {missing}" if missing else ""),
                UserWarning,
                stacklevel=2,
            )
        score = rule.score(float(res.apd), gps, ind.gps_shape)
        limit = rule.threshold if threshold is None else float(threshold)
        out.append(
            GroupResult(
                subject=subject,
                condition=label,
                apd=float(res.apd),
                apd_per_phase=res.per_phase,
                theta=res.theta,
                baselines=baselines,
                abnormal=None if score is None or limit is None else bool(score > limit),
                n_samples=int(mask.sum()),
                score=score,
                threshold=limit,
                gps=gps,
                gps_shape=ind.gps_shape,
                gvs=gvs,
                out_of_support=res.out_of_support,
                apd_in_support=res.apd_in_support,
                apd_per_side=per_side,
                constraints=res.constraints,
                evidence=evidence,
                curves=curves,
                normative=norm,
                speed=_mean_meta(arrays, mask, "speed"),
                cadence=cadence,
                state=_common_condition(arrays, mask),
                mask=mask,
                details=res,
            )
        )
    return out
