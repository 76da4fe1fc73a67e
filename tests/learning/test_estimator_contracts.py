"""scikit-learn habits of the learning estimators: keyword-only hyperparameters checked in fit with an error
naming them, a not-fitted error before fit, saved and loaded objects keep their hyperparameters."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from exoctrl.errors import InputError, NotFittedError
from exoctrl.learning import DirectPolicy, NullspaceComponent, NullspacePolicy, RBFBasis, make_toy_set

TOY = make_toy_set(300, policy="limit-cycle", random_state=0)


@pytest.mark.parametrize(
    "make,call",
    [
        (lambda: NullspaceComponent(), lambda e: e.predict(TOY.X)),
        (lambda: NullspacePolicy(), lambda e: e.predict(TOY.X)),
        (lambda: NullspacePolicy(), lambda e: e.state()),
        (lambda: RBFBasis(), lambda e: e.transform(TOY.X)),
        (lambda: DirectPolicy("rbf"), lambda e: e.predict(TOY.X)),
        (lambda: DirectPolicy(), lambda e: e.difference(TOY.X, TOY.U)),
    ],
)
def test_use_before_fit_is_a_not_fitted_error(make, call):
    estimator = make()
    with pytest.raises(NotFittedError, match=f"{type(estimator).__name__} is not fitted yet"):
        call(estimator)
    with pytest.raises(AttributeError):  # scikit-learn's NotFittedError is an AttributeError too
        call(estimator)


@pytest.mark.parametrize(
    "make,name",
    [
        (lambda: NullspaceComponent(init="al"), "init"),
        (lambda: NullspaceComponent(n_restarts=-1), "n_restarts"),
        (lambda: NullspaceComponent(n_basis=0), "n_basis"),
        (lambda: NullspaceComponent(n_basis="many"), "n_basis"),
        (lambda: NullspaceComponent(candidates=()), "candidates"),
        (lambda: NullspaceComponent(tol=0.0), "tol"),
        (lambda: NullspacePolicy(regularisation=-1.0), "regularisation"),
        (lambda: NullspacePolicy(n_basis=2.5), "n_basis"),
        (lambda: NullspacePolicy(width="wide"), "width"),
        (lambda: DirectPolicy("rbf", n_basis=True), "n_basis"),
    ],
)
def test_bad_hyperparameters_name_themselves(make, name):
    estimator = make()
    with pytest.raises(InputError, match=f"{type(estimator).__name__}: {name}="):
        estimator.fit(TOY.X, TOY.U)


@settings(max_examples=40, deadline=None)
@given(
    st.one_of(st.integers(-5, 0), st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=3), st.booleans())
)
def test_n_restarts_out_of_range_is_refused(value):
    if isinstance(value, int) and not isinstance(value, bool) and value >= 0:
        return  # 0 restarts is valid
    with pytest.raises(InputError, match="n_restarts"):
        NullspaceComponent(n_restarts=value).fit(TOY.X, TOY.U)


def test_hyperparameters_are_keyword_only():
    with pytest.raises(TypeError):
        NullspaceComponent("auto", 2)
    with pytest.raises(TypeError):
        RBFBasis(9, "grid")
    with pytest.raises(TypeError):
        NullspacePolicy(100, 1e-3)


def test_a_saved_policy_keeps_its_hyperparameters():
    policy = NullspacePolicy(16, regularisation=1e-2, width_factor=2.5, min_norm=1e-2, random_state=0)
    policy.fit(TOY.X, TOY.U)
    again = NullspacePolicy.from_state(policy.state())
    assert (again.regularisation, again.width_factor, again.min_norm, again.width) == (1e-2, 2.5, 1e-2, "auto")
    np.testing.assert_allclose(again.predict(TOY.X), policy.predict(TOY.X))
    base = DirectPolicy("rbf", n_basis=9, regularisation=1e-3).fit(TOY.X, TOY.U)
    assert DirectPolicy.from_state("rbf", base.state()).regularisation == 1e-3
