"""Step 1 of Algorithm 1: the nullspace component u_ns(x) = W beta(x) of one consistent-constraint subset (Eq. 5)."""

from __future__ import annotations

import warnings

import numpy as np
import scipy.linalg

from exoctrl.errors import InputError
from exoctrl.learning._checks import not_constant, pair, seed_sequence
from exoctrl.learning._linalg import ridge_regression, single_threaded_blas
from exoctrl.learning.rbf import RBFBasis

DEFAULT_CANDIDATES: tuple[int, ...] = (16, 36, 64, 100)  # the paper's range, J = 16..100


class IdentifiabilityWarning(UserWarning):
    """The data of a subset cannot identify its nullspace component (too little variation of b)."""


def _eps(U: np.ndarray) -> float:
    # keeps P = v v^T / |v|^2 defined where the model passes through v = 0
    return 1e-12 * max(float(np.mean(U ** 2)), np.finfo(float).tiny)


def eq5_residuals(W: np.ndarray, B: np.ndarray, U: np.ndarray, eps: float = 0.0) -> np.ndarray:
    """Residuals of Eq. 5, ``r_i = (v_i v_i^T / |v_i|^2) u_i - v_i`` with ``v_i = W beta_i``; shape (n, m).

    ``W`` (m, J) or flat (m*J,) row-major; ``B`` (n, J) features; ``U`` (n, m) observed actions.
    """
    W = W.reshape(U.shape[1], B.shape[1])
    V = B @ W.T
    alpha = (V * U).sum(axis=1) / ((V * V).sum(axis=1) + eps)
    return (alpha - 1.0)[:, None] * V


def _residual_and_derivative(V: np.ndarray, U: np.ndarray, eps: float) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 5 residuals r (n, m) and their derivatives D_i = dr_i/dv_i (n, m, m) at model outputs V."""
    m = U.shape[1]
    s = (V * V).sum(axis=1) + eps
    alpha = (V * U).sum(axis=1) / s
    D = (V[:, :, None] * (U - 2.0 * alpha[:, None] * V)[:, None, :]) / s[:, None, None]
    D[:, np.arange(m), np.arange(m)] += (alpha - 1.0)[:, None]
    return (alpha - 1.0)[:, None] * V, D


def eq5_jacobian(W: np.ndarray, B: np.ndarray, U: np.ndarray, eps: float = 0.0) -> np.ndarray:
    """Exact Jacobian of the flattened Eq. 5 residuals w.r.t. the flat row-major W; shape (n*m, m*J).

    With ``s = |v|^2 + eps`` and ``alpha = v.u / s``: ``dr/dv = (alpha - 1) I + v (u - 2 alpha v)^T / s`` and
    ``dv_c / dW_aj = delta_ca beta_j``, so row (i, c), column (a, j) is ``(dr_i/dv_i)[c, a] beta_ij``.
    """
    n, m = U.shape
    J = B.shape[1]
    _, D = _residual_and_derivative(B @ W.reshape(m, J).T, U, eps)
    return (D[:, :, :, None] * B[:, None, None, :]).reshape(n * m, m * J)


def eq5_normal_equations(W: np.ndarray, B: np.ndarray, U: np.ndarray, eps: float = 0.0
                         ) -> tuple[np.ndarray, np.ndarray, float]:
    """``(Jac^T Jac, Jac^T r, cost)`` of Eq. 5 without forming the Jacobian (cost = E1 / 2).

    Block (a, b) of ``Jac^T Jac`` is ``B^T diag(G_ab) B`` with ``G_i = D_i^T D_i``, and ``Jac^T r`` is
    ``vec(B^T q)`` with ``q_i = D_i^T r_i``: m(m+1)/2 products of (J x n)(n x J) instead of an (n m) x (m J)
    Jacobian, which is what makes Step 1 fast enough for Algorithm 1 on paper-size data.
    """
    m, J = U.shape[1], B.shape[1]
    r, D = _residual_and_derivative(B @ W.reshape(m, J).T, U, eps)
    G = np.einsum("nca,ncb->nab", D, D)
    q = np.einsum("nca,nc->na", D, r)
    H = np.empty((m * J, m * J))
    for a in range(m):
        for b in range(a, m):
            block = B.T @ (G[:, a, b, None] * B)
            H[a * J:(a + 1) * J, b * J:(b + 1) * J] = block
            H[b * J:(b + 1) * J, a * J:(a + 1) * J] = block.T
    return H, (B.T @ q).T.ravel(), 0.5 * float((r * r).sum())


def levenberg_marquardt(B: np.ndarray, U: np.ndarray, W0: np.ndarray, eps: float, *, ridge: float = 0.0,
                        max_iter: int = 100, tol: float = 1e-6) -> tuple[np.ndarray, float, int]:
    """Minimise ``E1 / 2 + ridge / 2 |W|^2`` (Eq. 5 plus a small Tikhonov term) from W0 by Levenberg-Marquardt.

    Marquardt's diagonal scaling, Nielsen's damping update, the exact Jacobian through
    :func:`eq5_normal_equations`. The ridge keeps the weights of RBFs that see almost no data bounded (without
    it those directions are flat and LM crawls). Stops when an accepted step lowers the cost by less than
    ``tol`` relative, or after ``max_iter`` steps. Returns W, E1 / 2 (without the ridge term), iterations.
    """
    w = W0.ravel().copy()
    eye = np.eye(w.size)

    def system(w: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        H, g, cost = eq5_normal_equations(w, B, U, eps)
        return H + ridge * eye, g + ridge * w, cost + 0.5 * ridge * float(w @ w)

    H, g, cost = system(w)
    mu, nu = 1e-3, 2.0
    it = 0
    for it in range(1, max_iter + 1):
        try:
            step = -scipy.linalg.cho_solve(scipy.linalg.cho_factor(H + mu * np.diag(np.diag(H))), g)
        except (np.linalg.LinAlgError, scipy.linalg.LinAlgError):
            mu *= nu
            nu *= 2.0
            continue
        w_new = w + step
        r_new = eq5_residuals(w_new, B, U, eps)
        cost_new = 0.5 * float((r_new * r_new).sum()) + 0.5 * ridge * float(w_new @ w_new)
        predicted = -(step @ g) - 0.5 * step @ (H @ step)
        rho = (cost - cost_new) / predicted if predicted > 0 else -1.0
        if rho > 0:
            converged = cost - cost_new <= tol * cost
            w = w_new
            H, g, cost = system(w)
            mu *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
            nu = 2.0
            if converged:
                break
        else:
            mu *= nu
            nu *= 2.0
            if mu > 1e12:
                break
    r = eq5_residuals(w, B, U, eps)
    return w.reshape(W0.shape), 0.5 * float((r * r).sum()), it


def _contiguous_split(n: int, rng: np.random.Generator, n_blocks: int = 8, n_val: int = 2
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Hold out whole contiguous blocks: neighbouring samples of a trajectory are near copies of each other."""
    blocks = np.array_split(np.arange(n), n_blocks)
    val_ids = set(rng.choice(n_blocks, n_val, replace=False).tolist())
    val = np.concatenate([b for i, b in enumerate(blocks) if i in val_ids])
    train = np.concatenate([b for i, b in enumerate(blocks) if i not in val_ids])
    return train, val


class NullspaceComponent:
    """Step 1 (Eq. 5): learn ``u_ns_hat(x) = W beta(x)`` for one subset whose constraint A is consistent.

    Minimises ``E1 = sum_i |(v_i v_i^T / |v_i|^2) u_i - v_i|^2``, ``v_i = W beta(x_i)``, by
    Levenberg-Marquardt with the exact Jacobian (:func:`levenberg_marquardt`). Starting points, best final E1 wins:

    1. direct regression of u on beta (Eq. 3), as in the paper;
    2. the same projected off the p dominant directions of its residual covariance, p = 1..m-1 (when b varies
       at a given x, u scatters along the columns of A^+: that scatter is the residual, so removing it from
       the mean removes the mean task part ``A^+ E[b | x]`` from the start);
    3. ``n_restarts`` random starts (direct regression plus Gaussian noise of the size of u).

    ``init="direct"`` drops start 2 (with ``n_restarts=0``, ``n_basis=16``, ``centres="grid"``,
    ``width="mean-distance"`` this is the CCL library's toy configuration, kept for the benchmark).

    ``n_basis="auto"`` chooses J among ``candidates`` (the paper's 16-100) by the Eq. 5 objective on held-out
    contiguous blocks (1/4 of at most ``select_samples`` samples), trying J in increasing order and stopping
    at the first that does worse than the best so far; an int fixes J. At most ``max_samples`` samples (a
    random subset) enter the final optimisation; :meth:`predict` works for any state.

    Identifiability: ``b_variation_`` = sqrt(lambda_max - lambda_min) / RMS|u|, the eigenvalues of the
    covariance of u about its direct regression (the part of u's scatter at similar states that is
    directional, i.e. not isotropic noise). Below ``min_b_variation`` every v on the circle with diameter u
    fits equally well, so Eq. 5 cannot tell task from nullspace motion: ``identifiable_`` is False and an
    :class:`IdentifiabilityWarning` is raised unless ``warn=False`` (the fit is still returned; it is then
    close to the direct regression).

    Fitted attributes: ``basis_``, ``weights_`` (m, J), ``n_basis_``, ``candidate_scores_`` {J: held-out E1 /
    held-out sum |u|^2}, ``objective_`` (E1 / sum |u|^2 on the fitting samples), ``b_variation_``,
    ``identifiable_``, ``n_starts_`` (starting points tried).
    """

    def __init__(self, n_basis: int | str = "auto", n_restarts: int = 2,
                 random_state: int | np.random.Generator | None = None, *,
                 candidates: tuple[int, ...] = DEFAULT_CANDIDATES, max_samples: int = 1500,
                 select_samples: int = 1000,
                 regularisation: float = 1e-4, min_b_variation: float = 0.05, centres: str = "kmeans",
                 width: float | str = "auto", width_factor: float = 2.0, init: str = "all",
                 max_iter: int = 100, tol: float = 1e-6, warn: bool = True) -> None:
        self.n_basis = n_basis
        self.n_restarts = n_restarts
        self.random_state = random_state
        self.candidates = candidates
        self.max_samples = max_samples
        self.select_samples = select_samples
        self.regularisation = regularisation
        self.min_b_variation = min_b_variation
        self.centres = centres
        self.width = width
        self.width_factor = width_factor
        self.init = init
        self.max_iter = max_iter
        self.tol = tol
        self.warn = warn

    def fit(self, X: object, U: object, *, where: str = "") -> NullspaceComponent:
        """Fit on states X (n, d) and actions U (n, m); ``where`` names the subset in error messages."""
        with single_threaded_blas():
            return self._fit(X, U, where)

    def _fit(self, X: object, U: object, where: str) -> NullspaceComponent:
        X, U = pair(X, U, where=where)
        ctx = f" in {where}" if where else ""
        not_constant(X, "X", where=where)
        not_constant(U, "U", where=where)
        if U.shape[1] < 2:
            raise InputError(f"U{ctx}: a nullspace needs at least 2 action dimensions, got {U.shape[1]}")
        rng = seed_sequence(self.random_state)
        n = X.shape[0]
        if n > self.max_samples:
            idx = np.sort(rng.choice(n, self.max_samples, replace=False))
            X, U = X[idx], U[idx]
        if self.n_basis == "auto":
            feasible = [J for J in self.candidates if 2 * J <= X.shape[0]]
            if not feasible:
                raise InputError(f"X{ctx}: {X.shape[0]} samples, fewer than twice the smallest basis count "
                                 f"{min(self.candidates)} (needed for the held-out choice of n_basis)")
            self.n_basis_ = self._choose_n_basis(X, U, feasible, rng, where)
        else:
            J = int(self.n_basis)
            if X.shape[0] < J:
                raise InputError(f"X{ctx}: {X.shape[0]} samples, fewer than the {J} basis functions")
            self.candidate_scores_ = {}
            self.n_basis_ = J
        self.basis_ = self._basis(self.n_basis_, rng).fit(X, where=where)
        B = self.basis_.transform(X)
        self.weights_, cost, self.n_starts_, direct_residual = self._optimise(B, U, rng, self.n_restarts)
        self.objective_ = 2.0 * cost / float((U ** 2).sum())
        self._identifiability(U, direct_residual, where)
        return self

    def _basis(self, J: int, rng: np.random.Generator) -> RBFBasis:
        return RBFBasis(J, self.centres, self.width, random_state=rng, width_factor=self.width_factor)

    def _choose_n_basis(self, X: np.ndarray, U: np.ndarray, feasible: list[int], rng: np.random.Generator,
                        where: str) -> int:
        """Held-out Eq. 5 objective for growing J; stops at the first J that does worse than the best so far."""
        if X.shape[0] > self.select_samples:
            idx = np.sort(rng.choice(X.shape[0], self.select_samples, replace=False))
            X, U = X[idx], U[idx]
        train, val = _contiguous_split(X.shape[0], rng)
        scores: dict[int, float] = {}
        for J in sorted(feasible):
            if J > len(train):
                break
            basis = self._basis(J, rng).fit(X[train], where=where)
            W = self._optimise(basis.transform(X[train]), U[train], rng, 0)[0]
            r = eq5_residuals(W, basis.transform(X[val]), U[val], _eps(U))
            scores[J] = float((r ** 2).sum() / (U[val] ** 2).sum())
            if scores[J] > min(scores.values()):
                break
        self.candidate_scores_ = scores
        return min(scores, key=scores.get)

    def _optimise(self, B: np.ndarray, U: np.ndarray, rng: np.random.Generator, n_restarts: int
                  ) -> tuple[np.ndarray, float, int, np.ndarray]:
        """Best of the starting points (class docstring); returns W, cost (E1 / 2), starts, direct residual."""
        m = U.shape[1]
        W0 = ridge_regression(B, U, self.regularisation)
        resid = U - B @ W0.T
        _, vecs = np.linalg.eigh(resid.T @ resid)
        starts = [W0]
        if self.init == "all":
            starts += [(np.eye(m) - vecs[:, -p:] @ vecs[:, -p:].T) @ W0 for p in range(1, m)]
        scale = float(np.sqrt(np.mean(U ** 2)))
        starts += [W0 + rng.normal(scale=scale, size=W0.shape) for _ in range(n_restarts)]
        eps = _eps(U)
        ridge = self.regularisation * float(np.mean(B * B)) * len(B)  # ~ regularisation x mean diag(Jac^T Jac)
        best_w, best_cost = W0, np.inf
        for start in starts:
            w, cost, _ = levenberg_marquardt(B, U, start, eps, ridge=ridge, max_iter=self.max_iter, tol=self.tol)
            if cost < best_cost:
                best_w, best_cost = w, cost
        return best_w, best_cost, len(starts), resid

    def _identifiability(self, U: np.ndarray, resid: np.ndarray, where: str) -> None:
        lam = np.linalg.eigvalsh(resid.T @ resid / len(resid))
        rms = float(np.sqrt(np.mean((U ** 2).sum(axis=1))))
        self.b_variation_ = float(np.sqrt(max(lam[-1] - lam[0], 0.0)) / rms)
        self.identifiable_ = self.b_variation_ >= self.min_b_variation
        if not self.identifiable_ and self.warn:
            warnings.warn(self.identifiability_message(where), IdentifiabilityWarning, stacklevel=4)

    def identifiability_message(self, where: str = "") -> str:
        ctx = f" in {where}" if where else ""
        return (f"nullspace component not identifiable{ctx}: directional variation of u at similar states is "
                f"{self.b_variation_:.3g} of RMS|u| (< {self.min_b_variation}); the task policy b barely varies, "
                f"so u_ns cannot be told from A^+ b")

    def predict(self, X: object) -> np.ndarray:
        """u_ns_hat (n, m) at states X."""
        return self.basis_.transform(X) @ self.weights_.T
