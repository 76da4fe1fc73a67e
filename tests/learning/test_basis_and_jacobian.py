"""RBF features and the Eq. 5 derivatives, against hand-computed values and finite differences."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from exoctrl.errors import InputError
from exoctrl.learning import RBFBasis, eq5_jacobian, eq5_residuals
from exoctrl.learning.step1 import eq5_normal_equations, levenberg_marquardt


def test_features_are_normalised_gaussians_by_hand():
    basis = RBFBasis(n_basis=2, width=0.5).fit(np.array([[0.0], [1.0], [0.5]]))
    basis.centres_ = np.array([[0.0], [1.0]])  # fix the centres to compute by hand
    basis._set_scratch()
    k0, k1 = np.exp(-(0.3**2) / (2 * 0.25)), np.exp(-(0.7**2) / (2 * 0.25))
    np.testing.assert_allclose(basis.transform([[0.3]]), [[k0 / (k0 + k1), k1 / (k0 + k1)]], rtol=1e-12)


def test_width_rule_on_a_unit_grid():
    X = np.stack(np.meshgrid(np.arange(3.0), np.arange(3.0)), axis=-1).reshape(-1, 2)
    basis = RBFBasis(9, centres="grid").fit(X)
    assert basis.n_basis_ == 9
    assert basis.width_ == pytest.approx(2.0)  # factor 2 x nearest-centre distance 1
    wide = RBFBasis(9, centres="grid", width="mean-distance").fit(X)
    d = np.sqrt(((basis.centres_[:, None] - basis.centres_[None]) ** 2).sum(-1))
    assert wide.width_ == pytest.approx(d.mean())


def test_transform_one_matches_transform_and_far_states_stay_finite():
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (300, 2))
    basis = RBFBasis(25, random_state=0).fit(X)
    out = np.empty(basis.n_basis_)
    for x in [X[0], X[7], np.array([50.0, -80.0])]:
        got = basis.transform_one(x, out)
        assert got is out
        np.testing.assert_allclose(out, basis.transform(x[None])[0], atol=1e-12)
        assert np.isfinite(out).all() and out.sum() == pytest.approx(1.0)


def test_kmeans_centres_cover_separated_clusters():
    rng = np.random.default_rng(1)
    blobs = np.array([[0.0, 0.0], [5.0, 5.0], [-5.0, 5.0]])
    X = np.concatenate([b + 0.1 * rng.normal(size=(100, 2)) for b in blobs])
    c = RBFBasis(3, random_state=0).fit(X).centres_
    assert np.sort(np.linalg.norm(c[:, None] - blobs[None], axis=2).min(axis=0)).max() < 0.1


def test_fewer_distinct_samples_than_basis_functions():
    with pytest.raises(InputError, match="fewer than the 10 basis functions"):
        RBFBasis(10).fit(np.repeat(np.arange(5.0)[:, None], 3, axis=0))


def _problem(seed=0, n=40, J=6):
    rng = np.random.default_rng(seed)
    B = RBFBasis(J, random_state=0).fit(rng.uniform(-1, 1, (n, 2))).transform(rng.uniform(-1, 1, (n, 2)))
    return B, rng.normal(size=(n, 2)), rng.normal(size=2 * J)


def test_eq5_residual_is_projection_minus_model_by_hand():
    B = np.array([[1.0]])
    W = np.array([[2.0], [0.0]])  # v = (2, 0): P projects onto the first axis
    r = eq5_residuals(W, B, np.array([[3.0, 5.0]]))
    np.testing.assert_allclose(r, [[1.0, 0.0]])  # P u - v = (3, 0) - (2, 0)


def test_eq5_jacobian_matches_central_differences():
    B, U, w = _problem()
    jac = eq5_jacobian(w, B, U)
    h = 1e-6
    numeric = np.empty_like(jac)
    for j in range(w.size):
        e = np.zeros_like(w)
        e[j] = h
        numeric[:, j] = (eq5_residuals(w + e, B, U).ravel() - eq5_residuals(w - e, B, U).ravel()) / (2 * h)
    np.testing.assert_allclose(jac, numeric, rtol=1e-5, atol=1e-7)


def test_structured_normal_equations_equal_the_dense_jacobian_products():
    B, U, w = _problem(seed=3)
    H, g, cost = eq5_normal_equations(w, B, U)
    jac, r = eq5_jacobian(w, B, U), eq5_residuals(w, B, U).ravel()
    np.testing.assert_allclose(H, jac.T @ jac, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(g, jac.T @ r, rtol=1e-10, atol=1e-12)
    assert cost == pytest.approx(0.5 * r @ r)


def test_levenberg_marquardt_reaches_the_exact_solution_of_a_consistent_problem():
    # u = t a + v* with a _|_ v* constant: the minimiser of Eq. 5 is v = v* everywhere (cost 0)
    rng = np.random.default_rng(2)
    n = 200
    B = RBFBasis(4, random_state=0).fit(rng.uniform(-1, 1, (n, 2))).transform(rng.uniform(-1, 1, (n, 2)))
    v_star = np.array([0.6, 0.8])
    U = rng.uniform(-2, 2, (n, 1)) * np.array([0.8, -0.6]) + v_star
    W, cost, _ = levenberg_marquardt(B, U, np.full((2, 4), 0.3), 1e-15, max_iter=200, tol=1e-14)
    assert cost < 1e-12
    np.testing.assert_allclose(B @ W.T, np.broadcast_to(v_star, (n, 2)), atol=1e-5)


_BASIS = RBFBasis(36, random_state=0).fit(np.random.default_rng(5).uniform(-1, 2, (500, 2)))


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1e3, 1e3), min_size=2, max_size=2))
def test_features_stay_finite_and_normalised_for_any_reasonable_state(x):
    x = np.asarray(x)
    out = np.empty(_BASIS.n_basis_)
    _BASIS.transform_one(x, out)
    assert np.isfinite(out).all() and np.all(out >= 0) and out.sum() == pytest.approx(1.0)
    np.testing.assert_allclose(out, _BASIS.transform(x[None])[0], atol=1e-9)
