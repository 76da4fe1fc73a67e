"""exoctrl tune: validation before anything runs, Pareto / selection on hand-made points, and a real resumed
grid study (2 gain points, 6 s walks, closed loop through the virtual bus). The search strategies, the study
database and the backends are in test_study.py."""

from __future__ import annotations

import pytest
from exoctrl.sim.scenario import read_scenario_file, scenario_from_dict
from exoctrl.sim.tune import (
    jobs_for,
    load_tune_config,
    pareto,
    select,
    sweep,
    tune_config_from_dict,
    write_recommended,
)

from exoctrl.cli import main
from exoctrl.errors import InputError


def test_every_problem_named_in_one_error():
    bad = {
        "foo": 1,
        "duration": "long",
        "grid": {"gain": [1.0, "high"], "gian": [1.0], "forgetting": [1]},
        "cohort": {"subjects": ["S9"], "pathologies": ["ankle-mass", "limp"]},
        "controller": {"kind": "pid", "fixed": {"damping": "x"}},
        "selection": {"tie": -1},
    }
    with pytest.raises(InputError) as err:
        tune_config_from_dict(bad, source="t.toml")
    msg = str(err.value)
    for part in (
        "t.toml",
        "foo: unknown key",
        "duration: expected a number",
        "grid.gain[1]",
        "grid.gian: unknown",
        "grid.forgetting[0]: expected true or false",
        "S9",
        "limp",
        "controller.kind",
        "fixed.damping",
        "selection.tie",
    ):
        assert part in msg, part


def test_cohort_style_reaches_every_run_and_only_when_set():
    with pytest.raises(InputError, match="cohort.style"):
        tune_config_from_dict({"grid": {"gain": [1.0]}, "cohort": {"style": 2.5}})
    styled = tune_config_from_dict({"grid": {"gain": [1.0]}, "cohort": {"style": 0.8}})
    plain = tune_config_from_dict({"grid": {"gain": [1.0]}})
    point = styled.points()[0]
    assert scenario_from_dict(styled.scenario_dict(point, "S6", "ankle-mass")).style == 0.8
    # a study written before styles existed keeps its run identities: style 0 leaves the table as it was
    assert "style" not in plain.scenario_dict(point, "S6", "ankle-mass")["patient"]


def test_cohort_styles_cross_the_cohort():
    config = tune_config_from_dict(
        {"grid": {"gain": [1.0]}, "cohort": {"subjects": ["S5", "S7"], "pathologies": ["none"], "style": [0.0, 0.8]}}
    )
    assert config.patients() == [("S5", "none", 0.0), ("S7", "none", 0.0), ("S5", "none", 0.8), ("S7", "none", 0.8)]
    jobs = jobs_for(config, config.points()[0], "digest")
    styles = sorted({(j.subject, j.scenario["patient"].get("style", 0.0)) for j in jobs})
    assert styles == [("S5", 0.0), ("S5", 0.8), ("S7", 0.0), ("S7", 0.8)]
    assert len({j.key for j in jobs}) == len(jobs) == 8  # 4 patients x (selection, report): each its own run
    for bad, why in (([0.8, 0.8], "repeats"), ([0.0, 3.0], "outside"), (["a"], "expected a number")):
        with pytest.raises(InputError, match=f"cohort.style: .*{why}"):
            tune_config_from_dict({"grid": {"gain": [1.0]}, "cohort": {"style": bad}})


def test_report_seeds_must_be_held_out():
    with pytest.raises(InputError, match="report_seeds: .*held out"):
        tune_config_from_dict({"grid": {"gain": [1.0]}, "seed": 3, "report_seeds": [3, 4]})
    with pytest.raises(InputError, match="selection.seeds: expected"):
        tune_config_from_dict({"grid": {"gain": [1.0]}, "selection": {"seeds": ["a"]}})
    config = tune_config_from_dict({"grid": {"gain": [1.0]}, "selection": {"seeds": [0, 1]}, "report_seeds": [7]})
    assert config.seeds("selection") == (0, 1) and config.seeds("report") == (7,)


def test_values_checked_by_the_controller_config():
    with pytest.raises(InputError, match=r"grid point .*gain"):
        tune_config_from_dict({"grid": {"gain": [1.0, -2.0]}})
    with pytest.raises(InputError, match="duration"):  # the calibration walk needs > 5 s
        tune_config_from_dict({"grid": {"gain": [1.0]}, "duration": 4.0})


def test_cli_bad_file_one_line_exit_2_nothing_written(tmp_path, capsys):
    cfg = tmp_path / "tune.toml"
    cfg.write_text('[grid]\ngain = [1.0]\ndeadband = "wide"\n[cohort]\ncadence = 500\n')
    out = tmp_path / "out"
    assert main(["tune", "--config", str(cfg), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "grid.deadband" in err[0] and "cohort.cadence" in err[0]
    assert not out.exists()


def test_example_file_is_valid():
    from pathlib import Path

    examples = Path(__file__).resolve().parents[2] / "examples"
    config = load_tune_config(examples / "tune.toml")
    assert len(config.points()) == 9 and config.patients() == [("S6", "ankle-mass", 0.0), ("S6", "none", 0.0)]
    defaults = load_tune_config(examples / "tune-defaults.toml")  # the run that chose the scenario defaults
    assert "S6" not in defaults.subjects and "none" in defaults.pathologies
    from exoctrl.control.config import AssistConfig

    assert AssistConfig().gain[0] in defaults.grid["gain"]  # the defaults are a point of its grid
    assert AssistConfig().deadband_scale in defaults.grid["deadband_scale"]
    from exoctrl.sim.scenario import Scenario

    assert defaults.band == Scenario().band == "calibration"  # chosen with the band the scenarios default to
    job = defaults.scenario_dict(defaults.points()[0], "S5", "none")
    assert job["reference"] == {"path": "default", "band": "calibration"}  # part of each run's identity


def test_bad_band_is_named(tmp_path):
    from exoctrl.errors import InputError

    config = tmp_path / "t.toml"
    config.write_text('[reference]\nband = "narrow"\n')
    with pytest.raises(InputError, match="reference.band: unknown value 'narrow'"):
        load_tune_config(config)


def _point(red, interf, tau, hits=0, qpf=0, touch=0, sat=0.0):
    sel = {
        "torque_saturation": sat,
        "gps_own_reduction": red,
        "interference": interf,
        "torque_rms": tau,
        "limit_hits": hits,
        "qp_failures": qpf,
        "touchdown_increase": touch,
    }
    # the held-out figures are what the table reports; they must not steer the selection
    return {
        "point": {},
        "gps_own_reduction": -red,
        "interference": 0.0,
        "torque_rms": 0.0,
        "limit_hits": 0,
        "qp_failures": 0,
        "touchdown_increase": 0,
        "torque_saturation": 1.0,
        "selection": sel,
    }


def test_pareto_and_selection_rule():
    points = [
        _point(30, 1.0, 5.0),  # 0: front
        _point(20, 1.0, 6.0),  # 1: dominated by 0
        _point(40, 3.0, 9.0),  # 2: front (most reduction), too much interference
        _point(29.8, 0.5, 4.0),  # 3: front, within the 0.5 tie of 0 and cheaper
        _point(50, 0.1, 1.0, hits=2),  # 4: would dominate all, but unsafe
        _point(30, 1.0, 5.0),  # 5: equal to 0: neither dominates the other
        _point(60, 0.1, 1.0, touch=1),
    ]  # 6: more swing touch-downs than unassisted: unsafe
    assert pareto(points) == [0, 2, 3, 5]
    assert select(points, max_interference=2.0, tie=0.5) == 3
    assert select(points, max_interference=2.0, tie=0.0) == 0
    assert select(points, max_interference=5.0, tie=0.5) == 2
    assert select(points, max_interference=0.01, tie=0.5) is None
    # the saturation rule (in %; a point carries the fraction): 3 at its torque limit 2 % of the time drops out
    points[3] = _point(29.8, 0.5, 4.0, sat=0.02)
    assert select(points, max_interference=2.0, tie=0.5, max_saturation=1.0) == 0
    assert select(points, max_interference=2.0, tie=0.5, max_saturation=2.0) == 3


def test_assist_as_needed_rule_and_cohort_split():
    import math

    from exoctrl.sim.tune import _cohort, role_metrics

    def run(pathology, reduction, tau, role="selection", hits=0):
        metrics = {
            "gps_own_unassisted": 3.0,
            "gps_own": 3.0 * (1 - reduction / 100),
            "gps_own_reduction": reduction,
            "touchdown_increase": 0,
            "swing_touchdowns": 0,
            "torque_saturation": 0.0,
            "torque_rms_by_joint": {"hip_l": tau, "knee_l": 2 * tau, "hip_r": tau, "knee_r": tau},
            "apd_unassisted": 1.0,
            "apd": 0.5,
            "apd_reduction": 50.0,
            "cadence_change": 0.1,
            "step_length_change": -0.2,
            "interference": 0.2,
            "torque_rms": 1.25 * tau,
            "torque_peak": 10.0,
            "limit_hits": hits,
            "qp_failures": 0,
        }
        return {"pathology": pathology, "role": role, "metrics": metrics}

    runs = [run("ankle-mass", 12.0, 2.0), run("stiff-knee:0.5", 8.0, 3.0), run("none", -7.0, 0.6, hits=1)]
    runs.append(run("none", 50.0, 9.0, role="report"))  # another role: not in the selection's summary
    c = _cohort(role_metrics(runs, "selection"))
    assert c["gps_own_reduction"] == pytest.approx(10.0)  # the impaired patients' mean, not the healthy walker's
    assert c["healthy_torque_rms"] == pytest.approx(1.2)  # its largest joint (knee_l = 2 x 0.6)
    assert c["healthy_gps_own_change"] == pytest.approx(7.0)
    assert c["torque_rms"] == pytest.approx(1.25 * 2.5) and c["limit_hits"] == 1  # safety counts every walker
    assert math.isnan(_cohort(role_metrics(runs[:2], "selection"))["healthy_torque_rms"])  # no healthy walker

    def point(red, healthy_tau):
        return {"selection": {**_point(red, 1.0, 1.0)["selection"], "healthy_torque_rms": healthy_tau}}

    points = [point(20.0, 2.8), point(10.0, 0.7), point(30.0, math.nan)]
    assert select(points[:2], 2.0, 0.5, max_healthy_torque=1.0) == 1  # the stronger point overdrives the healthy
    assert select(points[:2], 2.0, 0.5) == 0  # no bound given: as before
    assert select(points, 2.0, 0.5, max_healthy_torque=1.0) == 2  # NaN: a cohort without one is not held back
    # the Pareto front holds to the same rule: the point that overdrives the healthy walker is not on it
    assert pareto(points[:2]) == [0] and pareto(points[:2], max_healthy_torque=1.0) == [1]


def test_healthy_torque_bound_is_checked():
    with pytest.raises(InputError, match="selection.max_healthy_torque"):
        tune_config_from_dict({"grid": {"gain": [1.0]}, "selection": {"max_healthy_torque": -1.0}})
    with pytest.raises(InputError, match="selection.max_saturation"):
        tune_config_from_dict({"grid": {"gain": [1.0]}, "selection": {"max_saturation": 101}})
    config = tune_config_from_dict(
        {"grid": {"gain": [1.0]}, "cohort": {"pathologies": ["ankle-mass", "none"]}, "selection": {}}
    )
    assert config.max_healthy_torque == 1.0
    from exoctrl.sim.tune import selection_rule

    assert "healthy walker" in selection_rule(config)
    assert "healthy walker" not in selection_rule(tune_config_from_dict({"grid": {"gain": [1.0]}}))


def test_recommended_toml_is_a_scenario(tmp_path):
    config = tune_config_from_dict(
        {
            "grid": {"gain": [2.0], "deadband_scale": [0.3], "forgetting": [True]},
            "cohort": {"subjects": ["S7"], "pathologies": ["ankle-mass:0.5"], "cadence": 119.0},
            "controller": {"fixed": {"damping": 12.0}},
            "duration": 9.0,
        }
    )
    path = write_recommended(config, config.points()[0], tmp_path / "rec.toml")
    s = scenario_from_dict(read_scenario_file(path))
    assert (s.subject, s.pathology, s.severity, s.cadence, s.duration) == ("S7", "ankle-mass", 0.5, 119.0, 9.0)
    assert s.controller == "nullspace"
    assert s.gains == {"damping": 12.0, "gain": [2.0], "deadband_scale": 0.3, "forgetting": True}


def _complete(out):
    import optuna

    storage = f"sqlite:///{out / 'study.db'}"
    (name,) = optuna.get_all_study_names(storage)
    return optuna.load_study(study_name=name, storage=storage).get_trials(states=(optuna.trial.TrialState.COMPLETE,))


def test_interrupted_grid_resumes_without_recomputing(tmp_path):
    config = tune_config_from_dict(
        {
            "grid": {"gain": [0.5, 2.0], "deadband_scale": [0.3]},
            "duration": 6.0,
            "cohort": {"subjects": ["S6"], "pathologies": ["ankle-mass"]},
        }
    )
    out = tmp_path / "sweep"

    def stop(_number):
        raise KeyboardInterrupt  # Ctrl-C right after the first trial is told

    with pytest.raises(KeyboardInterrupt):
        sweep(config, out, workers=2, on_trial=stop)
    (first,) = _complete(out)

    resumed = sweep(config, out, workers=2)
    assert resumed["trials_run"] == 1 and resumed["trials_reused"] == 1
    kept = [t for t in _complete(out) if t.number == first.number]
    assert kept and kept[0].values == first.values and kept[0].user_attrs == first.user_attrs  # kept as it was

    again = sweep(config, out, workers=2)
    assert again["trials_run"] == 0 and again["trials_reused"] == 2 and again["trials_stale"] == 0
    unflagged = lambda rows: [{k: v for k, v in r.items() if k != "reused"} for r in rows]  # noqa: E731
    assert len(_complete(out)) == 2 and unflagged(again["trials"]) == unflagged(resumed["trials"])
    assert [r["reused"] for r in again["trials"]] == [True, True]

    points = again["trials"]
    assert [p["params"]["gain"] for p in points] == [0.5, 2.0]  # the grid's order
    for p in points:
        assert p["apd_unassisted"] > 0 and p["torque_rms"] > 0 and p["gps_own_unassisted"] > 0
        assert p["held_out"] and p["selection"]["runs"] == 1 and p["runs"] == 1
        # the held-out seed is another walk: its figures are not the selection's
        assert p["gps_own_unassisted"] != p["selection"]["gps_own_unassisted"]
    # Same seeded patient, run in two different worker processes and sweeps: the same unassisted walk.
    assert points[0]["apd_unassisted"] == points[1]["apd_unassisted"]
    seeds = {(r["seed"], r["role"]) for t in _complete(out) for r in t.user_attrs["runs"]}
    assert seeds == {(0, "selection"), (1, "report")}
    for name in ("table", "runs", "pareto_plot"):
        assert (out / again["outputs"][name].split("/")[-1]).stat().st_size > 0
    assert again["best"] is not None  # 6 s walks change cadence and step length by well under 2 %
    s = scenario_from_dict(read_scenario_file(out / "recommended.toml"))
    assert s.gains["gain"] == [again["best"]["params"]["gain"]]


def test_runs_made_by_other_code_are_stale(tmp_path):
    from exoctrl.sim.tune import source_digest, stale

    (tmp_path / "sim").mkdir()
    model = tmp_path / "sim" / "patient.py"
    model.write_text("MASS = 3.5\n")
    files = ["sim/patient.py"]
    records = {
        "a": {"code": {"files": files, "digest": source_digest(files, tmp_path)}},
        "old": {"metrics": {}},
    }  # written before digests existed
    assert stale(records, tmp_path) == {"old"}
    model.write_text("MASS = 1.0\n")
    assert stale(records, tmp_path) == {"a", "old"}


def test_docstrings_comments_and_layout_do_not_make_runs_stale(tmp_path):
    from exoctrl.sim.tune import source_digest, stale

    (tmp_path / "sim").mkdir()
    model = tmp_path / "sim" / "patient.py"
    model.write_text('"""Model."""\n\n\ndef mass():\n    """kg."""\n    return 3.5\n')
    files = ["sim/patient.py", "sim/notes.txt"]
    records = {"a": {"code": {"files": files, "digest": source_digest(files, tmp_path)}}}
    model.write_text('"""The model, documented anew."""\n\n\ndef mass():  # the ankle mass\n    return (3.5)\n')
    assert stale(records, tmp_path) == set()
    model.write_text('"""Model."""\n\n\ndef mass():\n    """kg."""\n    return 1.0\n')
    assert stale(records, tmp_path) == {"a"}
    model.write_text('"""Model."""\n\n\ndef mass():\n    """kg."""\n    "kg."\n    return 3.5\n')
    assert stale(records, tmp_path) == {"a"}  # only the first string of a body is its docstring
    model.write_text("def mass(:\n")  # not Python: by its bytes, so any edit counts
    records = {"a": {"code": {"files": files, "digest": source_digest(files, tmp_path)}}}
    model.write_text("def mass( :\n")
    assert stale(records, tmp_path) == {"a"}
    (tmp_path / "sim" / "notes.txt").write_text("new")  # a file that is not Python counts by its bytes too
    assert stale(records, tmp_path) == {"a"}


def test_loaded_sources_cover_the_simulation_not_the_driver():
    import exoctrl.sim.rehab  # noqa: F401
    from exoctrl.sim.tune import loaded_sources

    files = loaded_sources()
    assert "sim/rehab.py" in files and "sim/closed_loop.py" in files and "exoctrl/control/config.py" in files
    assert "sim/tune.py" not in files
