"""Algorithm 2: the approximate policy difference (APD, Eq. 9) of a new subject to the reference."""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from exoctrl.errors import InputError
from exoctrl.learning._checks import as_matrix, pair, seed_sequence
from exoctrl.learning._linalg import single_threaded_blas
from exoctrl.learning.projection import constraint_angle
from exoctrl.learning.reference import ReferencePolicy, projection_errors
from exoctrl.learning.step1 import IdentifiabilityWarning, NullspaceComponent


@dataclass
class APDResult:
    """Eq. 9 and its parts. Lists are indexed by phase k; a phase absent from the data has ``None`` in
    ``per_phase``, ``theta`` and ``projections`` and 0 in ``n_samples``.

    ``apd = (1 / (I sigma^2)) sum_k sum_i |u_ns_hat_ki - N_hat_k pi_ref(x_ki)|^2``; ``per_phase[k]`` is the same
    sum over phase k divided by ``I_k sigma^2`` (so ``apd = sum_k I_k per_phase[k] / I``); ``theta[k]`` the Eq. 8
    constraint angle (rad, 2-D actions only, else None); ``identifiable[k]`` Step 1's diagnosis.
    """

    apd: float
    per_phase: list[float | None]
    theta: list[float | None]
    projections: list[np.ndarray | None]
    n_samples: list[int]
    identifiable: list[bool | None] = field(default_factory=list)


def approximate_policy_difference(X: object, U: object, phases: object, reference: ReferencePolicy, *,
                                  return_details: bool = False, random_state: int = 0, n_basis: int | str = "auto",
                                  component_options: dict | None = None) -> float | APDResult:
    """Algorithm 2: per phase k, Step 1 (Eq. 5) on the new subject's data, Eq. 8 (exact minimiser, with the
    reference's constraint dimension) for N_hat_k, then Eq. 9 against ``reference``.

    X (n, d), U (n, m) of ONE subject; ``phases`` (n,) integer phase per sample in 0..K-1.
    """
    X, U = pair(X, U)
    ph = as_matrix(phases, "phases", cols=1)[:, 0]
    if ph.shape[0] != X.shape[0]:
        raise InputError(f"phases: {ph.shape[0]} values for {X.shape[0]} samples")
    if X.shape[1] != reference.state_dim or U.shape[1] != reference.action_dim:
        raise InputError(f"X, U: {X.shape[1]}-D states and {U.shape[1]}-D actions, the reference has "
                         f"{reference.state_dim} and {reference.action_dim}")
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
    n_samples = [int((ph == k).sum()) for k in range(K)]
    total = 0.0
    with single_threaded_blas():
        for k in range(K):
            idx = np.flatnonzero(ph == k)
            if len(idx) == 0:
                continue
            if len(idx) < 2:
                raise InputError(f"phase {k}: 1 sample, need at least 2")
            where = f"phase {k}"
            comp = NullspaceComponent(n_basis, random_state=rng, warn=False, **(component_options or {}))
            comp.fit(X[idx], U[idx], where=where)
            if not comp.identifiable_:
                warnings.warn(comp.identifiability_message(where), IdentifiabilityWarning, stacklevel=2)
            uns_hat = comp.predict(X[idx])
            N_hat, sq = projection_errors(uns_hat, reference.predict(X[idx]), reference.constraint_dim, where)
            total += float(sq.sum())
            per_phase[k] = float(sq.mean() / reference.variance)
            projections[k] = N_hat
            identifiable[k] = bool(comp.identifiable_)
            if N_hat.shape == (2, 2):
                theta[k] = constraint_angle(N_hat)
    apd = total / (sum(n_samples) * reference.variance)
    if not return_details:
        return apd
    return APDResult(apd, per_phase, theta, projections, n_samples, identifiable)
