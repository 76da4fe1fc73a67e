"""The default solver change (issue 12: "exact" instead of "osqp") in a closed loop: the same scenario and seed
with either solver gives the same strides, and joint angles and corrections within the stated tolerances.

Why they agree: per tick the two answers differ by rounding (about 1e-13 rad/s, ``test_qp.py``), far below the
command frame's velocity resolution (0.001 rad/s), so the same frames go out unless a set-point lands within
rounding of a resolution step. Such a flip (one step, 0.001 rad/s, for one tick moves the joint by about 1e-6 rad)
can in turn flip a fed-back velocity by one step of the Feedback frame (0.01 rad/s), which the gain-3 correction
turns into up to 0.03 rad/s for the few ticks the QP's smoothing takes to forget it. The tolerances allow that,
on a small share of the ticks; a difference in the QP itself (a wrong vertex: 0.1 rad/s and more) fails them.
"""

from __future__ import annotations

import numpy as np
import pytest

ANGLE_TOL = 1e-5  # rad
GAIN = 3.0
CORRECTION_TOL = GAIN * 0.01  # rad/s: one velocity step of the Feedback frame, through the gain
FLIPPED_TICKS = 0.05  # largest share of the ticks on which the corrections differ beyond rounding


@pytest.fixture(scope="module")
def runs():
    from exoctrl.sim.closed_loop import ClosedLoop, calibrate_constraints
    from exoctrl.sim.rehab import load_reference
    from exoctrl.sim.scenario import scenario_from_dict

    reference = load_reference("default")

    def scenario(solver: str):
        return scenario_from_dict(
            {
                "duration": 6.0,
                "seed": 7,
                "patient": {"subject": "S6", "pathology": "ankle-mass"},
                "controller": {"kind": "nullspace", "gain": [GAIN], "deadband_scale": 0.3, "solver": solver},
            }
        )

    baseline = ClosedLoop(scenario("osqp"), reference=reference, controller="none").run()
    rows = calibrate_constraints(baseline.trace, tuple(reference.phase_boundaries), subject="S6", settle=3.0)
    return {s: ClosedLoop(scenario(s), reference=reference, constraints=rows).run() for s in ("osqp", "exact")}


def test_default_solver_is_exact():
    from exoctrl.control.config import AssistConfig

    assert AssistConfig().solver == "exact"


def test_exact_and_osqp_give_the_same_closed_loop_run(runs):
    from exoctrl.sim.outcomes import foot_events

    a, b = runs["osqp"].trace, runs["exact"].trace
    assert a.n == b.n == 6000
    for leg in (0, 1):
        strikes = foot_events(a, leg)["heel_strikes"].tolist()
        assert len(strikes) >= 4 and strikes == foot_events(b, leg)["heel_strikes"].tolist()
    assert np.max(np.abs(a.q - b.q)) <= ANGLE_TOL
    diff = np.abs(a.delta_u - b.delta_u).max(axis=1)
    assert diff.max() <= CORRECTION_TOL and np.mean(diff > 1e-9) <= FLIPPED_TICKS
    np.testing.assert_array_equal(a.faults, b.faults)
    sa, sb = runs["osqp"].controller_stats, runs["exact"].controller_stats
    # the assisted part really ran the QP, and both solved every tick they were given
    assert sa["qp_solved"] == sb["qp_solved"] > 3000 and sa["qp_failures"] == sb["qp_failures"] == 0
