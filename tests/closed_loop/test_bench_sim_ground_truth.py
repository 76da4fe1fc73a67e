import json
import subprocess
import sys

import numpy as np
import pytest


def test_bench_sim_ground_truth_prints_its_keys():
    proc = subprocess.run(
        [sys.executable, "-m", "exoctrl.cli", "bench", "sim-ground-truth", "--quick", "--json"],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stderr
    r = json.loads(proc.stdout)
    assert {"calibration", "step1", "step1_median_nupe", "pi_error", "reference", "settings"} <= set(r)
    assert len(r["step1"]) == 3 and all(row["n"] > 100 for row in r["step1"])
    assert set(r["pi_error"]) == {"93", "119", "140"}
    assert {len(v) for v in r["calibration"].values()} == {6}
    assert set(r["pi_error_motion"]) == {"93", "119", "140"}
    assert set(r["pi_error_by_phase"]) == {"93", "119", "140"} and set(r["pi_error_ideal_path"]) == {"93", "119", "140"}
    assert "step1_velocity_median_nupe" in r
    # against the patient's true pi: Step 2 per phase keeps the flows of terminal swing and loading response apart
    # (the pooled Eq. 7 averages them where the orbit meets itself at heel strike)
    pp = r["per_phase_reference"]
    assert set(pp["pi_error"]) == {"93", "119", "140"}
    assert all(pp["pi_error"][c] < 0.7 * r["pi_error"][c] for c in r["pi_error"])
    assert all(pp["pi_error_by_phase"][c][0] < 0.5 * r["pi_error_by_phase"][c][0] for c in ("119", "140"))


PHI = np.linspace(0.0, 1.0, 400, endpoint=False)


def _walk_on(curves, subject: str, style: float, cadence: float, angle: np.ndarray) -> dict:
    """A trial exactly on ``curves``' x*(phi) (both legs), task rows at ``angle`` (rad) per sample."""
    x = np.column_stack([curves["hip"](PHI), curves["knee"](PHI)])
    rows = np.column_stack([np.cos(angle), np.sin(angle)])
    return {
        "subject": subject,
        "style": style,
        "cadence": cadence,
        "phase": PHI,
        "q": np.column_stack([x, x]),
        "A": np.stack([rows, rows], axis=1),
        "phase_k": np.column_stack([np.searchsorted([0.0, 0.5, 0.73], PHI, side="right") - 1] * 2),
    }


def test_pi_error_on_visited_states_is_zero_for_the_true_policy_and_scales_with_its_error():
    """A walk exactly on x*(phi) at 119 steps/min: a per-cycle reference returning dx*/dphi has error 0, one
    returning 1.1 dx*/dphi has 0.1 in every phase; a velocity reference must carry the stride frequency."""
    from exoctrl.sim.reference import healthy_curves

    from exoctrl.bench.sim_ground_truth import pi_error_motion, pi_errors_visited

    curves = healthy_curves()
    angle = np.where(PHI < 0.5, 0.3, np.where(PHI < 0.73, 1.2, 0.4))
    trial = _walk_on(curves, "S6", 0.0, 119.0, angle)
    phi, x = PHI, trial["q"][:, :2]
    dxdphi = np.column_stack([curves["hip"].derivative(phi), curves["knee"].derivative(phi)])

    class Reference:
        def __init__(self, actions, values):
            self.metadata, self.values = {"actions": actions}, values

        def predict(self, X, phases=None):
            np.testing.assert_array_equal(X, x)
            return self.values

    f = 119.0 / 120.0
    for reference, expected in (
        (Reference("phase", dxdphi), 0.0),
        (Reference("phase", 1.1 * dxdphi), 0.1),
        (Reference("velocity", f * dxdphi), 0.0),
        (Reference("velocity", dxdphi), 1 / f - 1),
    ):
        total, by_phase = pi_errors_visited(reference, [trial])
        assert total["119"] == pytest.approx(expected, abs=1e-9)
        assert by_phase["119"] == pytest.approx([expected] * 3, abs=1e-9)
    # the measured motion in place of pi_ref (rad/s, no scaling)
    for qd, expected in ((f * dxdphi, 0.0), (0.9 * f * dxdphi, 0.1)):
        total, by_phase = pi_error_motion([dict(trial, qd=np.column_stack([qd, qd]))])
        assert total["119"] == pytest.approx(expected, abs=1e-9)
        assert by_phase["119"] == pytest.approx([expected] * 3, abs=1e-9)


def test_pi_error_of_a_styled_walker_is_against_its_own_policy():
    """A walk exactly on S5's own x*(phi) at style 1: a reference returning S5's dx*/dphi has error 0, the
    normative mean's does not (its error is the style)."""
    from exoctrl.sim.reference import healthy_curves
    from exoctrl.sim.style import personal_curves

    from exoctrl.bench.sim_ground_truth import pi_errors_visited

    own, mean = personal_curves("S5", 1.0), healthy_curves()
    trial = _walk_on(own, "S5", 1.0, 106.0, np.full_like(PHI, 0.7))
    phi = PHI

    class Reference:
        metadata = {"actions": "phase"}

        def __init__(self, curves):
            self.values = np.column_stack([curves["hip"].derivative(phi), curves["knee"].derivative(phi)])

        def predict(self, X, phases=None):
            return self.values

    assert pi_errors_visited(Reference(own), [trial])[0]["106"] == pytest.approx(0.0, abs=1e-9)
    assert pi_errors_visited(Reference(mean), [trial])[0]["106"] > 0.05


def test_pi_error_of_the_limit_cycle_walker_is_against_the_pi_it_ran():
    """The limit-cycle patient's pi runs at each leg's own stride frequency (metronome-corrected: at a slow cue
    its swing is faster than the cue's rhythm). On x*(phi), with the left leg at 1.14 x the cue's frequency,
    motion at that rate has error 0; a reference scaled by the cue's frequency (as the controller, which
    measures the cadence, scales it) has 1 - 1 / 1.14 in every phase."""
    from exoctrl.sim.reference import healthy_curves

    from exoctrl.bench.sim_ground_truth import pi_error_motion, pi_errors_visited

    curves = healthy_curves()
    trial = _walk_on(curves, "S6", 0.0, 93.0, np.full_like(PHI, 0.5))
    f_cue = 93.0 / 120.0
    f_leg = 1.14 * f_cue
    trial.update(policy="limit-cycle", stride_frequency=np.full((PHI.size, 2), f_leg))
    dxdphi = np.column_stack([curves["hip"].derivative(PHI), curves["knee"].derivative(PHI)])

    class Reference:
        metadata = {"actions": "phase"}

        def predict(self, X, phases=None):
            return dxdphi

    total, by_phase = pi_error_motion([dict(trial, qd=np.column_stack([f_leg * dxdphi] * 2))])
    assert total["93"] == pytest.approx(0.0, abs=1e-9)
    total, by_phase = pi_errors_visited(Reference(), [trial])
    assert by_phase["93"] == pytest.approx([1 - 1 / 1.14] * 3, abs=1e-9)
