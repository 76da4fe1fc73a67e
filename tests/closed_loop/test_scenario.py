import pytest
from exoctrl.sim.scenario import Fault, load_scenario, parse_fault, scenario_from_dict

from exoctrl.errors import InputError


def test_fault_grammar():
    assert parse_fault("bus-silence@10") == Fault("bus-silence", at=10.0, duration=0.05)
    assert parse_fault("bus-silence@2.5:0.2") == Fault("bus-silence", at=2.5, duration=0.2)
    assert parse_fault("drop:0.01") == Fault("drop", value=0.01)
    assert parse_fault("late:3") == Fault("late", value=3.0)
    assert parse_fault("garbage:200") == Fault("garbage", value=200.0)
    assert parse_fault("sensor-nan@20").kind == "sensor-nan"
    assert parse_fault("stuck-sensor@5:1").duration == 1.0


@pytest.mark.parametrize(
    "text, words",
    [
        ("teleport@3", "unknown kind 'teleport'"),
        ("drop:1.5", "drop probability"),
        ("drop@3", "takes a value"),
        ("bus-silence:3", "takes a time"),
        ("bus-silence@x", "not a number"),
        ("bus-silence@-1", ">= 0"),
    ],
)
def test_bad_faults_are_named(text, words):
    with pytest.raises(InputError, match=words):
        parse_fault(text)


def test_fault_window():
    f = Fault("bus-silence", at=1.0, duration=0.5)
    assert not f.active(0.99) and f.active(1.0) and f.active(1.49) and not f.active(1.5)
    assert Fault("drop", value=0.1).active(123.0)


def test_defaults_and_schedule():
    s = scenario_from_dict({"treadmill": {"cadence": 93, "schedule": [[10, 119], [20, 140]]}})
    assert s.cadence_at(0) == 93 and s.cadence_at(10) == 119 and s.cadence_at(25) == 140
    assert s.controller == "nullspace" and s.bus["interface"] == "exoctrl-sim"
    assert s.reference == "default" and s.band == "calibration"  # the deadband of the patient's own sound leg
    assert scenario_from_dict({"reference": {"band": "learnt"}}).band == "learnt"


def test_every_problem_is_reported_with_its_key(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(
        'durration = 5\nseed = "x"\n[patient]\nsubject = "S9"\nsevere = 1\n'
        '[treadmill]\ncadence = 300\n[controller]\nkind = "magic"\n[reference]\nband = "wide"\n'
    )
    with pytest.raises(InputError) as info:
        load_scenario(path, subjects=("S1", "S2"), pathologies=("ankle-mass",))
    msg = str(info.value)
    for words in (
        "durration: unknown key",
        "seed: expected an integer",
        "patient.subject: unknown value 'S9'",
        "patient.severe: unknown key",
        "treadmill.cadence: 300 is outside 40..160",
        "controller.kind: unknown value 'magic'",
        "reference.band: unknown value 'wide' (one of calibration, learnt)",
        str(path),
    ):
        assert words in msg


def test_not_toml(tmp_path):
    path = tmp_path / "x.toml"
    path.write_text("[[[")
    with pytest.raises(InputError, match="not valid TOML"):
        load_scenario(path)


def test_segment_length_error_key():
    from exoctrl.sim.scenario import scenario_from_dict

    from exoctrl.errors import InputError

    assert scenario_from_dict({}).segment_length_error == 0.05
    assert scenario_from_dict({"calibration": {"segment_length_error": 0.2}}).segment_length_error == 0.2
    for bad in (0.31, -0.01, "big"):
        with pytest.raises(InputError, match="calibration.segment_length_error"):
            scenario_from_dict({"calibration": {"segment_length_error": bad}})


def test_cli_bad_segment_length_error_is_one_line_exit_2(tmp_path):
    import subprocess
    import sys

    path = tmp_path / "s.toml"
    path.write_text("[calibration]\nsegment_length_error = 0.5\n")
    proc = subprocess.run(
        [sys.executable, "-m", "exoctrl.cli", "simulate", "--config", str(path), "-o", str(tmp_path / "out")],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "calibration.segment_length_error" in lines[0], proc.stderr
    assert not (tmp_path / "out").exists()


def test_leg_chain_calibration_is_the_pinocchio_one_with_the_true_segments_and_differs_with_the_nominal():
    import numpy as np
    from exoctrl.sim.anthropometry import get_subject, nominal_leg_chain
    from exoctrl.sim.world import PELVIC_TILT, subject_dynamics

    from exoctrl.control.constraints import PhaseConstraints
    from exoctrl.kinematics import LegChain

    rng = np.random.default_rng(0)
    n = 600
    frac = np.arange(n) / n
    q = np.column_stack(
        [
            0.3 * np.sin(2 * np.pi * frac),
            0.6 + 0.5 * np.sin(2 * np.pi * frac + 1),
            0.3 * np.sin(2 * np.pi * frac + np.pi),
            0.6 + 0.5 * np.sin(2 * np.pi * frac + 1 + np.pi),
        ]
    )
    q += 0.01 * rng.standard_normal(q.shape)
    s = get_subject("S6")
    exact = PhaseConstraints.from_leg_chain(LegChain(s.thigh_length, s.shank_length, PELVIC_TILT), q, frac)
    pin = PhaseConstraints.from_foot_jacobian(subject_dynamics("S6"), q, frac)
    assert np.allclose(exact.rows_, pin.rows_, atol=1e-8)
    nominal = PhaseConstraints.from_leg_chain(nominal_leg_chain("S6", 0.0), q, frac)
    worse = PhaseConstraints.from_leg_chain(nominal_leg_chain("S6", 0.3), q, frac)
    angle = lambda a, b: np.degrees(np.arccos(np.clip(np.abs(np.sum(a * b, axis=-1)), 0, 1)))  # noqa: E731
    assert angle(nominal.rows_, pin.rows_).max() < angle(worse.rows_, pin.rows_).max()
    assert angle(worse.rows_, pin.rows_).max() > 1.0  # a 30 % ratio error is visible


def test_a_cadence_the_patient_cannot_walk_is_refused_before_anything_runs(tmp_path):
    import subprocess
    import sys

    # S1 does not walk at 200 steps/min (no heel strike in 12 s); the scenario says so, naming the key
    proc = subprocess.run(
        [sys.executable, "-m", "exoctrl.cli", "simulate", "--cadence", "200", "-o", str(tmp_path / "out")],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2 and "treadmill.cadence" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and not (tmp_path / "out").exists()
