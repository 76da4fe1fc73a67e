"""Algorithm 2: the approximate policy difference (APD, Eq. 9) of a new subject to the reference."""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from exoctrl.errors import InputError
from exoctrl.learning._checks import as_matrix, pair, seed_sequence
from exoctrl.learning._linalg import single_threaded_blas
from exoctrl.learning.constraints import check_constraints, known_nullspace_component
from exoctrl.learning.projection import constraint_angle
from exoctrl.learning.reference import ReferencePolicy, projection_errors
from exoctrl.learning.step1 import IdentifiabilityWarning, NullspaceComponent


@dataclass
class APDResult:
    """Eq. 9 and its parts, as returned by ``approximate_policy_difference(..., return_details=True)``.

    Lists are indexed by phase k; a phase absent from the data has ``None`` in ``per_phase``, ``theta`` and
    ``projections`` and 0 in ``n_samples``.

    Attributes
    ----------
    apd : float
        ``(1 / (I sigma^2)) sum_k sum_i |u_ns_hat_ki - N_hat_k pi_ref(x_ki)|^2`` over all I samples, sigma^2 the
        reference's variance.
    per_phase : list of float or None
        The same sum over phase k divided by ``I_k sigma^2`` (so ``apd = sum_k I_k per_phase[k] / I``).
    theta : list of float or None
        The Eq. 8 constraint angle per phase, rad (2-D actions only, else None).
    projections : list of ndarray or None
        The estimated nullspace projection N_hat_k per phase, (m, m).
    n_samples : list of int
        I_k, samples per phase.
    identifiable : list of bool or None
        Step 1's diagnosis per phase (None where it did not run).
    constraints : list of str or None
        The route used per phase: ``"learned"`` or ``"kinematic"``.
    out_of_support : float or None
        Fraction of samples outside the reference's training support (None for a reference without one).
    apd_in_support : float or None
        Eq. 9 over the samples inside the support only, where pi_ref is interpolated, not extrapolated (None
        when no sample is inside).
    sample_errors : ndarray or None
        Each sample's ``|u_ns_hat - N_hat pi_ref|^2``, shape (n,), in the input order.
    """

    apd: float
    per_phase: list[float | None]
    theta: list[float | None]
    projections: list[np.ndarray | None]
    n_samples: list[int]
    identifiable: list[bool | None] = field(default_factory=list)
    constraints: list[str | None] = field(default_factory=list)
    out_of_support: float | None = None
    apd_in_support: float | None = None
    sample_errors: np.ndarray | None = field(default=None, repr=False)


def approximate_policy_difference(
    X: object,
    U: object,
    phases: object,
    reference: ReferencePolicy,
    *,
    return_details: bool = False,
    random_state: int = 0,
    n_basis: int | str = "auto",
    component_options: dict | None = None,
    constraints: str = "learned",
    task_rows: object = None,
) -> float | APDResult:
    """Algorithm 2: the approximate policy difference (APD, Eq. 9) of one subject's data to the reference.

    Per phase k: Step 1 (Eq. 5) on the subject's data, Eq. 8 (exact minimiser, with the reference's constraint
    dimension) for N_hat_k, then Eq. 9 against ``reference``.

    Parameters
    ----------
    X : array_like, shape (n, d)
        States of ONE subject.
    U : array_like, shape (n, m)
        Actions at those states.
    phases : array_like of int, shape (n,)
        Phase per sample in ``0 .. reference.n_phases - 1``; phases without samples are left out.
    reference : ReferencePolicy
        The learned healthy reference (``learn_reference``).
    return_details : bool, default False
        Return an ``APDResult`` instead of the APD alone.
    random_state : int, default 0
        Seed of Step 1's basis and restarts.
    n_basis : int or "auto", default "auto"
        Step 1's number of basis functions per phase.
    component_options : dict, optional
        More keyword arguments of ``NullspaceComponent``.
    constraints : {"learned", "kinematic", "auto"}, default "learned"
        Where A_k comes from (see ``exoctrl.learning.constraints``): ``learned`` is the paper's Algorithm 2;
        ``kinematic`` uses the known ``task_rows``: ``u_ns = N(x) u`` and the error ``|N(x) (u - pi_ref(x))|^2``,
        no Step 1 or Eq. 8; ``auto`` is learned in phases where Step 1 identifies u_ns and kinematic elsewhere
        (too few samples, or not identifiable).
    task_rows : array_like, shape (n, m), optional
        Each sample's unit task row a_k(x); needed by ``kinematic`` and ``auto``.

    Returns
    -------
    float or APDResult
        The APD, or all its parts with ``return_details``.

    Raises
    ------
    InputError
        For data of the wrong shape, non-finite values, phases that are not integers in range, states or actions
        of another dimension than the reference's, a phase with one sample under ``learned``, or a bad
        ``constraints`` / ``task_rows``.

    Warns
    -----
    IdentifiabilityWarning
        When Step 1 cannot identify a phase's nullspace component and the learned route is used anyway.
    """
    X, U = pair(X, U)
    rows = check_constraints(constraints, task_rows, X.shape[0], U.shape[1])
    ph = as_matrix(phases, "phases", cols=1)[:, 0]
    if ph.shape[0] != X.shape[0]:
        raise InputError(f"phases: {ph.shape[0]} values for {X.shape[0]} samples")
    if X.shape[1] != reference.state_dim or U.shape[1] != reference.action_dim:
        raise InputError(
            f"X, U: {X.shape[1]}-D states and {U.shape[1]}-D actions, the reference has "
            f"{reference.state_dim} and {reference.action_dim}"
        )
    if np.any(ph != np.round(ph)) or np.any(ph < 0) or np.any(ph >= reference.n_phases):
        bad = ph[(ph != np.round(ph)) | (ph < 0) | (ph >= reference.n_phases)][0]
        raise InputError(f"phases: value {bad} is not an integer in 0..{reference.n_phases - 1}")
    ph = ph.astype(int)
    rng = seed_sequence(random_state)
    K = reference.n_phases
    per_phase: list[float | None] = [None] * K
    theta: list[float | None] = [None] * K
    projections: list[np.ndarray | None] = [None] * K
    identifiable: list[bool | None] = [None] * K
    used: list[str | None] = [None] * K
    n_samples = [int((ph == k).sum()) for k in range(K)]
    sample_errors = np.zeros(len(X))
    with single_threaded_blas():
        pi_ref = reference.predict(X, ph)
        for k in range(K):
            idx = np.flatnonzero(ph == k)
            if len(idx) == 0:
                continue
            where = f"phase {k}"
            N_hat = None
            if rows is None or constraints == "auto":
                if len(idx) < 2 and rows is None:
                    raise InputError(f"phase {k}: 1 sample, need at least 2")
                comp = NullspaceComponent(n_basis, random_state=rng, warn=False, **(component_options or {}))
                try:
                    comp.fit(X[idx], U[idx], where=where)
                except InputError:
                    if rows is None:
                        raise
                else:
                    identifiable[k] = bool(comp.identifiable_)
                    if comp.identifiable_ or rows is None:
                        if not comp.identifiable_:
                            warnings.warn(comp.identifiability_message(where), IdentifiabilityWarning, stacklevel=2)
                        N_hat, sq = projection_errors(
                            comp.predict(X[idx]), pi_ref[idx], reference.constraint_dim, where
                        )
            if N_hat is None:  # the known constraint of each sample
                sq = ((known_nullspace_component(U[idx] - pi_ref[idx], rows[idx])) ** 2).sum(axis=1)
                N_hat = np.eye(U.shape[1]) - (rows[idx].T @ rows[idx]) / len(idx)
                used[k] = "kinematic"
            else:
                used[k] = "learned"
            sample_errors[idx] = sq
            per_phase[k] = float(sq.mean() / reference.variance)
            projections[k] = N_hat
            if N_hat.shape == (2, 2):
                theta[k] = constraint_angle(N_hat)
    apd = float(sample_errors.sum()) / (sum(n_samples) * reference.variance)
    if not return_details:
        return apd
    support = getattr(reference, "support", None)
    outside, apd_in = None, None
    if support is not None:
        out_mask = support.outside(X, ph)
        outside = float(out_mask.mean())
        if not out_mask.all():
            apd_in = float(sample_errors[~out_mask].mean() / reference.variance)
    return APDResult(apd, per_phase, theta, projections, n_samples, identifiable, used, outside, apd_in, sample_errors)
