"""The tick: limits never exceeded (hypothesis), corrections against hand-computed answers, faults."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from exoctrl.control.config import AssistConfig
from exoctrl.control.constraints import CallableConstraints, PhaseConstraints, row_from_projection
from exoctrl.control.controller import Controller
from exoctrl.control.corrections import (
    NullspaceCorrection,
    PathTracking,
    TemplateTracking,
    Transparent,
    mean_cycle,
)
from exoctrl.control.phase import ClockPhaseEstimator, EventPhaseEstimator
from exoctrl.control.synthetic import LimitCyclePolicy
from exoctrl.control.types import (
    FAULT_LIMIT_GUARD,
    FAULT_NONFINITE,
    FAULT_PHASE_LOST,
    FAULT_QP_FAILED,
    FAULT_RANGE,
    FAULT_RATE_RELAXED,
    FAULT_STALE,
    QP_RATE_RELAXED,
    QP_SOLVED,
    Mode,
    PhaseEstimate,
    Sensors,
    fault_names,
)
from exoctrl.errors import InputError
from exoctrl.joints import JOINTS, JointLimits

WIDE = {j: JointLimits(-3.0, 3.0, 100.0, 1e4) for j in JOINTS}
CYCLE = np.stack(
    [0.3 + 0.35 * np.cos(2 * np.pi * np.arange(100) / 100), 0.6 + 0.45 * np.sin(2 * np.pi * np.arange(100) / 100)],
    axis=1,
)


def sensors(t, q, qd, contact=(1.0, 0.0)):
    return Sensors(t=float(t), q=np.array(q, float), qd=np.array(qd, float), contact=np.array(contact, float))


# ------------------------------------------------------------------------------------------ property test
@st.composite
def scenario(draw):
    f = lambda lo, hi: draw(st.floats(lo, hi, allow_nan=False, allow_infinity=False))  # noqa: E731
    limits = {}
    for j in JOINTS:
        lo = f(-1.5, 0.0)
        limits[j] = JointLimits(lo, lo + f(0.3, 2.5), f(0.3, 12.0), f(2.0, 80.0))
    ratio = min(lim.torque_max / lim.velocity_max for lim in limits.values())
    damping = f(0.2, 40.0)
    cfg = AssistConfig(
        dt=f(0.0005, 0.01),
        rate_limit=f(1.0, 3000.0),
        damping=damping,
        # up to 90 % of the smallest torque limit kept free (0 half of the time: the bound is torque_max itself)
        velocity_tolerance=draw(st.sampled_from([0.0, f(0.0, 0.9)]))
        * min(lim.torque_max for lim in limits.values())
        / damping,
        safe_damping=f(0.05, 0.99) * ratio,
        lam=f(0.0, 1.0),
        mu=f(0.0, 1.0),
        gain=(f(0.0, 5.0), f(0.0, 5.0), f(0.0, 5.0)),
        deadband=(f(0.0, 0.3),) * 3,
        forgetting=draw(st.booleans()),
        rate_relaxation=draw(st.booleans()),
        solver=draw(st.sampled_from(["osqp", "exact"])),
        command_mode=draw(st.sampled_from(["velocity", "torque"])),
    )
    kind = draw(st.sampled_from(["nullspace", "template", "path", "transparent"]))
    ff = np.array([f(-100.0, 100.0) for _ in range(4)]) if draw(st.booleans()) else None
    ticks = []
    for _ in range(6):
        q = [f(limits[j].position_min, limits[j].position_max) for j in JOINTS]
        qd = [f(-2.0 * limits[j].velocity_max, 2.0 * limits[j].velocity_max) for j in JOINTS]
        ticks.append((q, qd))
    theta = [f(0.0, math.pi) for _ in range(3)]
    return limits, cfg, kind, ff, ticks, theta, f(0.5, 2.0)


def _correction(kind, cfg, theta):
    if kind == "nullspace":
        policy = LimitCyclePolicy(nullspace_spread=[0.05, 0.1, 0.05])
        return NullspaceCorrection(policy, PhaseConstraints.from_angles(theta), cfg)
    if kind == "template":
        return TemplateTracking(CYCLE, period=1.1, stiffness=8.0, gain=2.0)
    if kind == "path":
        return PathTracking(CYCLE, stiffness=8.0, gain=2.0)
    return Transparent()


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenario())
def test_limits_never_exceeded(sc):
    _check_limits(sc)


@pytest.mark.slow
@settings(max_examples=5000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenario())
def test_limits_never_exceeded_many(sc):
    _check_limits(sc)


def _check_limits(sc):
    limits, cfg, kind, ff, ticks, theta, period = sc
    feed = None if ff is None else (lambda q, qd, out: out.__setitem__(slice(None), ff))
    ctl = Controller(_correction(kind, cfg, theta), ClockPhaseEstimator(period), cfg, limits, feed)
    qmin, qmax = ctl.q_min, ctl.q_max
    vmax, tmax = ctl.v_max, ctl.tau_max
    d_prev = np.zeros(4)
    for i, (q, qd) in enumerate(ticks):
        c = ctl.step(sensors(i * cfg.dt, q, qd))
        v = c.velocity
        assert np.all(np.abs(v) <= vmax + 1e-12)
        nxt = np.asarray(q) + v * cfg.dt
        assert np.all(nxt >= qmin - 1e-12) and np.all(nxt <= qmax + 1e-12)
        assert np.all(c.damping >= 0.0)
        if cfg.command_mode == "torque":
            assert np.all(c.mode == Mode.TORQUE) and np.all(c.damping == 0.0)
            tau = c.torque_ff
        else:
            assert np.all(c.mode == Mode.VELOCITY)
            tau = c.damping * (v - np.asarray(qd)) + c.torque_ff
        # the drive's torque stays within the limit for any velocity within velocity_tolerance of the measured one
        assert np.all(np.abs(tau) + c.damping * cfg.velocity_tolerance <= tmax + 1e-9)
        np.testing.assert_allclose(c.delta_u, v - np.asarray(qd), atol=1e-12)
        if c.qp_status in (QP_SOLVED, QP_RATE_RELAXED) and not c.faults & FAULT_LIMIT_GUARD:
            if c.qp_status == QP_SOLVED:
                assert np.all(np.abs(c.delta_u - d_prev) <= cfg.rate_limit * cfg.dt + 1e-12)
            else:  # widened only where the rate bound alone missed the line
                assert cfg.rate_relaxation and np.abs(c.delta_u - d_prev).max() > cfg.rate_limit * cfg.dt
            if kind == "nullspace":
                r = ctl._rows
                assert abs(r[0] * c.delta_u[0] + r[1] * c.delta_u[1]) <= 1e-9
                assert abs(r[2] * c.delta_u[2] + r[3] * c.delta_u[3]) <= 1e-9
        d_prev = c.delta_u.copy()


# --------------------------------------------------------------------------------- corrections by hand
def _nullspace_controller(**cfg):
    base = dict(lam=0.0, mu=0.0, rate_limit=1e6, gain=(1.0,), deadband=(0.0,), boundary_fade=0.0)
    base.update(cfg)
    config = AssistConfig(**base)
    policy = LimitCyclePolicy()
    cons = PhaseConstraints.from_angles([0.4, 1.3, 2.2])
    return Controller(NullspaceCorrection(policy, cons, config), ClockPhaseEstimator(1.0), config, WIDE), policy


def _projected_error(policy, theta, x, u):
    a = np.array([np.cos(theta), np.sin(theta)])
    N = np.eye(2) - np.outer(a, a)
    return N @ (policy.predict_one(np.asarray(x)) - np.asarray(u))


@pytest.mark.parametrize("solver", ["osqp", "exact"])
def test_nullspace_correction_is_the_projected_error(solver):
    ctl, policy = _nullspace_controller(solver=solver)
    q, qd = [0.5, 0.7, 0.1, 0.9], [0.3, -0.4, 1.0, 0.2]
    # t = 0.2 s at period 1 s: left phase 0 (theta 0.4), right phase fraction 0.7 -> phase 1 (theta 1.3)
    c = ctl.step(sensors(0.0, q, qd))
    c = ctl.step(sensors(0.2, q, qd))
    assert c.qp_status == QP_SOLVED and list(c.k) == [0, 1]
    np.testing.assert_allclose(c.delta_u[:2], _projected_error(policy, 0.4, q[:2], qd[:2]), atol=1e-8)
    np.testing.assert_allclose(c.delta_u[2:], _projected_error(policy, 1.3, q[2:], qd[2:]), atol=1e-8)
    np.testing.assert_allclose(c.velocity, np.asarray(qd) + c.delta_u)
    np.testing.assert_allclose(c.torque_ff, 0.0)
    np.testing.assert_allclose(c.damping, ctl.config.damping)


def test_deadband_soft_threshold():
    q, qd = [0.5, 0.7, 0.1, 0.9], [0.3, -0.4, 1.0, 0.2]
    ctl, policy = _nullspace_controller()
    e = _projected_error(policy, 0.4, q[:2], qd[:2])
    norm = np.linalg.norm(e)
    ctl, _ = _nullspace_controller(deadband=(norm - 0.1, 1e3, 1e3))
    c = ctl.step(sensors(0.0, q, qd))
    np.testing.assert_allclose(c.delta_u[:2], e * 0.1 / norm, atol=1e-8)  # |d| = |e| - deadband
    np.testing.assert_allclose(c.delta_u[2:], 0.0, atol=1e-12)  # right leg inside its deadband
    ctl, _ = _nullspace_controller(deadband=(norm + 0.01, 1e3, 1e3))
    np.testing.assert_allclose(ctl.step(sensors(0.0, q, qd)).delta_u, 0.0, atol=1e-12)


def test_boundary_fade():
    q, qd = [0.5, 0.7, 0.1, 0.9], [0.3, -0.4, 1.0, 0.2]
    full, _ = _nullspace_controller()
    faded, _ = _nullspace_controller(boundary_fade=0.05)
    # left fraction 0.48: 0.02 before the 0.5 boundary -> 0.4 of the target; right 0.98 -> also 0.4
    for ctl in (full, faded):
        ctl.step(sensors(0.0, q, qd))
    d_full = full.step(sensors(0.48, q, qd)).delta_u.copy()
    d_faded = faded.step(sensors(0.48, q, qd)).delta_u
    np.testing.assert_allclose(d_faded, 0.4 * d_full, atol=1e-8)


def test_phase_switches_widen_the_rate_bound_by_the_least_jump(shared_data):
    """A phase change turns the nullspace further than the rate limit follows. With the rate bound hard
    (``rate_relaxation = False``) such a tick is infeasible, zero correction; the boundary fade removes most of
    them. By default the same ticks are solved with the rate bound widened (rate_relaxed), and each jump is smaller
    than the zero correction's would have been."""
    from exoctrl.control.synthetic import normative_signals

    sig = normative_signals(shared_data / "normative" / "gaitutils_normal.gcd", duration=12.0, seed=5)
    policy = LimitCyclePolicy(center=(0.3, 0.6), rho=0.45)
    failures, relaxed = {}, {}
    for relax in (False, True):
        for fade in (0.0, 0.02):
            cfg = AssistConfig(solver="exact", gain=(1.0,), boundary_fade=fade, rate_relaxation=relax)
            ctl = Controller(
                NullspaceCorrection(policy, PhaseConstraints.from_angles([0.3, 1.2, 2.0]), cfg),
                EventPhaseEstimator(),
                cfg,
            )
            s, d_prev = Sensors(), np.zeros(4)
            for i in range(sig.t.size):
                c = ctl.step(sig.sensors(i, s))
                if c.qp_status == QP_RATE_RELAXED:
                    assert c.faults & FAULT_RATE_RELAXED and not c.faults & FAULT_QP_FAILED
                    jump = np.abs(c.delta_u - d_prev)
                    assert jump.max() > cfg.rate_limit * cfg.dt  # it was needed
                    for leg in (slice(0, 2), slice(2, 4)):  # 0 is inside every hard box of this walk
                        if jump[leg].max() > cfg.rate_limit * cfg.dt + 1e-12:
                            assert jump[leg].max() <= np.abs(d_prev[leg]).max() + 1e-12
                d_prev = c.delta_u.copy()
            st = ctl.stats()
            failures[relax, fade], relaxed[relax, fade] = st["qp_failures"], st["rate_relaxed"]
            assert st["qp_rate_relaxed"] == st["rate_relaxed"]
    # without the fade nearly every phase switch of a leg fails (3 per leg and stride, ~9 strides); with it
    # only those where the estimate jumps (a heel strike earlier than predicted) remain
    assert failures[False, 0.0] > 20 and failures[False, 0.02] <= failures[False, 0.0] // 3
    assert relaxed[False, 0.0] == relaxed[False, 0.02] == 0
    # relaxed, the same ticks are solved: none fails
    assert failures[True, 0.0] == failures[True, 0.02] == 0
    assert relaxed[True, 0.0] == failures[False, 0.0] and relaxed[True, 0.02] == failures[False, 0.02]


def test_default_deadband_from_reference_spread():
    policy = LimitCyclePolicy(nullspace_spread=[0.1, 0.2, 0.3])
    corr = NullspaceCorrection(policy, PhaseConstraints.from_angles([0.0, 1.0, 2.0]), AssistConfig(deadband_scale=2.0))
    assert corr.deadband == pytest.approx([0.2, 0.4, 0.6])
    assert NullspaceCorrection(LimitCyclePolicy(), PhaseConstraints.from_angles([0, 1, 2])).deadband == [0.0] * 3


def test_forgetting_follows_its_ode():
    cfg = AssistConfig(forgetting=True, forget_tau=2.0, growth=0.4, alpha_max=2.0, error_ref=0.2, deadband=(0.05,))
    policy = LimitCyclePolicy()
    corr = NullspaceCorrection(policy, PhaseConstraints.from_angles([0.4, 1.3, 2.2]), cfg)
    out, rows, err = [0.0] * 4, [0.0] * 4, [0.0] * 2
    mid = PhaseEstimate(fraction=0.25, k=0, confidence=1.0, valid=True)  # far from boundaries: no fade
    x = np.array([0.5, 0.7, 0.1, 0.9])
    on_cycle = np.array(list(policy.predict_one(x[:2])) + list(policy.predict_one(x[2:])))
    s = sensors(0.0, x, on_cycle)  # the patient moves exactly as pi: e = 0, inside the deadband
    for _ in range(1000):  # 1 s of ticks
        corr.target(s, mid, 0, 0, out, rows, err)
    assert corr.alpha[0] == pytest.approx(math.exp(-1.0 / 2.0), rel=1e-3)  # alpha' = -alpha / tau
    s = sensors(0.0, x, on_cycle + np.array([1.0, -1.0, 1.0, -1.0]))  # large persistent error: drive = 1
    for _ in range(3000):
        corr.target(s, mid, 0, 0, out, rows, err)
    a0 = math.exp(-0.5)
    expected = min(0.8 + (a0 - 0.8) * math.exp(-3.0 / 2.0), 2.0)  # alpha' = growth - alpha / tau
    assert corr.alpha[0] == pytest.approx(expected, rel=1e-3)


def test_template_tracking_by_hand():
    cfg = AssistConfig(lam=0.0, mu=0.0, rate_limit=1e6)
    corr = TemplateTracking(CYCLE, period=1.0, stiffness=5.0, gain=1.0, clock="time")
    ctl = Controller(corr, ClockPhaseEstimator(1.0), cfg, WIDE)
    # at t = 0 (left phase 0, right 0.5) on the template with the template's velocity: nothing to correct
    n = len(CYCLE)
    vel = (np.roll(CYCLE, -1, axis=0) - np.roll(CYCLE, 1, axis=0)) * n / 2.0
    q = np.concatenate([CYCLE[0], CYCLE[50]])
    qd = np.concatenate([vel[0], vel[50]])
    np.testing.assert_allclose(ctl.step(sensors(0.0, q, qd)).delta_u, 0.0, atol=1e-9)
    ctl.reset()
    q2 = q + np.array([0.1, 0.0, 0.0, -0.05])
    np.testing.assert_allclose(ctl.step(sensors(0.0, q2, qd)).delta_u, [-0.5, 0.0, 0.0, 0.25], atol=1e-9)
    # the time clock aligns once to the first valid phase, then ignores the estimate: a patient walking
    # slower than the template's cadence is pulled towards the template's timing
    ctl = Controller(
        TemplateTracking(CYCLE, period=1.0, stiffness=5.0, clock="time"),
        ClockPhaseEstimator(1.25, offset=0.3),
        cfg,
        WIDE,
    )
    c = ctl.step(sensors(10.0, q, qd))
    assert np.abs(c.delta_u).max() > 0.1  # estimate 0.3, template at 0.3 too, but q sits at phase 0
    aligned = ctl.correction._t0
    assert aligned == pytest.approx(10.0 - 0.3)
    ctl.step(sensors(10.5, q, qd))
    assert ctl.correction._t0 == aligned
    # no correction before a valid phase was seen
    lost = Controller(TemplateTracking(CYCLE, period=1.0, clock="time"), EventPhaseEstimator(), cfg, WIDE)
    c = lost.step(sensors(0.0, q2, qd, contact=(0, 0)))
    np.testing.assert_allclose(c.delta_u, 0.0)


def test_path_tracking_normal_and_tunnel():
    cfg = AssistConfig(lam=0.0, mu=0.0, rate_limit=1e6)
    circle = np.stack([np.cos(2 * np.pi * np.arange(400) / 400), np.sin(2 * np.pi * np.arange(400) / 400)], axis=1)
    corr = PathTracking(0.5 * circle + [0.3, 0.6], stiffness=4.0, tunnel=0.02)
    ctl = Controller(corr, ClockPhaseEstimator(1.0), cfg, WIDE)
    # left leg outside the polygon, radially off the middle of a side: the nearest point is that side's
    # midpoint, at radius 0.5 cos(pi / 400); the correction points to the centre, normal to the path
    ang = 2 * np.pi * 33.5 / 400
    radial = np.array([np.cos(ang), np.sin(ang)])
    dist = 0.6 - 0.5 * np.cos(np.pi / 400)
    x_left = np.array([0.3, 0.6]) + 0.6 * radial
    x_right = np.array([0.3, 0.6]) + 0.51 * radial  # inside the 0.02 rad tunnel
    c = ctl.step(sensors(0.0, np.concatenate([x_left, x_right]), np.zeros(4)))
    np.testing.assert_allclose(c.delta_u[:2], -4.0 * (dist - 0.02) * radial, atol=1e-9)
    np.testing.assert_allclose(c.delta_u[2:], 0.0, atol=1e-12)


def test_one_mode_enum_matching_the_dbc():
    import cantools

    from exoctrl.can import host
    from exoctrl.can.messages import default_message_set

    assert host.Mode is Mode  # the controller and the CAN layer share one enum
    db = cantools.database.load_file(default_message_set().path)
    choices = db.get_message_by_frame_id(257).get_signal_by_name("Mode").choices
    names = {int(k): str(v) for k, v in choices.items()}
    assert names == {m.value: m.name.title().replace("_", "") for m in Mode}


def test_transparent_follows_the_patient():
    ctl = Controller(Transparent(), EventPhaseEstimator())
    qd = [0.5, -1.0, 2.0, 0.1]
    c = ctl.step(sensors(0.0, [0.2, 0.4, 0.1, 0.3], qd))
    np.testing.assert_allclose(c.velocity, qd)
    np.testing.assert_allclose(c.delta_u, 0.0)
    assert c.faults == 0  # needs no phase


def test_torque_mode_and_feedforward():
    cfg = AssistConfig(
        lam=0.0,
        mu=0.0,
        rate_limit=1e6,
        gain=(1.0,),
        deadband=(0.0,),
        command_mode="torque",
        damping=3.0,
        boundary_fade=0.0,
    )
    policy = LimitCyclePolicy()
    gravity = np.array([1.0, -2.0, 0.5, 0.0])
    ctl = Controller(
        NullspaceCorrection(policy, PhaseConstraints.from_angles([0.4, 1.3, 2.2]), cfg),
        ClockPhaseEstimator(1.0),
        cfg,
        WIDE,
        lambda q, qd, out: out.__setitem__(slice(None), gravity),
    )
    c = ctl.step(sensors(0.0, [0.5, 0.7, 0.1, 0.9], [0.3, -0.4, 1.0, 0.2]))
    assert np.abs(c.delta_u).max() > 0.01
    np.testing.assert_allclose(c.torque_ff, 3.0 * c.delta_u + gravity)
    assert np.all(c.mode == Mode.TORQUE) and np.all(c.damping == 0.0)


# ------------------------------------------------------------------------------------------------ faults
def _walking_controller():
    cfg = AssistConfig()
    return Controller(
        NullspaceCorrection(LimitCyclePolicy(), PhaseConstraints.from_angles([0.4, 1.3, 2.2]), cfg),
        ClockPhaseEstimator(1.0),
        cfg,
    )


def _good(i):
    return sensors(i * 0.001, [0.2 + 1e-4 * i, 0.4, 0.1, 0.3], [0.5, -1.0, 0.3, 0.1])


@pytest.mark.parametrize(
    "bad,flag",
    [
        (lambda s: s.q.__setitem__(1, np.nan), FAULT_NONFINITE),
        (lambda s: s.qd.__setitem__(3, np.inf), FAULT_NONFINITE),
        (lambda s: s.contact.__setitem__(0, np.nan), FAULT_NONFINITE),
        (lambda s: s.q.__setitem__(0, np.deg2rad(130.0)), FAULT_RANGE),
    ],
)
def test_bad_sensor_gives_safe_state_and_recovers(bad, flag):
    ctl = _walking_controller()
    for i in range(5):
        assert ctl.step(_good(i)).faults == 0
    s = _good(5)
    bad(s)
    c = ctl.step(s)
    assert c.faults & flag
    assert np.all(c.mode == Mode.DAMPING)
    np.testing.assert_allclose(c.velocity, 0.0)
    np.testing.assert_allclose(c.damping, ctl.config.safe_damping)
    np.testing.assert_allclose(c.torque_ff, 0.0)
    assert ctl.stats()[fault_names(flag)[0]] == 1
    assert ctl.step(_good(6)).faults == 0


def test_wrong_sensor_shape_is_an_input_error():
    with pytest.raises(InputError, match="q \\(4\\), qd \\(4\\), contact \\(2\\)"):
        _walking_controller().step(sensors(0.0, [0.1, 0.2, 0.3], [0.0] * 4))


def test_stale_sensors_detected_after_stale_time():
    ctl = _walking_controller()  # stale_time 0.05 s at dt 1 ms: more than 50 identical ticks
    ctl.step(_good(0))
    frozen = _good(1)
    flags = []
    for i in range(1, 60):
        frozen.t = i * 0.001
        flags.append(bool(ctl.step(frozen).faults & FAULT_STALE))
    # the first frozen sample is a change; 51 identical repeats after it are 51 ms > 50 ms
    assert not any(flags[:51]) and all(flags[51:])
    assert ctl.step(_good(61)).faults == 0
    # time not advancing while values change is stale as well
    for i in range(55):
        s = _good(62 + i)
        s.t = 0.5
        c = ctl.step(s)
    assert c.faults & FAULT_STALE


def test_phase_lost_gives_zero_correction():
    cfg = AssistConfig()
    ctl = Controller(
        NullspaceCorrection(LimitCyclePolicy(), PhaseConstraints.from_angles([0.4, 1.3, 2.2]), cfg),
        EventPhaseEstimator(),
        cfg,
    )
    c = ctl.step(sensors(0.0, [0.2, 0.4, 0.1, 0.3], [0.5, -1.0, 0.3, 0.1], contact=(0, 0)))
    assert c.faults & FAULT_PHASE_LOST
    np.testing.assert_allclose(c.delta_u, 0.0)
    np.testing.assert_allclose(c.velocity, [0.5, -1.0, 0.3, 0.1])


def test_patient_beyond_velocity_limit_is_clipped_and_flagged():
    ctl = _walking_controller()
    c = ctl.step(sensors(0.0, [0.2, 0.4, 0.1, 0.3], [12.0, 0.0, 0.0, 0.0]))  # hip limit 8 rad/s
    assert c.velocity[0] == pytest.approx(8.0)
    assert c.faults & FAULT_LIMIT_GUARD
    assert abs(c.damping[0] * (c.velocity[0] - 12.0)) <= 40.0 + 1e-9


# ------------------------------------------------------------------------------------- constraints, config
def test_constraint_rows_from_angles_and_projections():
    theta = np.array([0.3, 1.2, 2.9])
    a = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    N = np.stack([np.eye(2) - np.outer(r, r) for r in a])
    for cons in (PhaseConstraints.from_angles(theta), PhaseConstraints.from_projections(N)):
        out = [0.0] * 4
        cons.rows(2, 1, None, out)
        # rows are defined up to sign
        assert abs(abs(np.dot(out[:2], a[2])) - 1.0) < 1e-12 and abs(abs(np.dot(out[2:], a[1])) - 1.0) < 1e-12
    assert row_from_projection(np.diag([1.0, 0.0])) == pytest.approx([0.0, 1.0])


def test_callable_constraints_normalise():
    cons = CallableConstraints(lambda leg, k, q: np.array([3.0, 4.0]) if leg == 0 else np.zeros(2))
    out = [0.0] * 4
    cons.rows(0, 0, np.zeros(4), out)
    assert out == pytest.approx([0.6, 0.8, 0.0, 0.0])


def test_mean_cycle():
    frac = np.linspace(0, 1, 1000, endpoint=False)
    tmpl = mean_cycle(np.stack([np.sin(2 * np.pi * frac), frac], axis=1), frac, n_points=10)
    assert tmpl.shape == (10, 2)
    assert tmpl[:, 1] == pytest.approx(np.arange(10) / 10 + 0.0495, abs=1e-9)
    with pytest.raises(ValueError, match="bin"):
        mean_cycle(np.zeros(5), np.zeros(5), n_points=10)


def test_unsafe_safe_damping_rejected():
    limits = {j: JointLimits(-1.0, 1.0, 10.0, 5.0) for j in JOINTS}  # 2 N m s/rad x 10 rad/s > 5 N m
    with pytest.raises(InputError, match="safe_damping"):
        Controller(Transparent(), EventPhaseEstimator(), AssistConfig(), limits)


def test_reset_clears_counts():
    ctl = _walking_controller()
    for i in range(5):
        ctl.step(_good(i))
    assert ctl.stats()["qp_solved"] == 5 and ctl.stats()["ticks"] == 5
    ctl.reset()
    assert ctl.stats()["qp_solved"] == 0 and ctl.stats()["ticks"] == 0


def test_config_errors_name_the_key():
    with pytest.raises(InputError, match="damping"):
        AssistConfig(damping=-1.0)
    with pytest.raises(InputError, match="unknown key 'gian'"):
        AssistConfig.from_mapping({"gian": [1.0]})
    assert AssistConfig.from_mapping({"gain": [1.0, 2.0, 3.0]}).gain == (1.0, 2.0, 3.0)
    with pytest.raises(InputError, match="gain has 2 values for 3 phases"):
        NullspaceCorrection(LimitCyclePolicy(), PhaseConstraints.from_angles([0, 1, 2]), AssistConfig(gain=(1.0, 2.0)))
    with pytest.raises(InputError, match="velocity_tolerance = -0.01"):
        AssistConfig(velocity_tolerance=-0.01)
    with pytest.raises(InputError, match="velocity_tolerance = 50 N m leaves no torque"):  # D 10 x 5 rad/s
        limits = {j: JointLimits(-3.0, 3.0, 10.0, 40.0) for j in JOINTS}
        Controller(Transparent(), ClockPhaseEstimator(1.0), AssistConfig(velocity_tolerance=5.0), limits)


def test_torque_bound_leaves_the_velocity_tolerance_free():
    """A correction held at the torque limit: hand-computed, D (v - u) = -(tau_max - D tol) exactly."""
    limits = {j: JointLimits(-3.0, 3.0, 10.0, 40.0) for j in JOINTS}
    for tol, bound in ((0.0, 40.0), (0.0055, 39.945)):
        cfg = AssistConfig(velocity_tolerance=tol, rate_limit=1e6, deadband=(0.0,), gain=(50.0,), boundary_fade=0.0)
        policy = LimitCyclePolicy(nullspace_spread=[0.0, 0.0, 0.0])
        ctl = Controller(
            NullspaceCorrection(policy, PhaseConstraints.from_angles([0.0, 0.0, 0.0]), cfg),
            ClockPhaseEstimator(1.0),
            cfg,
            limits,
        )
        # rows (1, 0): the correction is along the knee; the policy at (0.3, 1.5) asks for a knee velocity far from 3
        c = ctl.step(sensors(0.1, [0.3, 1.5, 0.3, 1.5], [0.0, 3.0, 0.0, 3.0]))
        torque = c.damping * (c.velocity - np.array([0.0, 3.0, 0.0, 3.0]))
        np.testing.assert_allclose(np.abs(torque[[1, 3]]), bound, atol=1e-9)


# --------------------------------------------------------------------------------------- walking runs
@pytest.mark.parametrize("solver", ["osqp", "exact"])
def test_walking_run_keeps_every_limit(shared_data, solver):
    from exoctrl.control.synthetic import normative_signals

    sig = normative_signals(shared_data / "normative" / "gaitutils_normal.gcd", duration=8.0, seed=3)
    cfg = AssistConfig(solver=solver, gain=(2.0,))
    policy = LimitCyclePolicy(center=(0.3, 0.6), rho=0.45, nullspace_spread=[0.05, 0.05, 0.05])
    ctl = Controller(
        NullspaceCorrection(policy, PhaseConstraints.from_angles([0.3, 1.2, 2.0]), cfg), EventPhaseEstimator(), cfg
    )
    s = Sensors()
    d_prev = np.zeros(4)
    solved = 0
    for i in range(sig.t.size):
        c = ctl.step(sig.sensors(i, s))
        assert np.all(np.abs(c.velocity) <= ctl.v_max)
        assert np.all(np.abs(c.damping * (c.velocity - s.qd) + c.torque_ff) <= ctl.tau_max + 1e-9)
        if c.qp_status in (QP_SOLVED, QP_RATE_RELAXED):
            solved += 1
            if c.qp_status == QP_SOLVED:
                assert np.all(np.abs(c.delta_u - d_prev) <= cfg.rate_limit * cfg.dt + 1e-12)
            r = ctl._rows
            assert abs(r[0] * c.delta_u[0] + r[1] * c.delta_u[1]) <= 1e-9
            assert abs(r[2] * c.delta_u[2] + r[3] * c.delta_u[3]) <= 1e-9
        d_prev = c.delta_u.copy()
    st = ctl.stats()
    assert st["ticks"] == sig.t.size and st["qp_solved"] == solved
    # the event estimator locks at the second heel strike (~2.4 s); after that nearly every tick solves
    assert st["phase_lost"] < 0.35 * sig.t.size
    assert solved >= 0.98 * (sig.t.size - st["phase_lost"])
    assert st["qp_failures"] == st["qp_failed"] == 0 and st["qp_rate_relaxed"] == st["rate_relaxed"] > 0


def test_correction_leaves_the_task_velocity_alone():
    """A kinematic patient u = a b + N pi_patient(x) with the exo adding delta_u. With K = 1, lam = mu = 0 and
    no active limit the QP returns d = e = N (pi_ref - u): the corrected motion has exactly the reference's
    nullspace velocity while a . (u + d) = b, the patient's own task velocity, is untouched."""
    cfg = AssistConfig(gain=(1.0,), deadband=(0.0,), rate_limit=1e4, lam=0.0, mu=0.0, boundary_fade=0.0)
    ref = LimitCyclePolicy(center=(0.3, 0.6), rho=0.4)
    patient = LimitCyclePolicy(center=(0.3, 0.6), rho=0.25, omega=3.0)  # a smaller, slower cycle
    theta = 1.1
    a = np.array([np.cos(theta), np.sin(theta)])
    N = np.eye(2) - np.outer(a, a)
    ctl = Controller(
        NullspaceCorrection(ref, PhaseConstraints.from_angles([theta] * 3), cfg), ClockPhaseEstimator(1.0), cfg, WIDE
    )
    x = np.array([0.5, 0.6, 0.2, 0.7])
    dt = cfg.dt
    for i in range(2000):
        b = 0.3 * np.sin(2 * np.pi * i * dt)  # the patient's own task velocity (speed, step length)
        u = np.concatenate([a * b + N @ patient.predict_one(x[:2]), a * b + N @ patient.predict_one(x[2:])])
        c = ctl.step(sensors(i * dt, x, u))
        assert c.qp_status == QP_SOLVED
        total = u + c.delta_u
        for leg in (0, 1):
            xs, us = x[2 * leg : 2 * leg + 2], total[2 * leg : 2 * leg + 2]
            assert a @ us == pytest.approx(b, abs=1e-9)
            np.testing.assert_allclose(N @ us, N @ ref.predict_one(xs), atol=1e-8)
        x = x + total * dt


def test_constraints_from_calibration_walk_recover_true_angles():
    """Algorithm 2 steps 3-4 (Eq. 5 then Eq. 8) on a synthetic cohort whose per-(subject, phase) constraint
    A is known (exoctrl.learning.make_walking_phase_data)."""
    from exoctrl.learning import angle_difference, make_walking_phase_data

    data = make_walking_phase_data(n_subjects=1, n_cycles=10, random_state=0)
    rows = PhaseConstraints.calibrate_leg(data.X, data.U, data.phases, 3, n_basis=20, random_state=0)
    for k in range(3):
        true = data.A[0, k, 0]
        err = angle_difference(np.arctan2(rows[k, 1], rows[k, 0]) % np.pi, np.arctan2(true[1], true[0]) % np.pi)
        assert np.rad2deg(err) < 3.0
    # both legs in JOINTS layout: draw each left sample's cycle fraction inside its phase, and give the right
    # leg a sample of the phase half a cycle later, so the right leg's truth is the same A per phase
    rng = np.random.default_rng(1)
    b = list(data.phase_boundaries) + [1.0]
    frac = np.array([rng.uniform(b[k], b[k + 1]) for k in data.phases])
    k_right = np.array([np.searchsorted(b, (f + 0.5) % 1.0, side="right") - 1 for f in frac])
    pick = np.array([rng.choice(np.flatnonzero(data.phases == k)) for k in k_right])
    q = np.concatenate([data.X, data.X[pick]], axis=1)
    qd = np.concatenate([data.U, data.U[pick]], axis=1)
    cons = PhaseConstraints.from_calibration(q, qd, frac, data.phase_boundaries, n_basis=20, random_state=0)
    for leg in (0, 1):
        for k in range(3):
            true = data.A[0, k, 0]
            got = cons.rows_[leg, k]
            assert abs(abs(got @ true) / np.linalg.norm(true) - 1.0) < 1e-2  # within ~8 degrees


@pytest.mark.filterwarnings("ignore::UserWarning")  # a tiny cohort: identifiability is not what this checks
def test_nullspace_controller_with_a_learned_reference():
    """The real exoctrl.learning ReferencePolicy wired in: deadband from its nullspace_spread, boundaries
    from its phase_boundaries, and the tick's correction equal to the projected error against its pi_ref."""
    from exoctrl.control.controller import nullspace_controller
    from exoctrl.learning import learn_reference, make_walking_phase_data

    data = make_walking_phase_data(n_subjects=3, n_cycles=6, random_state=0)
    ref = learn_reference(
        data.X,
        data.U,
        data.groups,
        phase_boundaries=data.phase_boundaries,
        n_basis=20,
        policy_n_basis=30,
        random_state=0,
    )
    cons = PhaseConstraints(data.A[0, :, 0])
    cfg = AssistConfig(gain=(1.0,), lam=0.0, mu=0.0, rate_limit=1e6, boundary_fade=0.0, deadband_scale=1.0)
    ctl = nullspace_controller(ref, cons, cfg, estimator=ClockPhaseEstimator(1.0, ref.phase_boundaries), limits=WIDE)
    assert ctl.correction.deadband == pytest.approx(list(ref.nullspace_spread))
    q = np.array([0.3, 0.5, 0.2, 0.7])
    qd = np.array([1.5, -2.0, -1.0, 2.5])
    c = ctl.step(sensors(0.2, q, qd))
    assert c.qp_status == QP_SOLVED
    for leg, k in ((0, 0), (1, 1)):  # t = 0.2: left phase 0, right fraction 0.7 -> phase 1
        a = cons.rows_[leg, k]
        e = (np.eye(2) - np.outer(a, a)) @ (ref.predict(q[None, 2 * leg : 2 * leg + 2])[0] - qd[2 * leg : 2 * leg + 2])
        db = ref.nullspace_spread[k]
        np.testing.assert_allclose(
            c.delta_u[2 * leg : 2 * leg + 2], e * max(0.0, 1 - db / np.linalg.norm(e)), atol=1e-8
        )
