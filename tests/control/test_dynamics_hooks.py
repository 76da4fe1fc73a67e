"""Constraint rows from the foot Jacobian and gravity feed-forward, with real Pinocchio (exoctrl.dynamics)."""

from __future__ import annotations

import numpy as np
import pytest

from exoctrl.control.config import AssistConfig
from exoctrl.control.constraints import foot_constraints
from exoctrl.control.controller import Controller, gravity_feedforward
from exoctrl.control.corrections import NullspaceCorrection
from exoctrl.control.phase import ClockPhaseEstimator
from exoctrl.control.synthetic import LimitCyclePolicy
from exoctrl.control.types import QP_SOLVED, Sensors

pytest.importorskip("pinocchio")


@pytest.fixture(scope="module")
def body():
    from exoctrl.sim.world import subject_dynamics

    return subject_dynamics("S1")


def test_foot_rows_keep_the_task_coordinate_still(body):
    cfg = AssistConfig(lam=0.0, mu=0.0, rate_limit=1e5, gain=(1.0,), deadband=(0.0,))
    cons = foot_constraints(body)
    ctl = Controller(NullspaceCorrection(LimitCyclePolicy(), cons, cfg), ClockPhaseEstimator(1.0), cfg)
    q = np.array([0.3, 0.5, -0.1, 0.2])
    qd = np.array([0.4, -0.8, 0.2, 0.6])
    for t, axes in ((0.1, (0, 1)), (0.6, (1, 0)), (0.8, (0, 0))):  # left phase 0 / 1 / 2, right +0.5
        ctl.reset()
        c = ctl.step(Sensors(t=0.0, q=q, qd=qd, contact=np.zeros(2)))
        c = ctl.step(Sensors(t=t, q=q + 1e-6, qd=qd, contact=np.zeros(2)))
        assert c.qp_status == QP_SOLVED and np.linalg.norm(c.delta_u) > 1e-3
        # moving the joints by the correction alone leaves the constrained ankle coordinate still (to O(h^2))
        h = 1e-5
        p0 = body.feet(q + 1e-6)[0]
        p1 = body.feet(q + 1e-6 + h * c.delta_u)[0]
        for leg, axis in enumerate(axes):
            assert abs(p1[leg, axis] - p0[leg, axis]) / h < 1e-4
            # and the free coordinate does move: the correction is not zero in task space
            assert abs(p1[leg, 1 - axis] - p0[leg, 1 - axis]) / h > 1e-4


def test_gravity_feedforward_in_commands():
    from exoctrl.sim.world import subject_dynamics

    exo = subject_dynamics("S1", part="exo")
    ctl = Controller(
        NullspaceCorrection(LimitCyclePolicy(), foot_constraints(exo), AssistConfig()),
        ClockPhaseEstimator(1.0),
        feedforward=gravity_feedforward(exo),
    )
    q = np.array([0.3, 0.5, -0.1, 0.2])
    c = ctl.step(Sensors(t=0.0, q=q, qd=np.zeros(4), contact=np.zeros(2)))
    np.testing.assert_allclose(c.torque_ff, exo.gravity(q))
