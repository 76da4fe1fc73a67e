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
    from exoctrl.sim.anthropometry import get_subject
    from exoctrl.sim.world import PELVIC_TILT, subject_dynamics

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
    fd = np.array([(chain.ankle(x + eps * e)[axis] - chain.ankle(x - eps * e)[axis]) / (2 * eps) for e in np.eye(2)])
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
    ref = learn_reference(
        X,
        U,
        groups,
        constraints="kinematic",
        task_rows=rows,
        phase_boundaries=(0.0, 0.5),
        leave_one_out=True,
        policy_n_basis=36,
    )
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
    res = approximate_policy_difference(
        Xh[phase_of(Xh) == 0],
        Uh[phase_of(Xh) == 0],
        np.zeros((phase_of(Xh) == 0).sum(), int),
        ref,
        constraints="kinematic",
        task_rows=Rh[phase_of(Xh) == 0],
        return_details=True,
    )
    assert res.n_samples[1] == 0 and res.per_phase[1] is None and res.constraints == ["kinematic", None]


def test_auto_falls_back_to_kinematic_where_step1_cannot_run():
    rng = np.random.default_rng(1)
    chain = LegChain(0.42, 0.41)
    X, U, rows = _walk(rng, 14, lambda X: np.column_stack([X[:, 1], -X[:, 0]]), lambda X: chain.task_rows(X, 0), 1.0)
    groups = np.column_stack([np.repeat([0, 1], 7), np.zeros(14, int)])  # 7 samples: too few for Step 1
    ref = learn_reference(X, U, groups, constraints="auto", task_rows=rows, phase_boundaries=(0.0,), policy_n_basis=9)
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
    np.testing.assert_array_equal(
        again.outside(inside, np.zeros(1000, int)), support.outside(inside, np.zeros(1000, int))
    )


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


def _two_cadence_arrays():
    """The same joint curves walked at 80 and 120 steps/min, one trial each, as GaitArrays."""
    from exoctrl.gait import PreprocessConfig, build_arrays, prepare_trial
    from exoctrl.gait.model import GaitTrial
    from exoctrl.gait.synthetic import template

    trials = []
    for cadence in (80.0, 120.0):
        stride = 120.0 / cadence
        t = np.arange(0, 6 * stride, 0.005)
        hip, knee = template((t / stride) % 1.0)
        trials.append(
            GaitTrial(
                subject="A",
                trial=f"c{cadence:.0f}",
                time=t,
                angles={"hip_l": np.radians(hip), "knee_l": np.radians(knee)},
                heel_strikes={"left": np.arange(0, 6) * stride},
                cadence=cadence,
            )
        )
    return build_arrays([prepare_trial(t, PreprocessConfig(cutoff_hz=0, samples_per_cycle=50)) for t in trials])


def test_phase_normalised_actions_take_the_cadence_out():
    """Velocities differ by 1.5x between 80 and 120 steps/min, dx/d(cycle) not."""
    arrays = _two_cadence_arrays()
    slow, fast = arrays.trial == 0, arrays.trial == 1
    speed = np.abs(arrays.U[fast]).mean() / np.abs(arrays.U[slow]).mean()
    assert speed == pytest.approx(1.5, rel=0.02)
    phase = arrays.actions("phase")
    np.testing.assert_allclose(phase[fast], phase[slow], atol=0.02 * np.abs(phase).max())
    with pytest.raises(InputError, match="actions"):
        arrays.actions("per-second")


def test_a_selection_has_only_the_groups_it_kept():
    """``select`` keeps the trial table; groups and the training normative curves see only sampled trials."""
    from exoctrl.gait.assessment import groups
    from exoctrl.gait.training import normative_from

    arrays = _two_cadence_arrays()
    slow = arrays.select(arrays.trial == 0)
    assert len(arrays.trials) == len(slow.trials) == 2
    assert [label for _, label, _ in groups(slow, "trial")] == [label for _, label, _ in groups(arrays, "trial")][:1]
    assert len(normative_from(slow, "trial").entries) == 1


def test_the_controller_scales_a_phase_normalised_reference_by_the_stride_frequency():
    """pi_ref in rad per cycle: the tick's target is that of a velocity reference f * pi_ref, with the
    spread-derived deadband scaled alike; a walk f times faster that follows f * pi_ref gets no correction;
    no stride frequency yet: no correction; unknown actions: InputError."""
    from exoctrl.control.config import AssistConfig
    from exoctrl.control.constraints import PhaseConstraints
    from exoctrl.control.corrections import NullspaceCorrection
    from exoctrl.control.types import PhaseEstimate, Sensors

    pi_cycle = np.array([1.3, -2.1])  # rad per cycle

    class Reference:
        def __init__(self, actions, scale):
            self.metadata = {"actions": actions}
            self.scale = scale
            self.phase_boundaries = (0.0, 0.5, 0.73)
            self.nullspace_spread = np.array([0.2, 0.2, 0.2]) * scale

        def predict_one(self, x, out=None):
            return pi_cycle * self.scale

    constraints = PhaseConstraints.from_angles([0.3, 1.0, 0.2])
    config = AssistConfig(gain=(2.0,), deadband_scale=1.0)
    f = 1.4  # strides per second
    sensors = Sensors(
        q=np.array([0.2, 0.4, -0.1, 0.3]), qd=np.array([0.5, -1.0, 2.0, 0.1]), contact=np.array([1.0, 0.0])
    )
    phase = PhaseEstimate(fraction=0.3, k=0, confidence=1.0, valid=True, stride_frequency=f)

    def target(reference, sensors, phase):
        out, rows, err = [0.0] * 4, [0.0] * 4, [0.0] * 2
        active = NullspaceCorrection(reference, constraints, config).target(sensors, phase, 0, 1, out, rows, err)
        return active, np.array(out)

    active, per_cycle = target(Reference("phase", 1.0), sensors, phase)
    _, per_second = target(Reference("velocity", f), sensors, phase)
    assert active and np.abs(per_cycle).max() > 0.1
    np.testing.assert_allclose(per_cycle, per_second, atol=1e-12)
    # expected by hand for the left leg: e = N (f pi - qd), soft deadband, gain 2
    a = np.array([np.cos(0.3), np.sin(0.3)])
    e = (np.eye(2) - np.outer(a, a)) @ (f * pi_cycle - sensors.qd[:2])
    db = f * 0.2
    np.testing.assert_allclose(per_cycle[:2], 2.0 * e * (1.0 - db / np.linalg.norm(e)), atol=1e-12)
    following = Sensors(q=sensors.q, qd=np.tile(f * pi_cycle, 2), contact=sensors.contact)
    np.testing.assert_allclose(target(Reference("phase", 1.0), following, phase)[1], 0.0, atol=1e-12)
    unknown = PhaseEstimate(fraction=0.3, k=0, confidence=1.0, valid=True, stride_frequency=0.0)
    assert target(Reference("phase", 1.0), sensors, unknown) == (False, pytest.approx(np.zeros(4)))
    with pytest.raises(InputError, match="per-second"):
        NullspaceCorrection(Reference("per-second", 1.0), constraints)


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


def test_the_nullspace_band_follows_the_healthy_error_along_the_cycle(tmp_path):
    """Known constraint a = (1, 0) (N keeps the knee component), pi = (0, -0.8 hip), and nullspace noise
    of SD 0.5 in the first 10 % of the cycle, 0.05 elsewhere: the band (95th percentile of the error norm,
    leave-one-subject-out) is 1.96 SD in each bin within the fit's error, and it survives save / load."""
    from exoctrl.learning.reference import BAND_BINS, ReferencePolicy

    rng = np.random.default_rng(4)
    n_per, subjects = 1500, 4
    frac = rng.uniform(0.0, 1.0, n_per * subjects)
    X = np.column_stack([0.4 * np.sin(2 * np.pi * frac), 0.6 * np.cos(2 * np.pi * frac)])
    sd = np.where(frac < 0.1, 0.5, 0.05)
    U = np.column_stack([rng.normal(0.0, 1.0, len(frac)), -0.8 * X[:, 0] + sd * rng.normal(size=len(frac))])
    groups = np.column_stack([np.repeat(np.arange(subjects), n_per), (frac >= 0.5).astype(int)])
    ref = learn_reference(
        X,
        U,
        groups,
        phase_boundaries=(0.0, 0.5),
        constraints="kinematic",
        task_rows=np.tile([1.0, 0.0], (len(frac), 1)),
        leave_one_out=True,
        fractions=frac,
        policy_n_basis=30,
    )
    assert ref.nullspace_band.shape == (BAND_BINS,)
    expected = 1.96 * np.where(np.arange(BAND_BINS) < 2, 0.5, 0.05)  # |N(0,sd)|: 95th pct = 1.96 sd
    np.testing.assert_allclose(ref.nullspace_band, expected, rtol=0.25)
    ref.save(tmp_path / "band.exo")
    np.testing.assert_array_equal(ReferencePolicy.load(tmp_path / "band.exo").nullspace_band, ref.nullspace_band)
    with pytest.raises(InputError, match="fractions"):
        learn_reference(
            X,
            U,
            groups,
            phase_boundaries=(0.0, 0.5),
            constraints="kinematic",
            task_rows=np.tile([1.0, 0.0], (len(frac), 1)),
            fractions=frac[:10],
        )


def test_the_controller_deadband_is_the_band_at_the_legs_own_cycle_fraction():
    from exoctrl.control.config import AssistConfig
    from exoctrl.control.constraints import PhaseConstraints
    from exoctrl.control.corrections import NullspaceCorrection
    from exoctrl.control.types import PhaseEstimate, Sensors

    band = np.full(20, 0.1)
    band[6] = 50.0  # the left leg at 30 % of its cycle: inside the band, no correction

    class Reference:
        metadata = {"actions": "velocity"}
        phase_boundaries = (0.0, 0.5, 0.73)
        nullspace_spread = np.array([0.0, 0.0, 0.0])
        nullspace_band = band

        def predict_one(self, x, out=None):
            return np.array([1.0, -2.0])

    constraints = PhaseConstraints.from_angles([0.3, 1.0, 0.2])
    sensors = Sensors(q=np.zeros(4), qd=np.zeros(4), contact=np.array([1.0, 0.0]))
    phase = PhaseEstimate(fraction=0.3, k=0, confidence=1.0, valid=True, stride_frequency=1.0)
    out, rows, err = [0.0] * 4, [0.0] * 4, [0.0] * 2
    NullspaceCorrection(Reference(), constraints, AssistConfig(gain=(1.0,), deadband_scale=2.0)).target(
        sensors, phase, 0, 1, out, rows, err
    )
    assert out[0] == out[1] == 0.0 and err[0] > 1.0
    # the right leg is at 80 % (band 0.1, scaled 2x): soft threshold of its own error, by hand
    a = np.array([np.cos(1.0), np.sin(1.0)])  # the right leg is in phase 1: angle 1.0 rad
    e = (np.eye(2) - np.outer(a, a)) @ np.array([1.0, -2.0])
    np.testing.assert_allclose(out[2:4], e * (1.0 - 0.2 / np.linalg.norm(e)), atol=1e-12)
