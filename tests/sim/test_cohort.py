"""Cohort files: exact CSV columns, HS events on left touch-downs, ground truth beside, reproducible."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from exoctrl.sim.cohort import COLUMNS, plan_cohort, run_cohort

from exoctrl.cli import main
from exoctrl.errors import InputError

EXPECTED_HEADER = (
    "subject,trial,time,hip_flexion,knee_flexion,event,condition,speed,cadence,leg_length,thigh_length,shank_length"
)


def test_columns_are_the_gait_data_format():
    assert ",".join(COLUMNS) == EXPECTED_HEADER


@pytest.fixture(scope="module")
def cohort(tmp_path_factory):
    out = tmp_path_factory.mktemp("cohort")
    specs = plan_cohort(["S1", "S6"], [119.0], 1, ["normal", "abnormal"], 4.0, seed=7)
    return out, specs, run_cohort(out, specs, processes=2, quiet=True)


def test_files_and_content(cohort):
    out, specs, results = cohort
    assert len(results) == 4
    for spec, res in zip(specs, results):
        with open(res["csv"]) as fh:
            rows = list(csv.DictReader(fh))
        assert list(rows[0]) == list(COLUMNS)
        assert len(rows) == 400
        assert {r["subject"] for r in rows} == {spec.subject}
        assert {r["condition"] for r in rows} == {spec.condition}
        assert {r["cadence"] for r in rows} == {"119"}
        assert float(rows[0]["thigh_length"]) == pytest.approx({"S1": 0.377, "S6": 0.425}[spec.subject])
        gt = np.load(res["ground_truth"])
        hip = np.array([float(r["hip_flexion"]) for r in rows])
        np.testing.assert_allclose(hip, np.rad2deg(gt["q"][:, 0]), atol=1e-3)
        assert gt["A"].shape == (400, 2, 2) and gt["b"].shape == (400, 2) and gt["phase"].shape == (400,)
        events = [i for i, r in enumerate(rows) if r["event"] == "HS"]
        assert {r["event"] for r in rows} <= {"", "HS"}
        assert len(events) == res["heel_strikes"] >= 3
        # each HS row: left foot on the belt there, off it 0.3 s before
        for i in events:
            assert gt["contact"][i, 0]
            if i >= 30:
                assert not gt["contact"][i - 30, 0]
        np.testing.assert_allclose(gt["phase_hs"][events[:-1]], 0.0)
        assert np.nanmax(gt["phase_hs"]) < 1.0
        period = np.median(np.diff(gt["time"][events]))
        assert 120.0 / period == pytest.approx(119.0, rel=0.03)
    # the abnormal trial is the ankle-mass patient
    assert str(np.load(results[1]["ground_truth"])["pathology"]) == "ankle-mass"


def test_reproducible_whatever_the_worker(cohort, tmp_path):
    out, specs, results = cohort
    again = run_cohort(tmp_path, specs[1:2], processes=1, quiet=True)
    assert open(again[0]["csv"]).read() == open(results[1]["csv"]).read()


@pytest.mark.parametrize(
    "args, word",
    [
        (["--subjects", "S1,S9"], "S9"),
        (["--cadences", "93,250"], "cadence"),
        (["--cadences", "fast"], "cadences"),
        (["--conditions", "sick"], "sick"),
        (["--trials", "0"], "trials"),
        (["--abnormal", "limp"], "limp"),
    ],
)
def test_cli_bad_input_exit_2(tmp_path, capsys, args, word):
    assert main(["cohort", "-o", str(tmp_path), *args]) == 2
    err = capsys.readouterr().err
    assert word in err and err.count("\n") == 1
    assert not any(tmp_path.iterdir())


def test_cli_json(tmp_path, capsys):
    assert (
        main(
            [
                "cohort",
                "-o",
                str(tmp_path),
                "--subjects",
                "S2",
                "--cadences",
                "106",
                "--trials",
                "1",
                "--conditions",
                "normal",
                "--duration",
                "2",
                "--json",
            ]
        )
        == 0
    )
    summary = json.loads(capsys.readouterr().out)
    assert summary["trials"] == 1 and summary["subjects"] == ["S2"] and summary["duration"] == 2.0
    assert (tmp_path / "S2_normal_106_01.csv").is_file() and (tmp_path / "S2_normal_106_01.npz").is_file()


def test_plan_checks_before_running():
    with pytest.raises(InputError, match="duration"):
        plan_cohort(["S1"], [100.0], 1, ["normal"], 0.0, 0)
