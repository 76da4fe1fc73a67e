"""Algorithm 2 per subject (and per condition or trial label) on prepared gait data: APD (Eq. 9) overall and per
phase, the estimated constraint angles theta_k (Eq. 8), the paper's baselines (Section V-B5, joint-space
difference of direct policy learning) and a verdict against a threshold."""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from exoctrl.errors import InputError
from exoctrl.gait.dataset import GaitArrays
from exoctrl.progress import progress

GROUP_BY = ("condition", "trial", "subject")


@dataclass
class GroupResult:
    subject: str
    condition: str | None
    apd: float
    apd_per_phase: list[float]
    theta: list[float]
    baselines: dict[str, float]
    abnormal: bool | None
    n_samples: int
    speed: float | None = None
    cadence: float | None = None
    state: str | None = None  # the trials' condition label (normal / abnormal / ...), whatever the grouping
    mask: np.ndarray = field(default=None, repr=False)  # type: ignore[assignment]
    details: object = field(default=None, repr=False)

    def to_json(self) -> dict:
        """Exactly the keys of ``exoctrl assess --json``."""
        return {"subject": self.subject, "condition": self.condition, "apd": self.apd,
                "apd_per_phase": self.apd_per_phase, "theta": self.theta, "baselines": self.baselines,
                "abnormal": self.abnormal}


def _label(info: dict, group_by: str) -> str | None:
    if group_by == "subject":
        return None
    if group_by == "trial":
        return f"{info['condition']}/{info['trial']}" if info["condition"] else info["trial"]
    return info["condition"]


def groups(arrays: GaitArrays, group_by: str = "condition") -> list[tuple[str, str | None, np.ndarray]]:
    """(subject, label, sample mask) in order of appearance. ``condition``: per subject and condition label
    (None when unlabelled); ``trial``: per subject and trial; ``subject``: per subject."""
    if group_by not in GROUP_BY:
        raise InputError(f"--group-by {group_by!r}: use one of {', '.join(GROUP_BY)}")
    keys: dict[tuple[str, str | None], list[int]] = {}
    for t_index, info in enumerate(arrays.trials):
        keys.setdefault((info["subject"], _label(info, group_by)), []).append(t_index)
    return [(subject, label, np.isin(arrays.trial, idx)) for (subject, label), idx in keys.items()]


def _mean_meta(arrays: GaitArrays, mask: np.ndarray, key: str) -> float | None:
    values = [arrays.trials[t][key] for t in np.unique(arrays.trial[mask]) if arrays.trials[t][key] is not None]
    return float(np.mean(values)) if values else None


def _sources(arrays: GaitArrays, mask: np.ndarray) -> str:
    files = list(dict.fromkeys(arrays.trials[t]["source"] for t in np.unique(arrays.trial[mask])))
    return ", ".join(files[:2]) + (f" and {len(files) - 2} more" if len(files) > 2 else "")


def _common_condition(arrays: GaitArrays, mask: np.ndarray) -> str | None:
    labels = {arrays.trials[t]["condition"] for t in np.unique(arrays.trial[mask])}
    return labels.pop() if len(labels) == 1 else None


def assess(arrays: GaitArrays, reference: object, *, threshold: float | None, group_by: str = "condition",
           n_basis: int | str = "auto", random_state: int = 0, quiet: bool = True,
           on_error: Callable[[str], None] | None = None) -> list[GroupResult]:
    """Algorithm 2 for each group of ``arrays`` (prepared with the reference's phase boundaries); ``n_basis``
    is Step 1's per phase (``"auto"``: held-out choice). A progress bar unless ``quiet``. A group that cannot
    be assessed (a phase without samples, too few samples for the basis) raises :class:`InputError`, or, with
    ``on_error``, is reported through it and left out."""
    from exoctrl.learning import approximate_policy_difference

    n_phases = len(reference.phase_boundaries)  # type: ignore[attr-defined]
    out = []
    todo = groups(arrays, group_by)
    for subject, label, mask in progress(todo, total=len(todo), desc="assessing", quiet=quiet):
        X, U, phase = arrays.X[mask], arrays.U[mask], arrays.phase[mask]
        where = f"subject {subject!r}" + (f" {label!r}" if label else "")
        try:
            missing = [k for k in range(n_phases) if not np.any(phase == k)]
            if missing:
                raise InputError(f"no samples in phase(s) {missing}; Algorithm 2 needs every phase")
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                res = approximate_policy_difference(X, U, phase, reference, return_details=True,
                                                    n_basis=n_basis, random_state=random_state)
            for w in caught:  # the learning core names the phase; add the group
                warnings.warn(f"{where}: {w.message}", w.category, stacklevel=2)
        except ValueError as exc:
            error = InputError(f"{where} ({_sources(arrays, mask)}): {exc}")
            if on_error is None:
                raise error from None
            on_error(str(error))
            continue
        baselines = {name: float(model.difference(X, U))  # type: ignore[attr-defined]
                     for name, model in reference.baselines.items()}  # type: ignore[attr-defined]
        apd = float(res.apd)
        out.append(GroupResult(
            subject=subject, condition=label, apd=apd, apd_per_phase=[float(v) for v in res.per_phase],
            theta=[float(v) for v in res.theta], baselines=baselines,
            abnormal=None if threshold is None else bool(apd > threshold), n_samples=int(mask.sum()),
            speed=_mean_meta(arrays, mask, "speed"), cadence=_mean_meta(arrays, mask, "cadence"),
            state=_common_condition(arrays, mask), mask=mask, details=res))
    return out
