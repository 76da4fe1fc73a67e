"""``exoctrl simulate`` / ``exoctrl demo`` as a user runs them."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

SUMMARY_KEYS = {
    "apd",
    "cadence",
    "step_length",
    "torque_rms",
    "torque_peak",
    "limit_hits",
    "qp_failures",
    "qp_rate_relaxed",
    "qp_max_rate_jump",
    "watchdog_events",
    "watchdog_latency_ms",
    "frames_rejected",
    "realtime_factor",
    "gps_own",
    "gps_normative",
    "swing_touchdowns",
    "step_length_symmetry",
    "swing_time_symmetry",
    "torque_rms_by_joint",
    "torque_saturation",
}


def exoctrl(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "exoctrl.cli", *args], capture_output=True, text=True, cwd=cwd)


def test_simulate_json_has_the_documented_keys_and_writes_outputs(tmp_path):
    proc = exoctrl(
        "simulate",
        "--duration",
        "6",
        "--pathology",
        "ankle-mass",
        "--inject",
        "bus-silence@5:0.05",
        "--json",
        "-o",
        str(tmp_path / "run"),
    )
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    assert SUMMARY_KEYS <= set(report["summary"])
    assert report["strides"] and {
        "apd",
        "cadence",
        "step_length",
        "hip_rom",
        "knee_rom",
        "gps_own",
        "gps_normative",
        "swing_touchdowns",
        "torque_rms_by_joint",
    } <= set(report["strides"][0])
    assert set(report["summary"]["torque_rms_by_joint"]) == {"hip_l", "knee_l", "hip_r", "knee_r"}
    assert report["summary"]["gps_own"] > 0 and "gps_own" in report["changes"]
    assert report["summary"]["silences_injected"] == 1 and report["summary"]["silences_safe"] == 1
    for path in [report["outputs"]["metrics"], report["outputs"]["can_log"], *report["outputs"]["figures"]]:
        assert Path(path).is_file() and Path(path).stat().st_size > 0
    log = (tmp_path / "run" / "can.asc").read_text()
    assert "Rx" in log or "Tx" in log


@pytest.mark.parametrize(
    "content, words",
    [
        ('[patient]\nsubject = "S9"\n', "patient.subject: unknown value 'S9'"),
        ('duration = "long"\n', "duration: expected a number"),
        ('[controller]\nkind = "nullspace"\ngain = "high"\n', "gain"),
        ("color = 1\n", "color: unknown key"),
    ],
)
def test_bad_scenario_is_one_line_and_exit_2(tmp_path, content, words):
    path = tmp_path / "s.toml"
    path.write_text(content)
    proc = exoctrl("simulate", "--config", str(path), "-o", str(tmp_path / "out"))
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0], proc.stderr
    assert not (tmp_path / "out").exists()  # nothing ran, nothing written


def test_bad_flags_are_one_line_and_exit_2(tmp_path):
    for args in (["--inject", "teleport@3"], ["--pathology", "wobbly"], ["--cadence", "500"]):
        proc = exoctrl("simulate", *args, "-o", str(tmp_path / "out"))
        assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, (args, proc.stderr)


def test_replay_reruns_the_controller_on_the_logged_feedback(tmp_path):
    from exoctrl.sim.closed_loop import ClosedLoop
    from exoctrl.sim.scenario import scenario_from_dict

    log = tmp_path / "none.asc"
    ClosedLoop(scenario_from_dict({"duration": 2.0, "controller": {"kind": "none"}}), can_log=log).run()
    proc = exoctrl("replay", str(log), "--controller", "none", "--json")
    assert proc.returncode == 0, proc.stderr
    rerun = json.loads(proc.stdout)["controller"]
    assert rerun["ticks"] >= 1990
    # transparent: set-point = measured velocity, so the re-run matches the log up to the 0.001 rad/s scale
    assert rerun["setpoint_rms_difference"] < 1e-3
    assert rerun["correction_rms"] == 0.0
