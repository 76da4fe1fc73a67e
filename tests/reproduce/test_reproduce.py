"""exoctrl reproduce: the AUC and the per-class Eq. 9 against hand-computed values, the group summaries, bad
input before anything runs; the whole quick experiment behind ``-m slow``."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from exoctrl.sim.reproduce import group_summary, paired_fraction, projected_apd, roc_auc

from exoctrl.cli import main


def test_auc_hand_computed():
    assert roc_auc([1, 2, 3], [2.5, 4]) == pytest.approx(5 / 6)  # 2.5 beats 1 and 2, 4 beats all
    assert roc_auc([1, 2], [2, 3]) == pytest.approx(3.5 / 4)  # the tie 2 = 2 counts one half
    assert roc_auc([5, 6], [1, 2]) == 0.0
    assert math.isnan(roc_auc([], [1.0]))


class _Policy:
    """pi(x) = M x + offset, with a given variance: a stand-in for a reference with a known answer."""

    def __init__(self, offset, variance):
        self.M = np.array([[0.5, -1.0], [2.0, 0.3]])
        self.offset = np.asarray(offset, dtype=float)
        self.variance = variance

    def predict(self, X, phases=None):
        return X @ self.M.T + self.offset


def test_projected_apd_known_answer():
    rng = np.random.default_rng(3)
    n = 300
    X = rng.normal(size=(n, 2))
    phase = rng.integers(0, 2, n)
    rows = np.array([[np.cos(0.4), np.sin(0.4)], [np.cos(2.0), np.sin(2.0)]])  # a_k, unit
    N = np.eye(2)[None] - rows[:, :, None] * rows[:, None, :]
    true = _Policy([0.0, 0.0], 1.0)
    b = rng.normal(size=n)  # the task part varies freely: it is projected out
    U = rows[phase] * b[:, None] + np.einsum("nij,nj->ni", N[phase], true.predict(X))
    assert projected_apd(X, U, phase, N, true) == pytest.approx(0.0, abs=1e-24)
    d = np.array([0.3, -0.2])
    shifted = _Policy(d, 2.5)  # pi_ref = pi + d: APD = mean_i |N_k d|^2 / sigma^2
    expected = np.mean([np.sum((N[k] @ d) ** 2) for k in phase]) / 2.5
    assert projected_apd(X, U, phase, N, shifted) == pytest.approx(expected, rel=1e-12)


def test_group_summary_geometric_means_and_aucs():
    rows = [
        {"subject": "S1", "state": "normal", "apd": 0.01, "linear": 1.0, "rbf": 2.0},
        {"subject": "S2", "state": "normal", "apd": 0.04, "linear": 3.0, "rbf": 1.0},
        {"subject": "S1", "state": "abnormal", "apd": 0.2, "linear": 2.0, "rbf": 1.5},
        {"subject": "S2", "state": "abnormal", "apd": 0.05, "linear": 2.0, "rbf": 0.5},
    ]
    g = group_summary(rows)
    assert g["subjects"] == ["S1", "S2"]
    assert g["normal"]["apd"] == pytest.approx(0.02) and g["abnormal"]["apd"] == pytest.approx(0.1)
    assert g["apd_auc"] == 1.0 and g["linear_auc"] == 0.5 and g["rbf_auc"] == pytest.approx(0.25)
    assert g["normal"]["n"] == 2 and g["abnormal"]["apd_values"] == [0.2, 0.05]
    # within each person: S1 0.2 > 0.01 and S2 0.05 > 0.04 (apd); linear S1 up, S2 down; rbf both down
    assert g["apd_paired"] == 1.0 and g["linear_paired"] == 0.5 and g["rbf_paired"] == 0.0


def test_phase_aucs_hand_computed():
    rows = [
        {"subject": "S1", "state": "normal", "apd": 0.1, "linear": 1.0, "rbf": 1.0, "apd_per_phase": [0.3, 0.1, None]},
        {"subject": "S2", "state": "normal", "apd": 0.1, "linear": 1.0, "rbf": 1.0, "apd_per_phase": [0.1, 0.2, 0.1]},
        {"subject": "S1", "state": "abnormal", "apd": 0.2, "linear": 1.0, "rbf": 1.0, "apd_per_phase": [0.2, 0.3, 0.5]},
        {"subject": "S2", "state": "abnormal", "apd": 0.2, "linear": 1.0, "rbf": 1.0, "apd_per_phase": [0.1, 0.4, 0.2]},
    ]
    # phase 0: abnormal 0.2 beats 0.1, loses to 0.3; 0.1 ties 0.1, loses to 0.3 -> (1 + 0.5) / 4; phase 1: all 4
    # pairs won; phase 2: the missing value is left out, 0.5 and 0.2 both beat 0.1
    assert group_summary(rows)["apd_phase_auc"] == [pytest.approx(0.375), 1.0, 1.0]
    assert group_summary([{**r, "apd_per_phase": []} for r in rows])["apd_phase_auc"] == []


def test_paired_fraction_hand_computed():
    rows = [
        {"subject": "S1", "cadence": 93.0, "state": "normal", "apd": 0.3},
        {"subject": "S1", "cadence": 93.0, "state": "abnormal", "apd": 0.2},  # the mass lowers it: 0
        {"subject": "S1", "cadence": 140.0, "state": "normal", "apd": 0.1},
        {"subject": "S1", "cadence": 140.0, "state": "abnormal", "apd": 0.1},  # tie: 1/2
        {"subject": "S2", "cadence": 93.0, "state": "normal", "apd": 0.5},
        {"subject": "S2", "cadence": 93.0, "state": "abnormal", "apd": 0.6},
        {"subject": "S2", "cadence": 93.0, "state": "abnormal", "apd": 0.2},  # mean of the unit's two: 0.4 < 0.5: 0
        {"subject": "S3", "cadence": 93.0, "state": "normal", "apd": 0.9},  # no pair: not counted
        {"subject": "S4", "cadence": 93.0, "state": "normal", "apd": 0.05},
        {"subject": "S4", "cadence": 93.0, "state": "abnormal", "apd": 0.06},  # 1
    ]
    assert paired_fraction(rows, "apd") == pytest.approx((0 + 0.5 + 0 + 1) / 4)
    assert math.isnan(paired_fraction(rows[:1] + rows[7:8], "apd"))


def test_bad_input_one_line_before_anything_runs(tmp_path, capsys):
    bad = tmp_path / "cl.toml"
    bad.write_text('duration = "long"\n[patient]\nsubject = "S9"\n')
    out = tmp_path / "out"
    assert main(["reproduce", "--quick", "--closed-loop", str(bad), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "duration" in err[0] and "patient.subject" in err[0]
    assert main(["reproduce", "--quick", "--processes", "0", "-o", str(out)]) == 2
    assert not out.exists()


@pytest.mark.slow
def test_quick_experiment_end_to_end(tmp_path, capsys):
    assert main(["reproduce", "--quick", "--json", "-o", str(tmp_path)]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["reference"]["route"] == "defaults" and report["reference"]["constraints"] == "kinematic"
    every = report["fig9"]["all_cadences"]  # one unit per held-out subject x condition x cadence
    assert every["normal"]["n"] == every["abnormal"]["n"] == 5
    for group in (report["fig8"]["train"], report["fig8"]["heldout"], report["fig9"]["slow"], every):
        for key in ("apd_auc", "linear_auc", "rbf_auc"):
            assert 0.0 <= group[key] <= 1.0
        for state in ("normal", "abnormal"):
            assert group[state]["n"] >= 1 and group[state]["apd"] > 0
    held = report["fig8"]["heldout"]  # the paper's claim, on the held-out subject
    assert held["abnormal"]["apd"] > held["normal"]["apd"]
    rows = {r["controller"]: r for r in report["closed_loop"]}
    assert set(rows) == {"none", "template", "path", "nullspace", "nullspace (sound-side)"}
    learnt = [r for key, r in rows.items() if key != "nullspace (sound-side)"]
    assert len({r["apd_unassisted"] for r in learnt}) == 1  # one seeded patient, one unassisted walk, one reference
    assert rows["nullspace"]["apd"] < rows["nullspace"]["apd_unassisted"]
    assert rows["none"]["limit_hits"] == 0 and rows["none"]["torque_rms"] < 0.5  # transparent drives
    assert len({r["gps_own_unassisted"] for r in rows.values()}) == 1
    assert all(r["gps_own_unassisted"] > 0 and math.isfinite(r["gps_own_change"]) for r in rows.values())
    side = report["sound_side"]  # the held-out subject's left leg against its own right leg
    for name in ("same_cadence", "one_calibration"):
        assert side[name]["normal"]["n"] == side[name]["abnormal"]["n"] == 5 and 0.0 <= side[name]["apd_auc"] <= 1.0
    for name in ("fig8_train", "fig8_heldout", "fig9", "reference", "json"):
        assert report["outputs"][name]


def _two_legged_walk(path, left_curves, right_curves, cadence=106.0, seconds=20.0):
    """Write a cohort-like ``.npz``: each leg exactly on its curves x*(phi) (right half a cycle later), 100 Hz, each
    foot on the ground for the first 60 % of its own cycle."""
    t = np.arange(0.0, seconds, 0.01)
    phi = (t * cadence / 120.0) % 1.0
    q, contact = np.zeros((t.size, 4)), np.zeros((t.size, 2), bool)
    for leg, curves in enumerate((left_curves, right_curves)):
        f = (phi + 0.5 * leg) % 1.0
        q[:, 2 * leg], q[:, 2 * leg + 1] = curves["hip"](f), curves["knee"](f)
        contact[:, leg] = f < 0.6
    np.savez(path.with_suffix(".npz"), time=t, q=q, contact=contact)
    return str(path)


def test_sound_side_scores_the_left_leg_against_the_same_person_right_leg(tmp_path):
    """Known answer: a left leg on the right leg's own curve scores near zero; a left leg on another person's curve
    (another style) scores far above it, whichever reference (same walk, one calibration walk) it is scored against."""
    from types import SimpleNamespace

    from exoctrl.sim.reproduce import ReproduceConfig, _sound_side
    from exoctrl.sim.style import personal_curves

    own, other = personal_curves("S6", 1.0), personal_curves("S2", 2.0)
    chain = {"thigh": 0.42, "shank": 0.41, "pelvic_tilt": 0.0}
    trials = [
        {
            "subject": "S6",
            "trial": "2",
            "condition": condition,
            "cadence": 106.0,
            "leg_chain": chain,
            "source": _two_legged_walk(tmp_path / f"{condition}.csv", left, own),
        }
        for condition, left in (("normal", own), ("abnormal", other))
    ]
    found = _sound_side(SimpleNamespace(trials=trials), ReproduceConfig(heldout=("S6",), cadences=(106.0,)))
    for name in ("same_cadence", "one_calibration"):
        apd = {r.state: r.apd for r in found[name]}
        assert set(apd) == {"normal", "abnormal"} and all(r.cadence == 106.0 for r in found[name])
        assert apd["abnormal"] > 10.0 * apd["normal"], (name, apd)


def test_patient_policy_reaches_the_cohort_and_the_closed_loop_table(tmp_path, monkeypatch):
    from dataclasses import replace

    import exoctrl.sim.cohort as cohort
    from exoctrl.sim.reproduce import QUICK, _styled, make_cohort

    planned = []
    monkeypatch.setattr(cohort, "run_cohort", lambda out_dir, specs, **kw: planned.extend(specs))
    config = replace(QUICK, patient_policy="limit-cycle")
    make_cohort(config, tmp_path, quiet=True)
    assert planned and {s.policy for s in planned} == {"limit-cycle"}
    assert _styled(config)["patient"]["policy"] == "limit-cycle"
    # a closed-loop scenario that names the patient's policy keeps it
    named = replace(config, closed_loop={"patient": {"subject": "S6", "policy": "template"}})
    assert _styled(named)["patient"]["policy"] == "template"
    assert _styled(QUICK)["patient"]["policy"] == "template"


def test_bad_patient_policy_exits_2(tmp_path, capsys):
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exc:
        main(["reproduce", "--quick", "--patient-policy", "metronome", "-o", str(out)])
    assert exc.value.code == 2 and "patient-policy" in capsys.readouterr().err
    assert not out.exists()
