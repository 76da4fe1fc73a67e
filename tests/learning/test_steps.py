"""Step 1 (Eq. 5), Step 2 (Eq. 7), Eq. 8 and the metrics against ground truth."""

import warnings

import numpy as np
import pytest

from exoctrl.errors import InputError
from exoctrl.learning import (
    IdentifiabilityWarning,
    NullspaceComponent,
    NullspacePolicy,
    angle_difference,
    constraint_angle,
    estimate_projection,
    make_toy_set,
    ncpe,
    npe,
    nppe,
    nullspace_projection,
    nupe,
    unit_constraint,
)


@pytest.mark.parametrize("policy", ["linear", "limit-cycle", "point-attractor"])
def test_step1_recovers_the_true_nullspace_component(policy):
    train = make_toy_set(500, policy=policy, random_state=11)
    theta = constraint_angle(train.N[0])
    test = make_toy_set(500, policy=policy, random_state=12, theta=theta)
    comp = NullspaceComponent(random_state=0).fit(train.X, train.U)
    assert comp.identifiable_
    err = nupe(test.u_ns, comp.predict(test.X))
    assert err < 0.01
    assert err < 0.05 * nupe(test.u_ns, test.U)  # far better than echoing u (which includes A^+ b)


def test_direct_regression_alone_is_not_the_answer_when_b_has_a_mean():
    # u = A^T (1 + U[-1, 1]) + N pi: the mean task part A^T must be removed by Eq. 5
    rng = np.random.default_rng(5)
    X = rng.uniform(-1, 1, (500, 2))
    A = unit_constraint(0.4)
    N = nullspace_projection(A)
    pi = make_toy_set(1, random_state=0).pi
    u_ns = pi(X) @ N.T
    U = (1.0 + rng.uniform(-1, 1, (500, 1))) * A + u_ns + rng.normal(scale=0.01, size=(500, 2))
    comp = NullspaceComponent(random_state=0).fit(X, U)
    assert nupe(u_ns, comp.predict(X)) < 0.01
    assert comp.n_basis_ in (16, 36, 64, 100)


def test_unidentifiable_data_warns_and_says_so():
    # b is the same at every state: every v on the Thales circle of u fits, Eq. 5 cannot separate
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (400, 2))
    A = unit_constraint(1.0)
    U = 1.5 * A + make_toy_set(1, random_state=0).pi(X) @ nullspace_projection(A).T
    U += rng.normal(scale=0.005, size=U.shape)
    with pytest.warns(IdentifiabilityWarning, match="not identifiable in subject 'S1', phase 0"):
        comp = NullspaceComponent(n_basis=16, random_state=0).fit(X, U, where="subject 'S1', phase 0")
    assert not comp.identifiable_
    assert comp.task_variation_ < comp.min_task_variation
    assert np.isfinite(comp.predict(X)).all()


def test_identifiable_data_does_not_warn():
    data = make_toy_set(300, random_state=3)
    with warnings.catch_warnings():
        warnings.simplefilter("error", IdentifiabilityWarning)
        comp = NullspaceComponent(n_basis=16, random_state=0).fit(data.X, data.U)
    assert comp.identifiable_ and comp.task_variation_ > 10 and comp.ambiguity_ < 0.01


def test_step2_recovers_the_policy_from_per_point_constraints():
    train = make_toy_set(500, constraint="per-point", random_state=21)
    test = make_toy_set(500, constraint="per-point", random_state=22)
    pol = NullspacePolicy(random_state=0).fit(train.X, train.U)
    pred = pol.predict(test.X)
    assert nupe(test.pi(test.X), pred) < 0.02
    assert ncpe(test.pi(test.X), pred, test.N) < 0.01
    out = np.empty(2)
    assert pol.predict_one(test.X[3], out) is out
    np.testing.assert_allclose(out, pred[3], atol=1e-12)


def test_step2_skips_zero_nullspace_components_instead_of_dividing_by_zero():
    train = make_toy_set(300, constraint="per-point", random_state=2)
    Uns = train.U.copy()
    Uns[:20] = 0.0
    pol = NullspacePolicy(n_basis=36, random_state=0).fit(train.X, Uns)
    assert pol.n_skipped_ == 20
    assert np.isfinite(pol.weights_).all()
    with pytest.raises(InputError, match="all 300 nullspace components are ~0"):
        NullspacePolicy(n_basis=16).fit(train.X, np.zeros_like(Uns))


@pytest.mark.parametrize("theta", [0.0, 0.3, 1.2, np.pi / 2, 2.9])
def test_grid_and_exact_projection_agree_with_the_true_angle(theta):
    rng = np.random.default_rng(int(theta * 10))
    N = nullspace_projection(unit_constraint(theta))
    Uns = rng.normal(size=(200, 2)) @ N.T  # noise-free nullspace components
    exact = estimate_projection(Uns, method="exact")
    grid = estimate_projection(Uns, method="grid")
    assert np.degrees(angle_difference(constraint_angle(exact), theta)) < 1e-6
    assert np.degrees(angle_difference(constraint_angle(grid), theta)) <= 0.05 + 1e-9
    assert np.degrees(angle_difference(constraint_angle(grid), constraint_angle(exact))) <= 0.05 + 1e-9


def test_exact_projection_recovers_a_2d_constraint_in_4d():
    rng = np.random.default_rng(7)
    A = rng.normal(size=(2, 4))
    N = nullspace_projection(A)
    Uns = rng.normal(size=(300, 4)) @ N.T
    N_hat = estimate_projection(Uns, p=2)
    np.testing.assert_allclose(N_hat, N, atol=1e-10)
    np.testing.assert_allclose(A @ N_hat, 0.0, atol=1e-10)


def test_projection_input_errors():
    with pytest.raises(InputError, match="needs m = 2 and p = 1"):
        estimate_projection(np.ones((5, 3)), method="grid")
    with pytest.raises(InputError, match="p must be in 1..1"):
        estimate_projection(np.ones((5, 2)), p=2)
    with pytest.raises(InputError, match="all nullspace components are zero"):
        estimate_projection(np.zeros((5, 2)))


def test_metrics_by_hand():
    F = np.array([[1.0, 0.0], [3.0, 0.0]])  # total variance 1
    Fp = np.array([[1.0, 1.0], [3.0, -1.0]])
    assert nupe(F, Fp) == pytest.approx(1.0)
    N = np.array([[1.0, 0.0], [0.0, 0.0]])  # the error lies in the constrained direction: invisible
    assert ncpe(F, Fp, N) == pytest.approx(0.0)
    assert nppe(F @ N.T, N, F) == pytest.approx(0.0)
    assert nppe(np.zeros_like(F), N, F) == pytest.approx((1 + 9) / 2 / 1.0)
    U = np.array([[1.0, 1.0], [-1.0, 1.0]])  # var: (1 + 0) = 1
    Uh = np.array([[1.0, 0.0], [0.0, 2.0]])  # P u = (1, 0) and (0, 1): errors 0 and 1
    assert npe(U, Uh) == pytest.approx(0.5)
    with pytest.raises(InputError, match="zero variance"):
        nupe(np.ones((3, 2)), np.zeros((3, 2)))
