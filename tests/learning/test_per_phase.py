"""Step 2 per phase (``PerPhasePolicy``, ``learn_reference(policy_per_phase=True)``) against ground truth.

The synthetic walk has two phases whose true policies are opposite flows over the same states, as the
healthy orbit's terminal swing and loading response are on the hip-knee plane: one pooled pi(x) cannot
represent both, one pi_k per phase can.
"""

from __future__ import annotations

import types

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from exoctrl.control.config import AssistConfig
from exoctrl.control.constraints import PhaseConstraints
from exoctrl.control.corrections import NullspaceCorrection
from exoctrl.errors import InputError
from exoctrl.learning import PerPhasePolicy, ReferencePolicy, learn_reference

BOUNDS = (0.0, 0.5)


def _pi(x: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Phase 0: a smooth flow; phase 1: the same flow reversed, at the same states."""
    flow = np.column_stack([1.0 + 0.5 * x[:, 1], 0.6 - 0.8 * x[:, 0] + 0.3 * x[:, 1]])
    return np.where((k == 0)[:, None], flow, -flow)


def _walk(seed: int = 0, n: int = 1600):
    """States in one region for both phases, a random unit task row per sample, u = a b + N pi_k(x)."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-0.5, 0.5, size=(n, 2))
    k = np.repeat([0, 1], n // 2)
    t = rng.uniform(0.0, np.pi, n)
    a = np.column_stack([np.cos(t), np.sin(t)])
    b = rng.normal(0.0, 1.0, n)
    pi = _pi(x, k)
    u = a * b[:, None] + pi - a * (a * pi).sum(axis=1, keepdims=True)
    subjects = np.tile(np.repeat([0, 1, 2, 3], n // 8), 2)
    return x, u, np.column_stack([subjects, k]), a, k


def _nullspace_error(ref: ReferencePolicy, x, a, k) -> list[float]:
    """Per phase: mean |N (pi_hat - pi)|^2 / mean |N pi|^2 with the true N, on fresh states."""
    out = []
    for phase in (0, 1):
        m = k == phase
        d = ref.predict(x[m], k[m]) - _pi(x[m], k[m])
        pi = _pi(x[m], k[m])
        nd = d - a[m] * (a[m] * d).sum(axis=1, keepdims=True)
        npi = pi - a[m] * (a[m] * pi).sum(axis=1, keepdims=True)
        out.append(float((nd**2).sum(axis=1).mean() / (npi**2).sum(axis=1).mean()))
    return out


def _learn(per_phase: bool) -> ReferencePolicy:
    x, u, groups, a, _ = _walk(0)
    return learn_reference(
        x, u, groups, phase_boundaries=BOUNDS, constraints="kinematic", task_rows=a, policy_per_phase=per_phase
    )


@pytest.fixture(scope="module")
def per_phase() -> ReferencePolicy:
    return _learn(True)


def test_per_phase_recovers_opposite_flows_pooled_cannot(per_phase):
    x, _, _, a, k = _walk(1)  # states and rows it never saw
    assert per_phase.per_phase and per_phase.training_summary["step2"]["policy"] == "per-phase"
    assert max(_nullspace_error(per_phase, x, a, k)) < 0.02
    # the pooled Eq. 7 averages the two flows towards zero: no better than predicting nothing
    assert min(_nullspace_error(_learn(False), x, a, k)) > 0.5


def test_save_load_and_one_state_prediction(per_phase, tmp_path):
    path = per_phase.save(tmp_path / "pp.exo")
    back = ReferencePolicy.load(path)
    assert back.per_phase
    x, _, _, _, k = _walk(2, n=40)
    np.testing.assert_array_equal(back.predict(x, k), per_phase.predict(x, k))
    out = np.empty(2)
    for xi, ki in zip(x, k):
        np.testing.assert_allclose(back.predict_one(xi, out, k=int(ki)), _pi(xi[None], np.array([ki]))[0], atol=0.3)
        np.testing.assert_allclose(back.predictor(int(ki))(xi), back.predict(xi[None], [ki])[0], rtol=1e-12)
    with pytest.raises(InputError, match="one policy per phase"):
        back.predict(x)
    with pytest.raises(InputError, match="one policy per phase"):
        back.predict_one(x[0])
    with pytest.raises(InputError, match="integers in 0..1"):
        back.predict(x, np.full(len(x), 2))


def test_a_damaged_phase_policy_is_named(per_phase, tmp_path):
    import io

    with np.load(io.BytesIO(per_phase.save(tmp_path / "pp.exo").read_bytes())) as npz:
        arrays = {k: npz[k] for k in npz.files}
    arrays["policy/k1/weights"] = arrays["policy/k1/weights"][:, :-1]  # phase 1 one RBF short
    np.savez(tmp_path / "damaged.npz", **arrays)
    (tmp_path / "damaged.npz").rename(tmp_path / "damaged.exo")
    with pytest.raises(InputError, match=r"damaged\.exo: damaged reference file"):
        ReferencePolicy.load(tmp_path / "damaged.exo")


def test_controller_corrects_towards_the_phase_own_flow(per_phase):
    """At one state the two phases' flows are opposite; the correction follows the phase the leg is in."""
    cons = PhaseConstraints.from_angles([0.3, 0.3])
    cfg = AssistConfig(gain=(1.0,), deadband=(0.0,), boundary_fade=0.0, forgetting=False)
    corr = NullspaceCorrection(per_phase, cons, cfg)
    n = np.array([-np.sin(0.3), np.cos(0.3)])  # the nullspace of a = (cos 0.3, sin 0.3)
    x = np.array([0.1, -0.2, 0.1, -0.2])
    sensors = types.SimpleNamespace(q=x, qd=np.zeros(4))
    phase = types.SimpleNamespace(fraction=0.2, stride_frequency=1.0)
    rows, err, out = np.zeros(4), np.zeros(2), np.zeros(4)
    for k_left, k_right in ((0, 1), (1, 0)):
        assert corr.target(sensors, phase, k_left, k_right, out, rows, err)
        for leg, k in ((0, k_left), (1, k_right)):
            truth = float(n @ _pi(x[None, 2 * leg : 2 * leg + 2], np.array([k]))[0])
            got = float(n @ out[2 * leg : 2 * leg + 2])
            assert np.sign(got) == np.sign(truth) and abs(got - truth) < 0.2 * abs(truth)


def test_bad_input_named():
    x, u, groups, a, k = _walk(0, n=80)
    fitted = PerPhasePolicy(2, n_basis=5).fit(x, u, k)
    for states, phases, message in (
        (x, k + 0.5, "integers in 0..1"),
        (x, -k, "integers in 0..1"),
        (x, k[:-1], "need one per state"),
        (np.full((3, 2), np.nan), [0, 1, 0], "non-finite value"),
        (np.zeros((3, 3)), [0, 1, 0], "expected 2 columns"),
    ):
        with pytest.raises(InputError, match=message):
            fitted.predict(states, phases)
    with pytest.raises(InputError, match="phase 1: no sample"):
        PerPhasePolicy(2, n_basis=5).fit(x[k == 0], u[k == 0], k[k == 0])
    with pytest.raises(InputError, match="need one per sample"):
        PerPhasePolicy(2, n_basis=5).fit(x, u, k[:-1])


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0), st.integers(-2, 3)),
        min_size=1,
        max_size=12,
    )
)
@example(rows=[(0.0, 0.0, 0), (0.0, 0.0, 0)])  # a batch and a single row round differently (found by CI)
def test_predict_is_each_phase_own_policy_and_refuses_other_phases(per_phase, rows):
    """Any states (beyond the training region too) and phase labels: in 0..K-1 each row is its phase's pi_k; any other
    label is refused, naming the range."""
    x = np.array([r[:2] for r in rows])
    k = np.array([r[2] for r in rows])
    if np.all((k >= 0) & (k < 2)):
        got = per_phase.predict(x, k)
        for xi, ki, g in zip(x, k, got):
            np.testing.assert_allclose(g, per_phase.policy.policies_[ki].predict(xi[None])[0], rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(per_phase.predict_one(xi, k=int(ki)), g, rtol=1e-12, atol=1e-12)
    else:
        with pytest.raises(InputError, match="integers in 0..1"):
            per_phase.predict(x, k)
