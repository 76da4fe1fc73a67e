"""Step 2 of Algorithm 1: the nullspace policy pi(x) = W beta(x) from pooled nullspace components (Eq. 7)."""

from __future__ import annotations

import numpy as np

from exoctrl.errors import InputError
from exoctrl.learning._checks import as_matrix, check_fitted, check_param, is_number, not_constant, pair
from exoctrl.learning._linalg import single_threaded_blas, solve_ridge
from exoctrl.learning.rbf import RBFBasis, check_basis_params


class NullspacePolicy:
    """Step 2: the policy minimising Eq. 7, ``E2[pi] = sum_i |P_i pi(x_i) - u_ns_i|^2``.

    ``P_i = u_ns_i u_ns_i^T / |u_ns_i|^2`` and ``pi(x) = W beta(x)`` with normalised Gaussian RBFs. Eq. 7 is
    linear in W, so the minimiser is closed form: with ``w = vec(W)`` (row-major, W is m x J) the normal
    equations are ``(sum_i P_i (x) beta_i beta_i^T + lam I) w = sum_i u_ns_i (x) beta_i`` (P_i u_ns_i = u_ns_i),
    with ``lam = regularisation x mean(diag)`` (scale-free ridge).

    Parameters
    ----------
    n_basis : int, default 100
        Number of RBFs.
    regularisation : float, default 1e-4
        Ridge strength, >= 0.
    random_state : int, numpy.random.Generator or None, default None
        Seed of the k-means centres.
    centres, width, width_factor
        The basis' centre placement and width rule, as in ``RBFBasis``; ``width_factor`` is 3.0 by default here.
    min_norm : float, default 1e-3
        Samples with ``|u_ns_i| <= min_norm x RMS(|u_ns|)`` carry no direction and are skipped instead of
        dividing by zero.

    Attributes
    ----------
    basis_ : RBFBasis
        The fitted features.
    weights_ : ndarray, shape (m, n_basis_)
        W.
    n_skipped_ : int
        Samples skipped by ``min_norm``.

    Notes
    -----
    The defaults (100 RBFs, width factor 3, regularisation 1e-4) were chosen on development seeds of the Step 2
    toy set; the benchmark uses others. Hyperparameters are checked in ``fit``; ``predict`` and ``state``
    raise ``NotFittedError`` before it.
    """

    def __init__(
        self,
        n_basis: int = 100,
        *,
        regularisation: float = 1e-4,
        random_state: int | np.random.Generator | None = None,
        centres: str = "kmeans",
        width: float | str = "auto",
        width_factor: float = 3.0,
        min_norm: float = 1e-3,
    ) -> None:
        self.n_basis = n_basis
        self.regularisation = regularisation
        self.centres = centres
        self.width = width
        self.width_factor = width_factor
        self.min_norm = min_norm
        self.random_state = random_state

    def fit(self, X: object, Uns: object, *, where: str = "") -> NullspacePolicy:
        """Fit pi to the states ``X`` and nullspace components ``Uns``.

        Parameters
        ----------
        X : array_like, shape (n, d)
            States.
        Uns : array_like, shape (n, m)
            Nullspace components (Step 1's output, or known ones).
        where : str, default ""
            Names the group in error messages.

        Returns
        -------
        NullspacePolicy
            self.

        Raises
        ------
        InputError
            For a bad hyperparameter (named), bad data, all components ~0, or constant states.
        """
        with single_threaded_blas():
            return self._fit(X, Uns, where)

    def _fit(self, X: object, Uns: object, where: str) -> NullspacePolicy:
        owner = "NullspacePolicy"
        check_basis_params(self, owner)
        check_param("regularisation", self.regularisation, is_number(self.regularisation, 0), "a number >= 0", owner)
        check_param("min_norm", self.min_norm, is_number(self.min_norm, 0), "a number >= 0", owner)
        X, Uns = pair(X, Uns, where=where, names=("X", "Uns"))
        norms = np.linalg.norm(Uns, axis=1)
        rms = float(np.sqrt(np.mean(norms**2)))
        keep = norms > self.min_norm * rms
        if not keep.any():
            ctx = f" in {where}" if where else ""
            raise InputError(f"Uns{ctx}: all {len(norms)} nullspace components are ~0; Eq. 7 has no data")
        Xk, Uk = X[keep], Uns[keep]
        not_constant(Xk, "X", where=where)
        self.basis_ = RBFBasis(
            self.n_basis,
            centres=self.centres,
            width=self.width,
            random_state=self.random_state,
            width_factor=self.width_factor,
        ).fit(Xk, where=where)
        B = self.basis_.transform(Xk)
        unit = Uk / norms[keep, None]
        m, J = Uk.shape[1], B.shape[1]
        scaled = [unit[:, a, None] * B for a in range(m)]  # u_hat_a beta: one block column of the design
        H = np.empty((m * J, m * J))
        for a in range(m):
            for b in range(a, m):
                H[a * J : (a + 1) * J, b * J : (b + 1) * J] = scaled[a].T @ scaled[b]
                H[b * J : (b + 1) * J, a * J : (a + 1) * J] = H[a * J : (a + 1) * J, b * J : (b + 1) * J].T
        g = (B.T @ Uk).T.ravel()
        self.weights_ = solve_ridge(H, g, self.regularisation).reshape(m, J)
        self.n_skipped_ = int((~keep).sum())
        self._feat = np.empty(self.basis_.n_basis_)
        return self

    def predict(self, X: object) -> np.ndarray:
        """Evaluate the policy pi(x), (n, m), at states ``X`` (n, d)."""
        check_fitted(self, "weights_")
        return self.basis_.transform(X) @ self.weights_.T

    def predict_one(self, x: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Evaluate the policy at one state, for the control tick.

        Parameters
        ----------
        x : ndarray, shape (d,)
            The state; not checked.
        out : ndarray, shape (m,), optional
            Receives pi(x); with it the call is allocation-free apart from numpy scalars.

        Returns
        -------
        ndarray, shape (m,)
            pi(x) (``out`` when given).
        """
        total = self.basis_.kernels_one(x, self._feat)  # normalising after the product: J -> m divisions
        if out is None:
            return (self.weights_ @ self._feat) / total
        np.dot(self.weights_, self._feat, out=out)
        out /= total
        return out

    def state(self) -> dict[str, np.ndarray]:
        """Arrays of the fitted policy with its hyperparameters, for saving.

        The basis (``RBFBasis.state``), ``weights``, ``regularisation`` and ``min_norm``.
        """
        check_fitted(self, "weights_")
        return {
            **self.basis_.state(),
            "weights": self.weights_,
            "regularisation": np.array(self.regularisation),
            "min_norm": np.array(self.min_norm),
        }

    @classmethod
    def from_state(cls, state: dict[str, np.ndarray]) -> NullspacePolicy:
        """Rebuild the policy saved by :meth:`state`.

        Parameters
        ----------
        state : dict of str to ndarray
            What :meth:`state` returned; files without hyperparameters get the defaults.

        Returns
        -------
        NullspacePolicy
            Fitted, with the saved hyperparameters.
        """
        basis = RBFBasis.from_state(state)
        policy = cls(
            n_basis=len(state["centres"]),
            centres=basis.centres,
            width=basis.width,
            width_factor=basis.width_factor,
            regularisation=float(state["regularisation"]) if "regularisation" in state else 1e-4,
            min_norm=float(state["min_norm"]) if "min_norm" in state else 1e-3,
        )
        policy.basis_ = basis
        policy.weights_ = np.asarray(state["weights"], dtype=float)
        policy.n_skipped_ = 0
        policy._feat = np.empty(policy.basis_.n_basis_)
        return policy


class PerPhasePolicy:
    """Step 2 per gait phase: one :class:`NullspacePolicy` pi_k(x) fitted on phase k's components alone.

    Eq. 7 pools every phase into one pi(x). On the hip-knee plane the healthy orbit nearly meets itself
    at heel strike: terminal swing (knee extending) and loading response (knee flexing) pass 0.1-1.8 deg of
    hip angle apart (README "Findings"), so one smooth pi(x) averages two opposite flows there. With the phase
    k known (the controller's phase estimate, the recordings' heel strikes), a policy per phase keeps them
    apart. Each pi_k is identified only inside phase k's nullspaces; outside them it is the ridge's.

    Parameters
    ----------
    n_phases : int
        K, the number of gait phases.
    policy_params : dict, optional
        Keyword arguments of each phase's :class:`NullspacePolicy` (e.g. ``n_basis``, ``random_state``).

    Attributes
    ----------
    policies_ : list of NullspacePolicy
        pi_k per phase k.
    """

    def __init__(self, n_phases: int, **policy_params: object) -> None:
        self.n_phases = n_phases
        self.policy_params = policy_params

    def fit(self, X: object, Uns: object, phases: object, *, where: str = "") -> PerPhasePolicy:
        """Fit pi_k to the samples of each phase k (``phases`` (n,) integers in 0..K-1).

        Raises
        ------
        InputError
            For a phase without samples or one that :meth:`NullspacePolicy.fit` refuses (named).
        """
        X, Uns = pair(X, Uns, where=where, names=("X", "Uns"))
        ph = np.asarray(phases)
        if ph.shape != (X.shape[0],):
            ctx = f" in {where}" if where else ""
            raise InputError(f"phases{ctx}: need one per sample ({X.shape[0]}), got shape {ph.shape}")
        self.policies_ = []
        for k in range(self.n_phases):
            idx = np.flatnonzero(ph == k)
            ctx = f"{where}, phase {k}" if where else f"phase {k}"
            if len(idx) == 0:
                raise InputError(f"{ctx}: no sample; a per-phase policy needs every phase")
            self.policies_.append(NullspacePolicy(**self.policy_params).fit(X[idx], Uns[idx], where=ctx))
        return self

    @property
    def basis_(self) -> RBFBasis:
        """Phase 0's basis (the state dimension and sizes are the same in every phase)."""
        check_fitted(self, "policies_")
        return self.policies_[0].basis_

    @property
    def weights_(self) -> np.ndarray:
        """Phase 0's weights (m, J)."""
        check_fitted(self, "policies_")
        return self.policies_[0].weights_

    def predict(self, X: object, phases: object) -> np.ndarray:
        """Evaluate pi_k(x), (n, m), at states ``X`` (n, d) in phases ``phases`` (n,)."""
        check_fitted(self, "policies_")
        X = as_matrix(X, "X", cols=self.basis_.centres_.shape[1])
        ph = np.asarray(phases)
        if ph.shape != (X.shape[0],):
            raise InputError(f"phases: need one per state ({X.shape[0]}), got shape {ph.shape}")
        if not np.isin(ph, np.arange(self.n_phases)).all():
            raise InputError(f"phases: values must be integers in 0..{self.n_phases - 1}")
        out = np.empty((X.shape[0], self.weights_.shape[0]))
        for k, policy in enumerate(self.policies_):
            m = ph == k
            if m.any():
                out[m] = policy.predict(X[m])
        return out

    def state(self) -> dict[str, np.ndarray]:
        """Arrays of every phase's policy, keyed ``k{k}/...`` (see :meth:`NullspacePolicy.state`)."""
        check_fitted(self, "policies_")
        return {f"k{k}/{name}": v for k, p in enumerate(self.policies_) for name, v in p.state().items()}

    @classmethod
    def from_state(cls, state: dict[str, np.ndarray], n_phases: int) -> PerPhasePolicy:
        """Rebuild the policies saved by :meth:`state`."""
        policy = cls(n_phases)
        policy.policies_ = [
            NullspacePolicy.from_state({k[len(f"k{j}/") :]: v for k, v in state.items() if k.startswith(f"k{j}/")})
            for j in range(n_phases)
        ]
        return policy
