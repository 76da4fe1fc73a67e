"""Algorithm 1: the reference nullspace policy pi_ref learned from healthy walkers, and its file format."""

from __future__ import annotations

import io
import json
import os
import time
import warnings
import zipfile
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from exoctrl.control.phase import check_phase_boundaries
from exoctrl.errors import InputError
from exoctrl.fileio import atomic_write, json_default
from exoctrl.learning._checks import pair
from exoctrl.learning._linalg import single_threaded_blas
from exoctrl.learning.baselines import DirectPolicy
from exoctrl.learning.constraints import check_constraints, known_nullspace_component
from exoctrl.learning.projection import estimate_projection
from exoctrl.learning.step1 import IdentifiabilityWarning, NullspaceComponent
from exoctrl.learning.step2 import NullspacePolicy, PerPhasePolicy
from exoctrl.learning.support import StateSupport

FORMAT = "exoctrl-reference"
# 2: training support, constraint source per group, clinical-index calibration; 3: per-phase policies
FORMAT_VERSION = 3
DEFAULT_PHASE_BOUNDARIES: tuple[float, ...] = (0.0, 0.5, 0.73)
# The phase-resolved healthy band of the nullspace error: 5 % bins of the cycle, the 95th percentile (the
# +-2 SD convention of normative gait bands) of a new healthy person's error.
BAND_BINS = 20
BAND_QUANTILE = 0.95


def parse_groups(groups: object, n: int, n_phases: int) -> tuple[list[str], np.ndarray]:
    """(subject labels as text per sample, phase index per sample) from an (n, 2) array-like."""
    try:
        g = np.asarray(groups, dtype=object)
    except ValueError as exc:
        raise InputError(f"groups: not an (n, 2) table of (subject, phase): {exc}") from None
    if g.ndim != 2 or g.shape != (n, 2):
        raise InputError(f"groups: expected shape ({n}, 2) of (subject, phase) per sample, got {g.shape}")
    subjects = [str(s) for s in g[:, 0]]
    phases = np.empty(n, dtype=int)
    for i, k in enumerate(g[:, 1]):
        try:
            kf = float(k)
        except (TypeError, ValueError):
            raise InputError(f"groups: phase {k!r} of row {i} (subject {subjects[i]!r}) is not a number") from None
        if not kf.is_integer() or not 0 <= kf < n_phases:
            raise InputError(
                f"groups: phase {k!r} of row {i} (subject {subjects[i]!r}) is not an integer in 0..{n_phases - 1}"
            )
        phases[i] = int(kf)
    return subjects, phases


class ReferencePolicy:
    """The learnt reference pi_ref (Algorithm 1) with what assessment and control need beside it.

    Attributes
    ----------
    variance : sigma^2_pi_ref of Eq. 9, the total variance of pi_ref over the training states:
        ``(1/I) sum_i |pi_ref(x_i) - mean_j pi_ref(x_j)|^2`` over all I training samples (population); for
        references learned with kinematic or auto constraints, of its identified part N_i pi_ref(x_i)
        (``training_summary["variance_of"]``).
    phase_boundaries : phase starts, fractions of the gait cycle (left heel strike = 0).
    nullspace_spread : per phase k, the healthy variability of the nullspace error: the RMS over the
        training subjects' samples in phase k of ``|u_ns_hat - N_hat_sk pi_ref(x)|`` (rad/s for gait data),
        where u_ns_hat is subject s's Step-1 component and N_hat_sk its Eq. 8 projection (exact minimiser).
        A patient's error of this size is within healthy variation (the controller's deadband).
    nullspace_band : None, or per bin of the gait cycle (``BAND_BINS`` equal bins from heel strike) the
        ``BAND_QUANTILE`` quantile of the same error norm, each training subject's against a pi_ref fitted
        without them (leave-one-subject-out; in-sample when learnt without ``leave_one_out``): how far a
        new healthy person's motion lies from pi_ref at that point of the cycle. The controller's
        phase-resolved deadband: the healthy error is small in mid-stance and large around heel strike.
    constraint_dim : p, the rank of the phase constraints A_k (the paper: 1).
    metadata : dict given by the caller (units, source, ...); ``units`` defaults to rad and rad/s.
    training_summary : subjects, per group (subject, phase): samples, chosen n_basis, Eq. 5 objective,
        task variation, ambiguity, identifiable, RMS nullspace error; Step 2 details; wall time (s);
        ``state_curve``, the mean training state per bin of the cycle (one row without fractions; absent from files
        learnt before it was stored).
    baselines : {"linear": DirectPolicy, "rbf": DirectPolicy} fitted on the same (X, U) (Eq. 3).
    support : :class:`StateSupport`, the training states per phase (None in files of format version 1).
    missing : what an older file lacks (empty for a current one), e.g. ``["support", "constraints"]``.
    """

    def __init__(
        self,
        policy: NullspacePolicy,
        *,
        variance: float,
        phase_boundaries: tuple[float, ...],
        nullspace_spread: np.ndarray,
        baselines: dict[str, DirectPolicy],
        metadata: dict[str, Any],
        training_summary: dict[str, Any],
        constraint_dim: int = 1,
        support: StateSupport | None = None,
        missing: list[str] | None = None,
        nullspace_band: np.ndarray | None = None,
    ) -> None:
        self.support = support
        self.nullspace_band = None if nullspace_band is None else np.asarray(nullspace_band, dtype=float)
        self.missing = list(missing or [])
        self.policy = policy
        self.variance = float(variance)
        self.phase_boundaries = tuple(phase_boundaries)
        self.nullspace_spread = np.asarray(nullspace_spread, dtype=float)
        self.baselines = baselines
        self.metadata = metadata
        self.training_summary = training_summary
        self.constraint_dim = int(constraint_dim)
        # the control tick's pi_ref per phase k: the pooled policy in every phase, or phase k's own
        each = policy.policies_ if self.per_phase else [policy] * len(self.phase_boundaries)
        self._predict_one = tuple(p.predict_one for p in each)

    @property
    def per_phase(self) -> bool:
        """Whether pi_ref is one policy per phase k (:class:`PerPhasePolicy`) instead of Eq. 7's pooled one."""
        return isinstance(self.policy, PerPhasePolicy)

    @property
    def n_phases(self) -> int:
        """Number of gait phases K (one per phase boundary)."""
        return len(self.phase_boundaries)

    @property
    def constraints(self) -> str:
        """How the training groups' constraints were found: learned, kinematic or auto (older files: learned)."""
        return str(self.training_summary.get("constraints", "learned"))

    @property
    def state_dim(self) -> int:
        """Dimension d of the state x (hip and knee angles: 2)."""
        return int(self.policy.basis_.centres_.shape[1])

    @property
    def action_dim(self) -> int:
        """Dimension m of the action u = pi_ref(x) (hip and knee velocities: 2)."""
        return int(self.policy.weights_.shape[0])

    def phase_of(self, cycle_fraction: object) -> np.ndarray:
        """Phase index of cycle fractions in [0, 1) (values are wrapped into [0, 1))."""
        frac = np.mod(np.asarray(cycle_fraction, dtype=float), 1.0)
        return np.searchsorted(np.asarray(self.phase_boundaries), frac, side="right") - 1

    def predict(self, X: object, phases: object = None) -> np.ndarray:
        """pi_ref (n, m) at states X (n, d) in phases ``phases`` (n,) (needed by a per-phase reference only).

        Raises
        ------
        InputError
            For a per-phase reference without ``phases``.
        """
        if not self.per_phase:
            return self.policy.predict(X)
        if phases is None:
            raise InputError("predict: this reference has one policy per phase; give each state's phase k")
        return self.policy.predict(X, phases)

    def predict_one(self, x: np.ndarray, out: np.ndarray | None = None, k: int | None = None) -> np.ndarray:
        """Evaluate pi_ref at one state x (d,) in phase ``k`` (needed by a per-phase reference only).

        The state is not checked; with ``out`` (m,) given it allocates nothing beyond numpy scalars. Not
        thread-safe (shared scratch buffers). The control tick calls :meth:`predictor`'s function instead.
        """
        if k is None:
            if self.per_phase:
                raise InputError("predict_one: this reference has one policy per phase; give the state's phase k")
            k = 0
        return self._predict_one[k](x, out)

    def predictor(self, k: int) -> Callable[..., np.ndarray]:
        """Phase k's ``predict_one(x, out=None)``: pi_k of a per-phase reference, the pooled pi_ref otherwise."""
        return self._predict_one[k]

    # ---------------------------------------------------------------- persistence
    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the reference atomically to one versioned file (suggested extension ``.exo``).

        The file is an npz archive of the arrays plus ``meta.json`` (format, version, phases, basis, units,
        metadata, training summary).
        """
        arrays: dict[str, np.ndarray] = {f"policy/{k}": v for k, v in self.policy.state().items()}
        for name, base in self.baselines.items():
            arrays.update({f"baseline/{name}/{k}": v for k, v in base.state().items()})
        arrays["nullspace_spread"] = self.nullspace_spread
        if self.nullspace_band is not None:
            arrays["nullspace_band"] = self.nullspace_band
        if self.support is not None:
            arrays.update({f"support/{k}": v for k, v in self.support.state().items()})
        meta = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "phase_boundaries": list(self.phase_boundaries),
            "variance": self.variance,
            "constraint_dim": self.constraint_dim,
            "state_dim": self.state_dim,
            "action_dim": self.action_dim,
            "basis": {
                "type": "normalised-gaussian-rbf",
                "n_basis": int(self.policy.basis_.n_basis_),
                "width": float(self.policy.basis_.width_),
            },
            "policy": "per-phase" if self.per_phase else "pooled",
            "baselines": sorted(self.baselines),
            "units": self.metadata.get("units", {}),
            "metadata": self.metadata,
            "training_summary": self.training_summary,
        }
        arrays["meta.json"] = np.frombuffer(json.dumps(meta, default=json_default).encode(), dtype=np.uint8)
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        return atomic_write(path, buf.getvalue())

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> ReferencePolicy:
        """Read a file written by :meth:`save`.

        Raises
        ------
        InputError
            For a truncated, foreign or newer-version file, naming the file and the problem.
        FileNotFoundError
            For a missing file.
        """
        raw = Path(path).read_bytes()
        try:
            with np.load(io.BytesIO(raw), allow_pickle=False) as npz:
                arrays = {k: npz[k] for k in npz.files}
        except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError) as exc:
            raise InputError(
                f"{path}: not a readable exoctrl reference file (truncated or not an npz archive: {exc})"
            ) from None
        if "meta.json" not in arrays:
            raise InputError(f"{path}: not an exoctrl reference file (no meta.json inside)")
        try:
            meta = json.loads(arrays.pop("meta.json").tobytes().decode())
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise InputError(f"{path}: damaged meta.json ({exc})") from None
        if not isinstance(meta, dict) or meta.get("format") != FORMAT:
            found = meta.get("format") if isinstance(meta, dict) else None
            raise InputError(f"{path}: not an exoctrl reference file (format {found!r}, expected {FORMAT!r})")
        version = meta.get("format_version")
        if not isinstance(version, int) or version < 1:
            raise InputError(f"{path}: invalid format_version {version!r}")
        missing = [] if version >= 2 else ["support", "constraints", "normative curves", "score calibration"]
        if version > FORMAT_VERSION:
            raise InputError(
                f"{path}: written by a newer exoctrl (format version {version}; this version reads "
                f"up to {FORMAT_VERSION})"
            )
        kind = meta.get("policy", "pooled")
        if kind not in ("pooled", "per-phase"):
            raise InputError(f"{path}: unknown policy kind {kind!r} in meta.json (pooled or per-phase)")
        try:
            policy = (
                PerPhasePolicy.from_state(_prefixed(arrays, "policy/"), len(meta["phase_boundaries"]))
                if kind == "per-phase"
                else NullspacePolicy.from_state(_prefixed(arrays, "policy/"))
            )
            baselines = {
                name: DirectPolicy.from_state(name, _prefixed(arrays, f"baseline/{name}/"))
                for name in meta["baselines"]
            }
            ref = cls(
                policy,
                variance=meta["variance"],
                phase_boundaries=check_phase_boundaries(meta["phase_boundaries"]),
                nullspace_spread=arrays["nullspace_spread"],
                baselines=baselines,
                metadata=meta["metadata"],
                training_summary=meta["training_summary"],
                constraint_dim=meta["constraint_dim"],
                support=StateSupport.from_state(_prefixed(arrays, "support/")) if version >= 2 else None,
                missing=missing,
                nullspace_band=arrays.get("nullspace_band"),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"{path}: damaged reference file (missing or bad entry {exc})") from None
        each = policy.policies_ if ref.per_phase else [policy]
        if (
            any(p.weights_.shape != (meta["action_dim"], p.basis_.n_basis_) for p in each)
            or ref.nullspace_spread.shape != (ref.n_phases,)
            or (ref.nullspace_band is not None and ref.nullspace_band.shape != (BAND_BINS,))
        ):
            raise InputError(f"{path}: damaged reference file (array shapes do not match meta.json)")
        return ref


def _prefixed(arrays: Mapping[str, np.ndarray], prefix: str) -> dict[str, np.ndarray]:
    out = {k[len(prefix) :]: v for k, v in arrays.items() if k.startswith(prefix)}
    if not out:
        raise KeyError(prefix.rstrip("/"))
    return out


def _basis_size(n_basis: int, X: np.ndarray) -> int:
    """Return ``n_basis``, or fewer RBFs where there are fewer than two distinct states per RBF.

    A few averaged cycles thus get a smaller basis rather than a refusal.
    """
    return max(1, min(n_basis, len(np.unique(X, axis=0)) // 2))


def projection_errors(uns_hat: np.ndarray, pi_ref: np.ndarray, p: int, where: str) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 8 projection of one (subject, phase) and the squared nullspace errors |u_ns - N_hat pi_ref|^2."""
    N_hat = estimate_projection(uns_hat, p, where=where)
    return N_hat, ((uns_hat - pi_ref @ N_hat.T) ** 2).sum(axis=1)


def learn_reference(
    X: object,
    U: object,
    groups: object,
    *,
    phase_boundaries: tuple[float, ...] = DEFAULT_PHASE_BOUNDARIES,
    n_basis: int | str = "auto",
    random_state: int = 0,
    metadata: dict[str, Any] | None = None,
    policy_n_basis: int = 100,
    policy_max_samples: int = 30000,
    constraint_dim: int = 1,
    n_jobs: int = 2,
    constraints: str = "learned",
    task_rows: object = None,
    leave_one_out: bool = False,
    fractions: object = None,
    drop_unidentifiable: bool = True,
    component_options: dict[str, Any] | None = None,
    policy_per_phase: bool = False,
) -> ReferencePolicy:
    """Algorithm 1: Step 1 (Eq. 5) per (subject, phase) group, then Step 2 (Eq. 7) on the pooled components.

    X (n, d) states, U (n, m) actions, ``groups`` (n, 2): per sample (subject id, phase index k); subject ids
    may be ints or strings. ``constraints`` says where A_k comes from (``exoctrl.learning.constraints``):
    ``learned`` (the paper: Step 1 per group, Eq. 8 for the projections), ``kinematic`` (u_ns = N(x) u from
    the known unit ``task_rows`` (n, m), no Step 1) or ``auto`` (learned where Step 1 identifies the group,
    kinematic otherwise). ``n_basis`` is Step 1's (``"auto"``: held-out choice per group), ``policy_n_basis``
    Step 2's and the RBF baseline's (fewer where there are fewer than two distinct samples per RBF); both
    use a random subset (drawn from ``random_state``) of at most ``policy_max_samples`` samples. With
    ``learned``, groups whose component is not identifiable (see :class:`NullspaceComponent`) are left out
    of Step 2 when ``drop_unidentifiable`` (listed in ``training_summary["excluded"]``). The direct-learning
    baselines (Eq. 3, linear and RBF) are fitted on
    the same (X, U). ``policy_per_phase`` fits Step 2 per phase k instead of pooled (:class:`PerPhasePolicy`: one
    pi_k(x) each, so that the flows of terminal swing and loading response, which meet on the hip-knee plane,
    are not averaged). ``leave_one_out`` adds ``training_summary["loo_apd"]``: each subject's APD (Eq. 9)
    against a Step 2 refitted without them (what Algorithm 2 gives a new healthy person, up to Step 1's
    refit). ``fractions`` (n,) each sample's gait-cycle fraction adds the phase-resolved
    ``nullspace_band`` (from the leave-one-subject-out errors when ``leave_one_out``). ``n_jobs`` threads
    fit the groups; every group is seeded from ``random_state`` and its position,
    so results do not depend on ``n_jobs``. The reference also stores its training support
    (:class:`StateSupport`).
    """
    t0 = time.perf_counter()
    bounds = check_phase_boundaries(phase_boundaries)
    X, U = pair(X, U)
    rows = check_constraints(constraints, task_rows, X.shape[0], U.shape[1])
    subjects, phases = parse_groups(groups, X.shape[0], len(bounds))
    if fractions is not None:
        frac = np.asarray(fractions, dtype=float)
        if frac.shape != (X.shape[0],) or not np.all((frac >= 0.0) & (frac < 1.0)):
            raise InputError(
                f"fractions: need one gait-cycle fraction in [0, 1) per sample ({X.shape[0]}), got shape {frac.shape}"
            )
    meta = {"units": {"x": "rad", "u": "rad/s"}, **(metadata or {})}
    try:
        json.dumps(meta, default=json_default)
    except (TypeError, ValueError) as exc:
        raise InputError(f"metadata: not JSON-serialisable ({exc})") from None
    subj_arr = np.asarray(subjects, dtype=object)
    keys = sorted({(s, int(k)) for s, k in zip(subjects, phases)}, key=lambda sk: (sk[0], sk[1]))
    index = {key: np.flatnonzero((subj_arr == key[0]) & (phases == key[1])) for key in keys}
    for (s, k), idx in index.items():
        if len(idx) < 2:
            raise InputError(f"group subject {s!r}, phase {k}: {len(idx)} sample, need at least 2")
    seeds = np.random.SeedSequence(random_state).spawn(len(keys))
    opts = component_options or {}

    def fit_group(i: int) -> NullspaceComponent | str:
        s, k = keys[i]
        comp = NullspaceComponent(n_basis, random_state=np.random.default_rng(seeds[i]), warn=False, **opts)
        where = f"subject {s!r}, phase {k}"
        try:
            return comp.fit(X[index[keys[i]]], U[index[keys[i]]], where=where)
        except InputError as exc:
            if constraints == "learned":
                raise
            return str(exc)  # auto: a group too small for Step 1 takes the kinematic route

    with single_threaded_blas():
        if constraints == "kinematic":
            components: list[NullspaceComponent | str] = ["kinematic constraints chosen"] * len(keys)
        else:
            with ThreadPoolExecutor(max_workers=max(1, n_jobs)) as pool:
                components = list(pool.map(fit_group, range(len(keys))))
        source = {
            key: ("learned" if isinstance(c, NullspaceComponent) and (c.identifiable_ or rows is None) else "kinematic")
            for key, c in zip(keys, components)
        }
        for (s, k), comp in zip(keys, components):  # warned here: warnings machinery is not thread-safe
            if isinstance(comp, NullspaceComponent) and not comp.identifiable_:
                tail = "; its kinematic constraint is used instead" if rows is not None else ""
                warnings.warn(
                    comp.identifiability_message(f"subject {s!r}, phase {k}") + tail,
                    IdentifiabilityWarning,
                    stacklevel=2,
                )
        uns_hat = np.empty_like(U)
        for key, comp in zip(keys, components):
            idx = index[key]
            uns_hat[idx] = (
                comp.predict(X[idx]) if source[key] == "learned" else known_nullspace_component(U[idx], rows[idx])
            )
        used = [
            key
            for key, comp in zip(keys, components)
            if source[key] == "kinematic" or comp.identifiable_ or not drop_unidentifiable
        ]
        if not used:
            raise InputError(
                "learn_reference: no group's nullspace component is identifiable (b barely varies "
                "at similar states in every (subject, phase)); use constraints='kinematic' or "
                "'auto', or see the IdentifiabilityWarnings"
            )
        mask = np.zeros(len(U), dtype=bool)
        for key in used:
            mask[index[key]] = True

        def fit_policy(fit_mask: np.ndarray) -> NullspacePolicy | PerPhasePolicy:
            fit_rows = np.flatnonzero(fit_mask)
            if len(fit_rows) > policy_max_samples:  # Eq. 7 has m x J unknowns: 30k samples pin 200 of them down
                fit_rows = np.sort(
                    np.random.default_rng(random_state).choice(fit_rows, policy_max_samples, replace=False)
                )
            if not policy_per_phase:
                return NullspacePolicy(_basis_size(policy_n_basis, X[fit_rows]), random_state=random_state).fit(
                    X[fit_rows], uns_hat[fit_rows]
                )
            size = min(_basis_size(policy_n_basis, X[fit_rows[phases[fit_rows] == k]]) for k in range(len(bounds)))
            return PerPhasePolicy(len(bounds), n_basis=size, random_state=random_state).fit(
                X[fit_rows], uns_hat[fit_rows], phases[fit_rows]
            )

        def predict_all(pi: NullspacePolicy | PerPhasePolicy) -> np.ndarray:
            return pi.predict(X, phases) if policy_per_phase else pi.predict(X)

        projections = {
            key: estimate_projection(uns_hat[index[key]], constraint_dim, where=f"subject {key[0]!r}, phase {key[1]}")
            for key in keys
            if source[key] == "learned"
        }  # Eq. 8 from u_ns alone

        def project(pi: np.ndarray, key: tuple[str, int]) -> np.ndarray:
            """N pi of a group: the known N(x) per sample, or the group's Eq. 8 estimate."""
            idx = index[key]
            return known_nullspace_component(pi, rows[idx]) if source[key] == "kinematic" else pi @ projections[key].T

        def errors(pi: np.ndarray, key: tuple[str, int]) -> np.ndarray:
            return ((uns_hat[index[key]] - project(pi, key)) ** 2).sum(axis=1)

        def sigma2(pi: np.ndarray, fit_mask: np.ndarray) -> float:
            """Compute Eq. 9's sigma^2.

            With known constraints pi_ref is identified only inside each sample's nullspace (Eq. 7 sees N pi;
            its task-space part is the ridge's choice), so the variance is taken of the identified part
            N pi_ref; ``learned`` keeps the paper's variance of pi_ref.
            """
            if constraints == "learned":
                return float(pi[fit_mask].var(axis=0).sum())
            projected = np.zeros_like(pi)
            for key in used:
                projected[index[key]] = project(pi[index[key]], key)
            return float(projected[fit_mask].var(axis=0).sum())

        policy = fit_policy(mask)
        pi_ref = predict_all(policy)
        variance = sigma2(pi_ref, mask)
        if not variance > 0:
            raise InputError("learn_reference: the learnt policy is constant over the training states")
        sq_err = np.zeros(len(U))
        group_rows = []
        for key, comp in zip(keys, components):
            idx = index[key]
            sq_err[idx] = errors(pi_ref[idx], key)
            learned = isinstance(comp, NullspaceComponent)
            group_rows.append(
                {
                    "subject": key[0],
                    "phase": key[1],
                    "n_samples": int(len(idx)),
                    "constraints": source[key],
                    "n_basis": int(comp.n_basis_) if learned else None,
                    "eq5_objective": comp.objective_ if learned else None,
                    "task_variation": comp.task_variation_ if learned else None,
                    "task_fraction": comp.task_fraction_ if learned else None,
                    "ambiguity": comp.ambiguity_ if learned else None,
                    "identifiable": bool(comp.identifiable_) if learned else None,
                    "kinematic_reason": None
                    if source[key] == "learned"
                    else ("Step 1: not identifiable" if learned else comp),
                    "nullspace_error_rms": float(np.sqrt(sq_err[idx].mean())),
                }
            )
        spread = np.array(
            [
                np.sqrt(sq_err[mask & (phases == k)].mean()) if np.any(mask & (phases == k)) else 0.0
                for k in range(len(bounds))
            ]
        )
        subject_apd = {
            s: float(sq_err[mask & (subj_arr == s)].mean() / variance)
            for s in sorted(set(subjects))
            if np.any(mask & (subj_arr == s))
        }
        loo_apd = {}
        band_sq_err = sq_err.copy()  # replaced by each subject's error against pi_ref without them
        if leave_one_out:
            for s in sorted(set(subjects)):
                own = subj_arr == s
                if not np.any(mask & ~own) or not np.any(mask & own):
                    continue
                pi_loo = predict_all(fit_policy(mask & ~own))
                var_loo = sigma2(pi_loo, mask & ~own)
                total = 0.0
                for key in used:
                    if key[0] == s:
                        band_sq_err[index[key]] = err = errors(pi_loo[index[key]], key)
                        total += float(err.sum())
                loo_apd[s] = total / (int((mask & own).sum()) * var_loo)
        band = None if fractions is None else band_quantiles(np.sqrt(band_sq_err[mask]), frac[mask])
        support = StateSupport.fit(X[mask], phases[mask], subj_arr[mask], len(bounds), random_state)
        base_rows = np.random.default_rng(random_state).permutation(len(U))[:policy_max_samples]
        baselines = {
            "linear": DirectPolicy("linear").fit(X, U),
            "rbf": DirectPolicy(
                "rbf", n_basis=_basis_size(policy_n_basis, X[base_rows]), random_state=random_state
            ).fit(X[base_rows], U[base_rows]),
        }
    summary = {
        "subjects": sorted(set(subjects)),
        "n_samples": int(len(U)),
        # the mean training state (rad), per bin of the cycle when the fractions are known: what an assessment with
        # offsets aligned moves each recorded leg onto (GaitArrays.offsets_aligned)
        "state_curve": binned_means(X[mask], None if fractions is None else frac[mask]),
        "constraints": constraints,
        "variance_of": "pi_ref" if constraints == "learned" else "N pi_ref",
        "groups": group_rows,
        "excluded": [{"subject": s, "phase": k} for s, k in keys if (s, k) not in set(used)],
        "subject_apd": subject_apd,
        "loo_apd": loo_apd,
        "step2": {
            "policy": "per-phase" if policy_per_phase else "pooled",
            "n_basis": int(policy.basis_.n_basis_),
            "n_skipped": int(sum(p.n_skipped_ for p in policy.policies_) if policy_per_phase else policy.n_skipped_),
            "regularisation": (policy.policies_[0] if policy_per_phase else policy).regularisation,
        },
        "seconds": time.perf_counter() - t0,
        "random_state": random_state,
    }
    return ReferencePolicy(
        policy,
        variance=variance,
        phase_boundaries=bounds,
        nullspace_spread=spread,
        baselines=baselines,
        metadata=meta,
        training_summary=summary,
        constraint_dim=constraint_dim,
        support=support,
        nullspace_band=band,
    )


def cycle_bins(fraction: np.ndarray, n_bins: int = BAND_BINS) -> np.ndarray:
    """Index of each gait-cycle fraction's bin among ``n_bins`` equal bins of [0, 1) (1.0 in the last)."""
    return np.minimum((np.asarray(fraction) * n_bins).astype(np.int64), n_bins - 1)


def binned_means(values: np.ndarray, fraction: np.ndarray | None) -> list[list[float | None]]:
    """Mean of ``values`` (n, d) in each of ``BAND_BINS`` equal bins of the cycle (None in an empty bin's row).

    Without fractions, one row: the mean over all samples.
    """
    if fraction is None:
        return [values.mean(axis=0).tolist()]
    bins = cycle_bins(fraction)
    return [
        values[bins == b].mean(axis=0).tolist() if np.any(bins == b) else [None] * values.shape[1]
        for b in range(BAND_BINS)
    ]


def band_quantiles(error: np.ndarray, fraction: np.ndarray) -> np.ndarray:
    """Take the ``BAND_QUANTILE`` of ``error`` in each of ``BAND_BINS`` equal bins of the cycle.

    An empty bin takes its nearest non-empty neighbour's value (bins wrap around: 0 % follows 100 %).
    """
    bins = cycle_bins(fraction)
    filled = np.flatnonzero(np.bincount(bins, minlength=BAND_BINS))
    values = {b: float(np.quantile(error[bins == b], BAND_QUANTILE)) for b in filled}
    gap = np.abs(np.arange(BAND_BINS)[:, None] - filled[None, :])
    nearest = filled[np.argmin(np.minimum(gap, BAND_BINS - gap), axis=1)]
    return np.array([values[b] for b in nearest])
