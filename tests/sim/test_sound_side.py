"""The sound-side reference: a personal pi learnt from one leg of one walk, against the curves that made the walk."""

from __future__ import annotations

import numpy as np
import pytest
from exoctrl.sim.reference import healthy_curves
from exoctrl.sim.rehab import SOUND_SIDE, reference_digest, run_rehab
from exoctrl.sim.scenario import scenario_from_dict
from exoctrl.sim.style import personal_curves

from exoctrl.cli import main
from exoctrl.gait.dataset import build_arrays
from exoctrl.gait.model import GaitTrial
from exoctrl.gait.phases import DEFAULT_PHASES
from exoctrl.gait.preprocess import PreprocessConfig, prepare_trial
from exoctrl.gait.training import learn_sound_side

CADENCE = 106.0
THIGH, SHANK = 0.42, 0.41


def _walk(curves, seconds: float = 20.0):
    """A leg exactly on ``curves``' x*(phi) at CADENCE, sampled at 100 Hz, heel strike at phi = 0."""
    f = CADENCE / 120.0
    t = np.arange(0.0, seconds, 0.01)
    phi = (t * f) % 1.0
    return t, curves["hip"](phi), curves["knee"](phi), np.arange(0.0, seconds, 1.0 / f)


def _nullspace_error(reference, curves, t, hip, knee, hs) -> float:
    """Median |N (pi_ref - dx*/dphi)| / |N dx*/dphi| over the walk's samples, N from its kinematic task rows."""
    legs = {"leg_length": THIGH + SHANK, "thigh_length": THIGH, "shank_length": SHANK}
    trial = GaitTrial("p", "1", t, {"hip_r": hip, "knee_r": knee}, heel_strikes={"right": hs}, cadence=CADENCE, **legs)
    arrays = build_arrays([prepare_trial(trial, PreprocessConfig(phase_boundaries=DEFAULT_PHASES))])
    rows = arrays.task_rows()
    N = np.eye(2)[None] - rows[:, :, None] * rows[:, None, :]
    true = np.column_stack([curves["hip"].derivative(arrays.fraction), curves["knee"].derivative(arrays.fraction)])
    diff = np.einsum("nij,nj->ni", N, reference.predict(arrays.X) - true)
    return float(np.median(np.linalg.norm(diff, axis=1) / np.linalg.norm(np.einsum("nij,nj->ni", N, true), axis=1)))


def test_learns_the_policy_that_made_the_walk_and_not_another_one():
    mean, styled = healthy_curves(), personal_curves("S5", 1.0)
    walk = _walk(styled)
    right = learn_sound_side(*walk, side="right", cadence=CADENCE, thigh_length=THIGH, shank_length=SHANK)
    assert right.metadata["actions"] == "phase" and right.metadata["sound_side"] == "right"
    assert _nullspace_error(right, styled, *walk) < 0.1  # the person's own pi
    assert _nullspace_error(right, mean, *_walk(mean)) > 0.2  # not the normative mean's
    left = learn_sound_side(*walk, side="left", cadence=CADENCE, thigh_length=THIGH, shank_length=SHANK)
    x = np.column_stack([styled["hip"](np.linspace(0, 1, 50)), styled["knee"](np.linspace(0, 1, 50))])
    np.testing.assert_array_equal(left.predict(x), right.predict(x))  # one policy of a leg's state


@pytest.mark.parametrize("side", ["both", "", None])
def test_bad_side(side):
    from exoctrl.errors import InputError

    with pytest.raises(InputError, match="side"):
        learn_sound_side(*_walk(healthy_curves()), side=side, cadence=CADENCE, thigh_length=THIGH, shank_length=SHANK)


def test_digest_names_the_method():
    assert reference_digest(SOUND_SIDE) != reference_digest("default")


def _sound_side_trial(pathology: str) -> dict:
    from exoctrl.sim.rehab import load_reference

    scenario = scenario_from_dict(
        {
            "duration": 10.0,
            "seed": 9,
            "patient": {"subject": "S6", "pathology": pathology},
            "reference": {"path": SOUND_SIDE},
        }
    )
    return run_rehab(scenario, load_reference(SOUND_SIDE), own_reference=False)


def test_help_goes_to_the_impaired_leg_and_a_healthy_walker_is_left_alone():
    """Assistance as needed (issue 11's rules): a stiff left knee gets its help on the left, the right leg at most a
    quarter of it; a healthy walker gets at most 1 N m RMS at any joint: the band is the sound leg's own error at the
    controller's ticks, not the smoothed training residual (which left 1-1.6 N m at a healthy knee)."""
    stiff = _sound_side_trial("stiff-knee")
    torque = stiff["summary"]["torque_rms_by_joint"]
    left, right = np.hypot(torque["hip_l"], torque["knee_l"]), np.hypot(torque["hip_r"], torque["knee_r"])
    assert right <= 0.25 * left and torque["knee_l"] > 2.0
    assert stiff["summary"]["limit_hits"] == 0 and stiff["changes"]["apd"] < 0
    healthy = _sound_side_trial("none")["summary"]["torque_rms_by_joint"]
    assert max(healthy.values()) <= 1.0 and max(healthy.values()) < 0.2 * torque["knee_l"]


def _trial(pathology: str, band: str) -> dict:
    from exoctrl.sim.rehab import load_reference

    scenario = scenario_from_dict(
        {"duration": 10.0, "seed": 9, "patient": {"subject": "S6", "pathology": pathology}, "reference": {"band": band}}
    )
    return run_rehab(scenario, load_reference("default"), own_reference=False)


def _right_over_left(report: dict) -> float:
    torque = report["summary"]["torque_rms_by_joint"]
    return float(np.hypot(torque["hip_r"], torque["knee_r"]) / np.hypot(torque["hip_l"], torque["knee_l"]))


def test_the_sound_legs_band_keeps_the_shipped_references_help_on_the_impaired_leg():
    """The default band (the right leg's own error against the shipped pi_ref in the unassisted walk): a left ankle mass
    gets its help on the left, the right leg, which adapts to the mass, at most a quarter of it, where the band the
    reference learnt from its cohort gives the right leg more than that; a healthy walker gets at most 1 N m RMS."""
    own = _trial("ankle-mass", "calibration")
    assert _right_over_left(own) <= 0.25 and own["summary"]["torque_rms_by_joint"]["knee_l"] > 1.0
    assert own["summary"]["limit_hits"] == 0 and own["changes"]["apd"] < 0
    assert _right_over_left(_trial("ankle-mass", "learnt")) > 0.25  # the check can fail: the cohort's band
    assert max(_trial("none", "calibration")["summary"]["torque_rms_by_joint"].values()) <= 1.0


def test_calibrated_reference_follows_the_scenario():
    """Which reference the controller gets after the calibration walk: the sound leg's band only for the nullspace
    controller with band = "calibration"; the reference file as it is otherwise."""
    from exoctrl.sim.closed_loop import ClosedLoop, calibrate_constraints
    from exoctrl.sim.rehab import SETTLE, calibrated_reference, load_reference, uses_calibration_walk

    base = load_reference("default")
    scenario = scenario_from_dict({"duration": 8.0, "seed": 1, "patient": {"subject": "S6"}})
    trace = ClosedLoop(scenario, reference=base, controller="none").run().trace
    rows = calibrate_constraints(trace, tuple(base.phase_boundaries), subject="S6", settle=SETTLE)
    own = calibrated_reference(base, trace, scenario, rows)
    assert uses_calibration_walk(scenario) and own is not base and "right leg" in own.metadata["band"]
    assert own.nullspace_band.shape == base.nullspace_band.shape and (own.nullspace_band != base.nullspace_band).any()
    for other in ({"reference": {"band": "learnt"}}, {"controller": {"kind": "template"}}):
        s = scenario_from_dict({"duration": 8.0, "patient": {"subject": "S6"}, **other})
        assert not uses_calibration_walk(s) and calibrated_reference(base, trace, s, rows) is base


def test_the_simulated_patient_refuses_it(tmp_path, capsys):
    config = tmp_path / "s.toml"
    config.write_text('[reference]\npath = "sound-side"\n')
    assert main(["patient", "--config", str(config), "--duration", "1"]) == 2
    err = capsys.readouterr().err
    assert "sound-side" in err and err.count("\n") == 1
