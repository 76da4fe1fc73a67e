"""Normalised errors of the constraint-consistent-learning literature (Howard et al.; the CCL library).

Notation: n samples, ``var(F) = sum_d (1/n) sum_i (F_id - mean_d F)^2`` is the total (population, ddof 0)
variance of a set of m-vectors. All take (n, m) arrays and return a float; arrays of different or wrong
shapes, non-finite values and a zero normalising variance are an InputError.
"""

from __future__ import annotations

import numpy as np

from exoctrl.errors import InputError
from exoctrl.learning._checks import as_matrix


def _total_variance(F: np.ndarray, name: str) -> float:
    v = float(F.var(axis=0).sum())
    if not v > 0:
        raise InputError(f"{name}: zero variance, cannot normalise the error")
    return v


def _pair(F: object, Fp: object, names: tuple[str, str]) -> tuple[np.ndarray, np.ndarray]:
    F = as_matrix(F, names[0])
    Fp = as_matrix(Fp, names[1], cols=F.shape[1])
    if F.shape != Fp.shape:
        raise InputError(f"{names[0]} and {names[1]}: shapes {F.shape} and {Fp.shape} differ")
    return F, Fp


def _per_sample_projections(N: object, n: int, m: int) -> np.ndarray:
    N = np.asarray(N, dtype=float)
    if N.shape == (m, m):
        N = np.broadcast_to(N, (n, m, m))
    if N.shape != (n, m, m):
        raise InputError(f"N: expected ({m}, {m}) or ({n}, {m}, {m}), got {N.shape}")
    return N


def nupe(F: object, Fp: object) -> float:
    """Normalised unconstrained policy error ``(1/n) sum_i |F_i - Fp_i|^2 / var(F)``.

    Parameters
    ----------
    F : array_like, shape (n, m)
        True values: a policy pi, or a true nullspace component u_ns when scoring Step 1.
    Fp : array_like, shape (n, m)
        The estimate at the same states; 0 for a perfect one.
    """
    F, Fp = _pair(F, Fp, ("F", "Fp"))
    return float(((F - Fp) ** 2).sum(axis=1).mean() / _total_variance(F, "F"))


def ncpe(F: object, Fp: object, N: object) -> float:
    """Normalised constrained policy error ``(1/n) sum_i |N_i F_i - N_i Fp_i|^2 / var(F)``.

    The policy error seen through the true projections ``N`` ((m, m) for all samples or (n, m, m), one each)
    between the true policy ``F`` and the estimate ``Fp`` (both (n, m)); normalised by the variance of the
    unconstrained true policy, as in the CCL library.
    """
    F, Fp = _pair(F, Fp, ("F", "Fp"))
    N = _per_sample_projections(N, *F.shape)
    diff = np.einsum("nij,nj->ni", N, F - Fp)
    return float((diff**2).sum(axis=1).mean() / _total_variance(F, "F"))


def nppe(Uns: object, N_hat: object, F: object) -> float:
    """Normalised projected policy error ``(1/n) sum_i |u_ns_i - N_hat_i F_i|^2 / var(F)``.

    Scores an estimated projection ``N_hat`` ((m, m) or (n, m, m)) against the true nullspace components
    ``Uns`` and the true policy ``F`` at the same states (both (n, m)): zero when N_hat F reproduces the true
    nullspace motion.
    """
    Uns, F = _pair(Uns, F, ("Uns", "F"))
    N = _per_sample_projections(N_hat, *F.shape)
    diff = Uns - np.einsum("nij,nj->ni", N, F)
    return float((diff**2).sum(axis=1).mean() / _total_variance(F, "F"))


def npe(U: object, Uns_hat: object) -> float:
    """Normalised projection error (Eq. 5 normalised) ``(1/n) sum_i |P_i u_i - uhat_i|^2 / var(U)``.

    ``P_i = uhat_i uhat_i^T / |uhat_i|^2`` (a zero uhat_i gives P_i = 0), ``U`` the observed actions and
    ``Uns_hat`` the learnt nullspace components uhat (both (n, m)). Needs no ground truth: it is the criterion
    Step 1 minimises.
    """
    U, Uh = _pair(U, Uns_hat, ("U", "Uns_hat"))
    sq = (Uh * Uh).sum(axis=1)
    alpha = np.divide((Uh * U).sum(axis=1), sq, out=np.zeros_like(sq), where=sq > 0)
    diff = alpha[:, None] * Uh - Uh
    return float((diff**2).sum(axis=1).mean() / _total_variance(U, "U"))
