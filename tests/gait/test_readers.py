"""Readers against hand-made files with known values (units, knee sign, events, metadata, bad input)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from exoctrl.errors import InputError
from exoctrl.gait import ReadOptions, read_c3d_events, read_events_table, read_trials

HEADER = "subject,trial,time,hip_flexion,knee_flexion,event,condition,speed,cadence,leg_length\n"


def write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def long_csv(rows: list[str], header: str = HEADER) -> str:
    return header + "".join(r + "\n" for r in rows)


def test_long_csv_degrees_events_metadata(tmp_path):
    rows = [
        f"S1,t1,{0.01 * i:.2f},{10 * i},{-5 + i},{'HS' if i in (1, 4) else ''},normal,1.2,110,0.85" for i in range(6)
    ]
    rows += [f"S2,t1,{0.01 * i:.2f},{90},{45},,abnormal,,," for i in range(3)]
    trials = read_trials(write(tmp_path, "a.csv", long_csv(rows)))
    assert [(t.subject, t.trial, t.condition) for t in trials] == [("S1", "t1", "normal"), ("S2", "t1", "abnormal")]
    s1 = trials[0]
    np.testing.assert_allclose(s1.angles["hip_l"], np.deg2rad(10.0 * np.arange(6)))
    np.testing.assert_allclose(s1.angles["knee_l"], np.deg2rad(-5.0 + np.arange(6)))
    np.testing.assert_allclose(s1.heel_strikes["left"], [0.01, 0.04])
    assert (s1.speed, s1.cadence, s1.leg_length) == (1.2, 110.0, 0.85)
    assert s1.sides == ("left",)
    assert trials[1].speed is None and math.isclose(trials[1].angles["hip_l"][0], math.pi / 2)


def test_long_csv_radians(tmp_path):
    path = write(tmp_path, "r.csv", long_csv(["S1,1,0.0,0.5,1.0,,,,,", "S1,1,0.1,0.6,1.1,,,,,"]))
    trial = read_trials(path, ReadOptions(units="rad"))[0]
    np.testing.assert_allclose(trial.angles["knee_l"], [1.0, 1.1])
    assert trial.units == "rad"


GOOD = ["S1,1,0.00,1,2,,,,,", "S1,1,0.01,1,2,,,,,", "S1,1,0.02,1,2,,,,,"]


@pytest.mark.parametrize(
    "text, options, expected",
    [
        ("subject,trial,time,hip_flexion\nS1,1,0,1\n", {}, "missing column(s) 'knee_flexion'"),
        (long_csv(GOOD), {"units": "grad"}, "unknown units 'grad'"),
        (
            long_csv(GOOD[:1] + ["S1,1,0.01,abc,2,,,,,"] + GOOD[2:]),
            {},
            "row 3, column 'hip_flexion': non-numeric value 'abc'",
        ),
        (
            long_csv(GOOD[:1] + ["S1,1,0.01,,2,,,,,", "S1,1,0.02,nan,2,,,,,", "S1,1,0.03,1,2,,,,,"]),
            {},
            "rows 3-4, column 'hip_flexion': NaN gap",
        ),
        (
            long_csv(GOOD[:2] + ["S1,1,0.005,1,2,,,,,"]),
            {},
            "row 4, column 'time': subject 'S1' trial '1': time goes backwards",
        ),
        (long_csv(GOOD[:2] + ["S1,1,0.02,1,2,XX,,,,"]), {}, "row 4, column 'event': unknown event 'XX'"),
        (long_csv(GOOD[:2] + ["S1,1,0.02,1"]), {}, "row 4: 4 fields, the header has 10"),
        ("a,b\n1,2\n", {}, "unknown CSV layout"),
    ],
)
def test_long_csv_bad_input_names_row_and_column(tmp_path, text, options, expected):
    path = write(tmp_path, "bad.csv", text)
    with pytest.raises(InputError) as err:
        read_trials(path, ReadOptions(**options))
    assert expected in str(err.value) and str(path) in str(err.value)


def test_unknown_file_type(tmp_path):
    with pytest.raises(InputError, match=r"unknown file type '.xyz'"):
        read_trials(write(tmp_path, "a.xyz", "1"))


def mot_text(knee: list[float], in_degrees: str = "yes", right: bool = True) -> str:
    cols = ["time", "pelvis_tilt", "hip_flexion_l", "knee_angle_l"] + (
        ["hip_flexion_r", "knee_angle_r"] if right else []
    )
    lines = [
        "Coordinates",
        "version=1",
        f"nRows={len(knee)}",
        f"nColumns={len(cols)}",
        f"inDegrees={in_degrees}",
        "endheader",
        "\t".join(cols),
    ]
    for i, k in enumerate(knee):
        vals = [0.01 * i, 3.0, 20.0, k] + ([-10.0, 2 * k] if right else [])
        lines.append("\t".join(f"{v:.6f}" for v in vals))
    return "\n".join(lines) + "\n"


def test_mot_rajagopal_positive_knee_detected(tmp_path):
    trial = read_trials(write(tmp_path, "s1_C4_02_ik.mot", mot_text([10, 40, 60])))[0]
    np.testing.assert_allclose(np.rad2deg(trial.angles["knee_l"]), [10, 40, 60])
    np.testing.assert_allclose(np.rad2deg(trial.angles["knee_r"]), [20, 80, 120])
    assert (trial.subject, trial.condition, trial.trial) == ("s1", "C4", "02")
    assert "positive in source" in trial.knee_convention and "detected" in trial.knee_convention


def test_mot_gait23xx_negative_knee_detected_and_negated(tmp_path):
    trial = read_trials(write(tmp_path, "subject01_walk1_ik.mot", mot_text([-5, -40, 2])))[0]
    np.testing.assert_allclose(np.rad2deg(trial.angles["knee_l"]), [5, 40, -2])
    np.testing.assert_allclose(np.rad2deg(trial.angles["hip_l"]), [20, 20, 20])  # hips untouched
    assert "negative in source (Gait23xx), negated" in trial.knee_convention


def test_mot_knee_flag_overrides_detection(tmp_path):
    path = write(tmp_path, "x.mot", mot_text([-5, -40, 2]))
    trial = read_trials(path, ReadOptions(knee="positive"))[0]
    np.testing.assert_allclose(np.rad2deg(trial.angles["knee_l"]), [-5, -40, 2])
    assert "given" in trial.knee_convention


def test_mot_radians_and_bad_header(tmp_path):
    trial = read_trials(write(tmp_path, "r.sto", mot_text([0.2, 0.5, 1.0], in_degrees="no", right=False)))[0]
    np.testing.assert_allclose(trial.angles["knee_l"], [0.2, 0.5, 1.0])
    assert trial.sides == ("left",)
    with pytest.raises(InputError, match="unknown units inDegrees='maybe'"):
        read_trials(write(tmp_path, "u.mot", mot_text([1, 2, 3], in_degrees="maybe")))
    with pytest.raises(InputError, match="no 'endheader'"):
        read_trials(write(tmp_path, "n.mot", "time\thip_flexion_l\n0\t1\n"))


def test_nonan_contact_rising_edge_is_heel_strike(tmp_path):
    header = (
        "t,Contact LT,Contact RT,Hip Flexion LT (deg),Knee Flexion LT (deg),Hip Flexion RT (deg),"
        "Knee Flexion RT (deg)\n"
    )
    contact_l = [0, 0, 1000, 1000, 0, 0, 1000, 1000]
    contact_r = [1000, 0, 0, 0, 1000, 1000, 0, 0]
    rows = [
        f"{0.005 * i:.3f},{cl},{cr},{i},{2 * i},{-i},{30}\n" for i, (cl, cr) in enumerate(zip(contact_l, contact_r))
    ]
    trial = read_trials(write(tmp_path, "gaitprint_young_200Hz_with_pelvis.csv", header + "".join(rows)))[0]
    assert trial.subject == "young"
    np.testing.assert_allclose(trial.heel_strikes["left"], [0.010, 0.030])
    np.testing.assert_allclose(trial.foot_offs["left"], [0.020])
    np.testing.assert_allclose(trial.heel_strikes["right"], [0.020])
    np.testing.assert_allclose(trial.angles["knee_l"], np.deg2rad(2.0 * np.arange(8)))
    assert trial.sides == ("left", "right")


def test_gcd_curve_is_periodic_trial_with_stride_from_cadence(tmp_path):
    hip = "\n".join(f"{30 * math.cos(2 * math.pi * i / 50):.4f} 1.0" for i in range(51))
    knee = "\n".join(f"{i:.4f} 1.0" for i in range(51))
    text = f"#!DST-0.1 GCD\n!Cadence 3\n0.8 0.01\n!HipFlexExt 3\n{hip}\n!KneeFlexExt 3\n{knee}\n\x1a"
    trial = read_trials(write(tmp_path, "n.gcd", text))[0]
    assert trial.periodic and len(trial.time) == 50  # the 100% point is the next cycle's 0%
    np.testing.assert_allclose(trial.heel_strikes["left"], [0.0, 1.25])  # 0.8 strides/s
    np.testing.assert_allclose(trial.time[1], 1.25 / 50)
    np.testing.assert_allclose(np.rad2deg(trial.angles["knee_l"][:3]), [0, 1, 2])
    assert trial.cadence == pytest.approx(96.0)


def test_pycgm2_json_needs_stride_time(tmp_path):
    curve = lambda f: [[2 * i, f(i) - 1, f(i) + 1] for i in range(51)]  # noqa: E731 - [percent, mean-sd, mean+sd]
    import json

    data = {"Set": {"Free": {"HipAngles": {"X": curve(lambda i: 10.0)}, "KneeAngles": {"X": curve(lambda i: i)}}}}
    path = write(tmp_path, "n.json", json.dumps(data))
    with pytest.raises(InputError, match="no cadence or stride time"):
        read_trials(path)
    trial = read_trials(path, ReadOptions(stride_time=1.0))[0]
    assert (trial.subject, trial.condition) == ("Set", "Free")
    np.testing.assert_allclose(np.rad2deg(trial.angles["knee_l"][:3]), [0, 1, 2])
    np.testing.assert_allclose(np.rad2deg(trial.angles["hip_l"]), 10.0)


def test_c3d_events_match_the_published_table(shared_data):
    folder = shared_data / "schreiber2019"
    table = read_events_table(folder / "events_from_c3d.csv")
    files = sorted(folder.glob("*.c3d"))
    assert len(files) >= 3
    for path in files:
        events = read_c3d_events(path)
        heel, off = table[f"{path.stem.split('_')[0]}_{path.name}"]
        for side in ("left", "right"):
            np.testing.assert_allclose(events.heel_strikes[side], heel[side], atol=1e-4)
            np.testing.assert_allclose(events.foot_offs[side], off[side], atol=1e-4)
        assert 0.5 < events.leg_lengths["left"] < 1.2


def test_mot_takes_events_from_sibling_c3d(shared_data):
    trial = read_trials(shared_data / "schreiber2019" / "2014001_C4_05_ik.mot")[0]
    assert trial.event_source == "C3D 2014001_C4_05.c3d"
    np.testing.assert_allclose(trial.heel_strikes["left"], [0.53, 1.50], atol=1e-4)
    assert "positive in source" in trial.knee_convention


def test_gait2354_knee_is_detected_negative(shared_data):
    trial = read_trials(shared_data / "opensim-gait2354" / "subject01_walk1_ik.mot")[0]
    assert "Gait23xx" in trial.knee_convention
    assert np.median(trial.angles["knee_l"]) > 0 and trial.sample_rate == pytest.approx(60.0)


def test_every_shared_file_is_read_or_fails_with_a_reason(shared_data):
    from exoctrl.gait import READERS

    events = shared_data / "schreiber2019" / "events_from_c3d.csv"
    for path in sorted(p for p in shared_data.rglob("*") if p.suffix.lower() in READERS):
        try:
            trials = read_trials(path, ReadOptions(events=events))
        except InputError as exc:
            assert str(path) in str(exc)
            continue
        for t in trials:
            assert t.sides and np.all(np.diff(t.time) > 0)
            assert all(np.all(np.abs(v) < np.deg2rad(120)) for v in t.angles.values())  # radians, not degrees


def test_mot_takes_events_from_an_events_table(tmp_path):
    mot = write(tmp_path, "s7_C5_01_ik.mot", mot_text([10, 40, 60]))
    table = write(
        tmp_path,
        "events.csv",
        "file,side,event,time_s\ns7_s7_C5_01.c3d,Left,Foot Strike1,0.5\n"
        "s7_s7_C5_01.c3d,Left,Foot Strike2,1.5\ns7_s7_C5_01.c3d,Right,Foot Off,0.1\n"
        "other.c3d,Left,Foot Strike1,9\n",
    )
    trial = read_trials(mot, ReadOptions(events=table))[0]
    np.testing.assert_allclose(trial.heel_strikes["left"], [0.5, 1.5])
    np.testing.assert_allclose(trial.foot_offs["right"], [0.1])
    assert "events table" in trial.event_source
    assert read_trials(mot)[0].heel_strikes == {}  # no table, no sibling C3D: no events


def test_corrupt_c3d_and_c3d_without_mot(tmp_path):
    bad = write(tmp_path, "x.c3d", "not a c3d file at all")
    with pytest.raises(InputError, match="not a readable C3D file"):
        read_c3d_events(bad)
    with pytest.raises(InputError, match="holds markers and events, not joint angles"):
        read_trials(bad)
