import json
import math
import subprocess
import sys

import numpy as np
import pytest
from exoctrl.sim.oracle import HealthyPolicyOracle
from exoctrl.sim.patient import PatientSim

from exoctrl.bench.assist_bound import grid_points, nullspace_shares
from exoctrl.control import PhaseConstraints
from exoctrl.errors import InputError
from exoctrl.gait.indices import cycle_grid


def _nullspace(a):
    a = a / np.linalg.norm(a)
    return np.eye(2) - np.outer(a, a)


def test_oracle_is_the_patients_own_healthy_pi_in_the_nullspace():
    """Without motor noise the healthy patient intends u = A^+ b + N pi(x_plan) (Eq. 2): N u is N pi, the
    oracle's pi at the plan, to the patient's table interpolation."""
    patient = PatientSim("S6", None, noise=0.0)
    oracle = HealthyPolicyOracle(patient.cadence).attach(patient)
    compared = 0
    for n in range(1, 230):
        for _ in range(5):  # the intention is recomputed every control step (5 physics steps)
            state = patient.step()
        if n % 23:
            continue
        for leg in (0, 1):
            N = _nullspace(state.A[leg])
            plan = patient._plan[2 * leg : 2 * leg + 2]
            expected = N @ state.u_intended[2 * leg : 2 * leg + 2]
            np.testing.assert_allclose(N @ oracle.healthy_pi(leg, plan), expected, rtol=1e-3, atol=1e-3)
            compared += 1
    assert compared == 18  # both legs at 9 control steps over two strides


def test_oracle_answers_left_then_right_within_a_tick():
    patient = PatientSim("S6", "stiff-knee", noise=0.0)
    oracle = HealthyPolicyOracle(patient.cadence).attach(patient)
    patient.run(0.7)  # left leg in swing, where the stiff knee changes the patient's own pi
    x_left, x_right = np.array([0.1, 0.9]), np.array([0.3, 0.2])
    out = np.zeros(2)
    left = oracle.predict_one(x_left, out=out).copy()
    right = oracle.predict_one(x_right)
    np.testing.assert_array_equal(left, oracle.healthy_pi(0, x_left))
    np.testing.assert_array_equal(right, oracle.healthy_pi(1, x_right))
    with pytest.raises(InputError, match="more than two legs"):
        oracle.predict_one(x_left)
    patient.step()
    np.testing.assert_array_equal(oracle.predict_one(x_left), oracle.healthy_pi(0, x_left))


def test_oracle_deadband_band_is_the_references_in_rad_per_s():
    class PerCycle:
        metadata = {"actions": "phase"}
        nullspace_band = (1.0, 2.0)

    class Velocity:
        metadata = {"actions": "velocity"}
        nullspace_band = (1.0, 2.0)

    assert HealthyPolicyOracle(60.0, band_from=PerCycle()).nullspace_band == [0.5, 1.0]
    assert HealthyPolicyOracle(60.0, band_from=Velocity()).nullspace_band == [1.0, 2.0]
    assert HealthyPolicyOracle(60.0).nullspace_band is None
    assert HealthyPolicyOracle(60.0).metadata == {"actions": "velocity"}


def test_oracle_in_the_closed_loop_corrects_towards_the_healthy_pi():
    from exoctrl.sim.closed_loop import ClosedLoop
    from exoctrl.sim.scenario import scenario_from_dict

    scenario = scenario_from_dict(
        {"duration": 4.0, "seed": 1, "patient": {"subject": "S6", "pathology": "stiff-knee"}, "controller": {}}
    )
    oracle = HealthyPolicyOracle(scenario.cadence)
    rows = PhaseConstraints.from_angles([0.3, 1.2, 0.4])
    loop = ClosedLoop(scenario, reference=oracle, constraints=rows)
    oracle.attach(loop.patient)
    trace = loop.run().trace
    assert np.abs(trace.delta_u).max() > 0.05  # corrections were made, two legs asked for every tick


def test_nullspace_shares_split_a_known_deviation_exactly():
    """Rows a_k per phase, deviation alpha a_k + beta n_k (n_k orthogonal to a_k): the nullspace share is
    sum beta^2 / sum (alpha^2 + beta^2), task and nullspace shares add to 1, and the GPS of the whole and of
    the task part follow from the same sums."""
    from exoctrl.sim.outcomes import gps

    boundaries = (0.0, 0.5, 0.73)
    theta = np.array([0.3, 1.2, -0.4])
    rows = PhaseConstraints.from_angles(theta)
    grid = cycle_grid()
    k = np.searchsorted(boundaries, grid % 1.0, side="right") - 1
    a = np.column_stack([np.cos(theta[k]), np.sin(theta[k])])
    n = np.column_stack([-a[:, 1], a[:, 0]])
    alpha = np.array([0.02 * np.sin(2 * np.pi * grid), 0.01 * np.cos(4 * np.pi * grid)])
    beta = np.array([0.03 * np.cos(2 * np.pi * grid), 0.005 + 0.0 * grid])
    own = np.column_stack([0.2 + 0.1 * np.sin(2 * np.pi * grid)] * 4)
    deviation = np.hstack([alpha[leg][:, None] * a + beta[leg][:, None] * n for leg in (0, 1)])
    shares = nullspace_shares(own + deviation, own, rows, 120.0, boundaries)
    angle = shares["angle"]
    assert angle["left"] == pytest.approx(np.sum(beta[0] ** 2) / np.sum(alpha[0] ** 2 + beta[0] ** 2))
    assert angle["right"] == pytest.approx(np.sum(beta[1] ** 2) / np.sum(alpha[1] ** 2 + beta[1] ** 2))
    assert angle["both"] == pytest.approx(np.sum(beta**2) / np.sum(alpha**2 + beta**2))
    assert sum(p["fraction"] for p in angle["by_phase_left"]) == pytest.approx(1.0)
    assert shares["gps_own_unassisted"] == pytest.approx(gps(own + deviation, own)[0])
    task_gps = math.degrees(math.sqrt(np.sum(alpha**2) / own.size))
    assert shares["gps_own_task_part"] == pytest.approx(task_gps)
    assert shares["max_reduction_nullspace_only"] == pytest.approx(100 * (1 - task_gps / shares["gps_own_unassisted"]))
    assert 0.0 < shares["velocity"]["both"] < 1.0
    still = nullspace_shares(own, own, rows, 120.0, boundaries)
    assert math.isnan(still["angle"]["both"]) and math.isnan(still["max_reduction_nullspace_only"])


def test_grid_points_are_the_product_then_the_extras():
    points = grid_points({"gain": (1.0, 2.0), "deadband_scale": (0.0, 1.0)}, ({"gain": 8.0},))
    assert points == [
        {"gain": 1.0, "deadband_scale": 0.0},
        {"gain": 1.0, "deadband_scale": 1.0},
        {"gain": 2.0, "deadband_scale": 0.0},
        {"gain": 2.0, "deadband_scale": 1.0},
        {"gain": 8.0},
    ]


@pytest.mark.slow
def test_bench_assist_bound_quick_prints_its_keys(tmp_path):
    import os

    env = dict(os.environ, EXOCTRL_CACHE=str(tmp_path))
    proc = subprocess.run(
        [sys.executable, "-m", "exoctrl.cli", "bench", "assist-bound", "--quick", "--json"],
        capture_output=True,
        text=True,
        env=env,
    )
    assert proc.returncode == 0, proc.stderr
    r = json.loads(proc.stdout)
    assert {"settings", "unassisted", "grid", "oracle", "selected", "bound", "nullspace_share"} <= set(r)
    assert len(r["grid"]) == 4 and len(r["oracle"]) == 2
    for row in r["grid"] + r["oracle"]:
        assert set(row["report"]) == {"ankle-mass", "stiff-knee"}
    for pathology, by_seed in r["unassisted"].items():
        share = r["nullspace_share"][pathology]
        assert 0.0 <= share["velocity"]["both"] <= 1.0 and 0.0 <= share["angle"]["both"] <= 1.0
        # the decomposition is of the very curves gps_own compares
        assert share["gps_own_unassisted"] == pytest.approx(by_seed["9"]["gps_own"])


def test_torque_limits_scaled_reach_the_drives_and_are_restored():
    """The counterfactual device: the MuJoCo drives' control range (motor torque = limit / gear), a new CAN
    configuration and the outcomes' saturation limit all see the scaled limit inside the block, the real
    one after it, also when the block raises."""
    import mujoco
    from exoctrl.sim.outcomes import limit_arrays as outcome_limits
    from exoctrl.sim.world import EXO_GEAR, build_xml

    from exoctrl.bench.assist_bound import torque_limits_scaled
    from exoctrl.can.config import CanConfig
    from exoctrl.joints import DEFAULT_LIMITS

    real = {j: lim.torque_max for j, lim in DEFAULT_LIMITS.items()}

    def exo_ctrl_max():
        model = mujoco.MjModel.from_xml_string(build_xml("S6"))
        return model.actuator(f"exo_{next(iter(real))}").ctrlrange[1] * EXO_GEAR

    with pytest.raises(RuntimeError), torque_limits_scaled(4.0):
        assert exo_ctrl_max() == pytest.approx(4.0 * real["hip_l"])
        assert CanConfig().limits["knee_r"].torque_max == pytest.approx(4.0 * real["knee_r"])
        assert outcome_limits()["torque_max"] == pytest.approx(4.0 * np.array(list(real.values())))
        raise RuntimeError("the block fails")
    assert {j: lim.torque_max for j, lim in DEFAULT_LIMITS.items()} == real
    assert exo_ctrl_max() == pytest.approx(real["hip_l"])
