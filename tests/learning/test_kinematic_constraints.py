"""Ground truth for the kinematic constraint route, the planar leg chain, the support model and the indices."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from exoctrl.errors import InputError
from exoctrl.gait.indices import gait_profile_score, gait_variable_scores, partial_gvs
from exoctrl.kinematics import LegChain, nullspace
from exoctrl.learning import approximate_policy_difference, learn_reference
from exoctrl.learning.constraints import known_nullspace_component
from exoctrl.learning.support import StateSupport


def test_leg_chain_matches_hand_computed_ankle_and_pinocchio():
    chain = LegChain(0.4, 0.4, pelvic_tilt=0.0)
    np.testing.assert_allclose(chain.ankle(np.array([0.0, 0.0])), [0.0, -0.8], atol=1e-12)
    # hip 90 deg flexion, knee 90 deg: thigh forward, shank straight down from the knee
    np.testing.assert_allclose(chain.ankle(np.array([np.pi / 2, np.pi / 2])), [0.4, -0.4], atol=1e-12)
    pytest.importorskip("pinocchio")
    from sim.anthropometry import get_subject
    from sim.world import PELVIC_TILT, subject_dynamics

    subject = get_subject("S3")
    dyn = subject_dynamics(subject)
    twin = LegChain(subject.thigh_length, subject.shank_length, PELVIC_TILT)
    for q in np.random.default_rng(0).uniform(-0.4, 1.2, (20, 4)):
        pos, jac = dyn.feet(q)
        for leg, cols in ((0, slice(0, 2)), (1, slice(2, 4))):
            np.testing.assert_allclose(twin.ankle(q[cols]), pos[leg], atol=1e-8)
            np.testing.assert_allclose(twin.jacobian(q[cols]), jac[leg], atol=1e-8)


@settings(max_examples=60, deadline=None)
@given(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0), st.integers(0, 2))
def test_task_rows_are_the_finite_difference_jacobian_row(hip, knee, phase):
    chain = LegChain(0.42, 0.41)
    x = np.array([hip, knee])
    axis = (0, 1, 0)[phase]
    eps = 1e-6
    fd = np.array([(chain.ankle(x + eps * e)[axis] - chain.ankle(x - eps * e)[axis]) / (2 * eps)
                   for e in np.eye(2)])
    row = chain.task_rows(x, phase)
    if np.linalg.norm(fd) > 1e-3:
        assert abs(abs(row @ fd) - np.linalg.norm(fd)) < 1e-5  # same direction up to sign
        assert np.linalg.norm(nullspace(row) @ fd) < 1e-5


@pytest.mark.parametrize("thigh,shank", [(0.0, 0.4), (-0.3, 0.4), (0.4, 0.1), (float("nan"), 0.4)])
def test_impossible_segment_lengths_name_the_key(thigh, shank):
    with pytest.raises(InputError, match="thigh_length|shank_length"):
        LegChain(thigh, shank)


def _walk(rng, n, pi, rows_fn, task_speed):
    """Samples of u = A^+ b + N pi(x) with known unit rows a(x) and b drawn per sample (the paper's Eq. 2)."""
    X = rng.uniform([-0.3, 0.0], [0.5, 1.1], (n, 2))
    rows = rows_fn(X)
    b = task_speed * rng.uniform(0.5, 1.5, n)
    U = rows * b[:, None] + known_nullspace_component(pi(X), rows)
    return X, U, rows


def test_kinematic_reference_recovers_the_true_nullspace_policy_and_apd_ranks():
    rng = np.random.default_rng(0)
    chain = LegChain(0.42, 0.41)
    true_pi = lambda X: np.column_stack([np.cos(2 * X[:, 1]), -np.sin(X[:, 0]) + 0.5 * X[:, 1]])  # noqa: E731
    phase_of = lambda X: (X[:, 1] > 0.55).astype(int)  # noqa: E731
    rows_fn = lambda X: chain.task_rows(X, phase_of(X))  # noqa: E731
    parts = [_walk(rng, 800, true_pi, rows_fn, speed) for speed in (0.5, 1.0, 1.5, 0.8)]
    X = np.vstack([p[0] for p in parts])
    U = np.vstack([p[1] for p in parts])
    rows = np.vstack([p[2] for p in parts])
    groups = np.column_stack([np.repeat(np.arange(4), 800), phase_of(X)])
    ref = learn_reference(X, U, groups, constraints="kinematic", task_rows=rows, phase_boundaries=(0.0, 0.5),
                          leave_one_out=True, policy_n_basis=36)
    Xt = rng.uniform([-0.3, 0.0], [0.5, 1.1], (500, 2))
    Nt = nullspace(rows_fn(Xt))
    err = np.einsum("nij,nj->ni", Nt, ref.predict(Xt) - true_pi(Xt))
    truth = np.einsum("nij,nj->ni", Nt, true_pi(Xt))
    assert np.sqrt((err**2).sum(1).mean() / (truth**2).sum(1).mean()) < 0.05  # N pi_ref ~ N pi, unseen states
    assert all(g["constraints"] == "kinematic" and g["n_basis"] is None for g in ref.training_summary["groups"])
    assert set(ref.training_summary["loo_apd"]) == {"0", "1", "2", "3"}
    # a new healthy walker at another speed, and one with a different nullspace policy
    Xh, Uh, Rh = _walk(rng, 600, true_pi, rows_fn, 2.0)
    Xa, Ua, Ra = _walk(rng, 600, lambda X: true_pi(X) + np.array([0.6, -0.6]), rows_fn, 1.0)
    apd_h = approximate_policy_difference(Xh, Uh, phase_of(Xh), ref, constraints="kinematic", task_rows=Rh)
    apd_a = approximate_policy_difference(Xa, Ua, phase_of(Xa), ref, constraints="kinematic", task_rows=Ra)
    assert apd_h < 0.01 < 0.1 < apd_a
    # one phase only: no refusal, the other phase is reported as absent
    res = approximate_policy_difference(Xh[phase_of(Xh) == 0], Uh[phase_of(Xh) == 0], np.zeros((phase_of(Xh) == 0)
                                        .sum(), int), ref, constraints="kinematic", task_rows=Rh[phase_of(Xh) == 0],
                                        return_details=True)
    assert res.n_samples[1] == 0 and res.per_phase[1] is None and res.constraints == ["kinematic", None]


def test_auto_falls_back_to_kinematic_where_step1_cannot_run():
    rng = np.random.default_rng(1)
    chain = LegChain(0.42, 0.41)
    X, U, rows = _walk(rng, 14, lambda X: np.column_stack([X[:, 1], -X[:, 0]]), lambda X: chain.task_rows(X, 0),
                       1.0)
    groups = np.column_stack([np.repeat([0, 1], 7), np.zeros(14, int)])  # 7 samples: too few for Step 1
    ref = learn_reference(X, U, groups, constraints="auto", task_rows=rows, phase_boundaries=(0.0,),
                          policy_n_basis=9)
    assert {g["constraints"] for g in ref.training_summary["groups"]} == {"kinematic"}
    assert all(g["kinematic_reason"] for g in ref.training_summary["groups"])
    with pytest.raises(InputError, match="task_rows"):
        learn_reference(X, U, groups, constraints="kinematic", phase_boundaries=(0.0,))
    with pytest.raises(InputError, match="constraints"):
        learn_reference(X, U, groups, constraints="guess", phase_boundaries=(0.0,))


def test_support_flags_states_far_from_training_data():
    rng = np.random.default_rng(2)
    X = rng.normal(0.0, 0.1, (3000, 2))
    subjects = np.repeat(np.arange(3), 1000)
    support = StateSupport.fit(X, np.zeros(3000, int), subjects, 1)
    inside = rng.normal(0.0, 0.1, (1000, 2))
    assert support.outside(inside, np.zeros(1000, int)).mean() < 0.05
    assert support.outside(inside + 1.0, np.zeros(1000, int)).mean() == 1.0
    again = StateSupport.from_state(support.state())
    np.testing.assert_array_equal(again.outside(inside, np.zeros(1000, int)),
                                  support.outside(inside, np.zeros(1000, int)))


def test_gvs_and_gps_against_hand_computed_values():
    grid = np.linspace(0, 1, 101)
    mean = np.column_stack([np.sin(2 * np.pi * grid), np.cos(2 * np.pi * grid)])
    curve = mean + np.radians([3.0, 4.0])  # constant offsets: GVS = 3 and 4 deg, GPS = sqrt((9 + 16) / 2)
    np.testing.assert_allclose(gait_variable_scores(curve, mean), [3.0, 4.0])
    assert gait_profile_score([3.0, 4.0]) == pytest.approx(np.sqrt(12.5))
    partial = curve.copy()
    partial[60:] = np.nan
    gvs, shape, coverage = partial_gvs(partial, mean)
    np.testing.assert_allclose(gvs, [3.0, 4.0])
    np.testing.assert_allclose(shape, [0.0, 0.0], atol=1e-9)  # an offset is no change of shape
    assert coverage == pytest.approx(60 / 101)


def test_phase_normalised_actions_take_the_cadence_out():
    """The same joint curves walked at 80 and 120 steps/min: velocities differ by 1.5x, dx/d(cycle) not."""
    from exoctrl.gait import PreprocessConfig, build_arrays, prepare_trial
    from exoctrl.gait.model import GaitTrial
    from exoctrl.gait.synthetic import template

    trials = []
    for cadence in (80.0, 120.0):
        stride = 120.0 / cadence
        t = np.arange(0, 6 * stride, 0.005)
        hip, knee = template((t / stride) % 1.0)
        trials.append(GaitTrial(subject="A", trial=f"c{cadence:.0f}", time=t,
                                angles={"hip_l": np.radians(hip), "knee_l": np.radians(knee)},
                                heel_strikes={"left": np.arange(0, 6) * stride}, cadence=cadence))
    arrays = build_arrays([prepare_trial(t, PreprocessConfig(cutoff_hz=0, samples_per_cycle=50)) for t in trials])
    slow, fast = arrays.trial == 0, arrays.trial == 1
    speed = np.abs(arrays.U[fast]).mean() / np.abs(arrays.U[slow]).mean()
    assert speed == pytest.approx(1.5, rel=0.02)
    phase = arrays.actions("phase")
    np.testing.assert_allclose(phase[fast], phase[slow], atol=0.02 * np.abs(phase).max())
    with pytest.raises(InputError, match="actions"):
        arrays.actions("per-second")


def test_the_controller_refuses_a_phase_normalised_reference():
    from exoctrl.control.constraints import PhaseConstraints
    from exoctrl.control.corrections import NullspaceCorrection

    class Reference:
        metadata = {"actions": "phase"}
        phase_boundaries = (0.0, 0.5, 0.73)

        def predict_one(self, x, out=None):
            return np.zeros(2)

    with pytest.raises(InputError, match="--actions velocity"):
        NullspaceCorrection(Reference(), PhaseConstraints.from_angles([0.0, 1.0, 0.0]))


def test_support_of_a_phase_without_training_states_is_empty():
    X = np.random.default_rng(3).normal(0.0, 0.1, (200, 2))
    support = StateSupport.fit(X, np.zeros(200, int), np.repeat([0, 1], 100), 2)
    assert support.outside(X[:5], np.ones(5, int)).all()  # phase 1 was never seen
    assert StateSupport.from_state(support.state()).outside(X[:5], np.ones(5, int)).all()


def test_best_lag_recovers_a_known_shift():
    from exoctrl.gait.indices import best_lag, cycle_grid

    grid = cycle_grid()
    mean = np.sin(2 * np.pi * grid) + 0.3 * np.sin(4 * np.pi * grid)
    for shift in (-0.1, -0.03, 0.0, 0.04, 0.2):
        leading = np.sin(2 * np.pi * (grid + shift)) + 0.3 * np.sin(4 * np.pi * (grid + shift))
        assert best_lag(leading, mean) == pytest.approx(shift, abs=0.006)
