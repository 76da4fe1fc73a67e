"""exoctrl tune: validation before anything runs, Pareto / selection on hand-made points, the results file's
atomic appends, and a real resumed sweep (2 gain points, 6 s walks, closed loop through the virtual bus)."""

from __future__ import annotations

import math

import pytest

from exoctrl.cli import main
from exoctrl.errors import InputError
from sim.scenario import read_scenario_file, scenario_from_dict
from sim.tune import (
    append_result,
    load_tune_config,
    pareto,
    read_results,
    select,
    sweep,
    tune_config_from_dict,
    write_recommended,
)


def test_every_problem_named_in_one_error():
    bad = {"foo": 1, "duration": "long", "grid": {"gain": [1.0, "high"], "gian": [1.0], "forgetting": [1]},
           "cohort": {"subjects": ["S9"], "pathologies": ["ankle-mass", "limp"]},
           "controller": {"kind": "pid", "fixed": {"damping": "x"}}, "selection": {"tie": -1}}
    with pytest.raises(InputError) as err:
        tune_config_from_dict(bad, source="t.toml")
    msg = str(err.value)
    for part in ("t.toml", "foo: unknown key", "duration: expected a number", "grid.gain[1]", "grid.gian: unknown",
                 "grid.forgetting[0]: expected true or false", "S9", "limp", "controller.kind", "fixed.damping",
                 "selection.tie"):
        assert part in msg, part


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

    config = load_tune_config(Path(__file__).resolve().parents[2] / "examples" / "tune.toml")
    assert len(config.points()) == 9 and config.patients() == [("S6", "ankle-mass")]


def _point(red, interf, tau, hits=0, qpf=0, touch=0):
    sel = {"gps_own_reduction": red, "interference": interf, "torque_rms": tau, "limit_hits": hits,
           "qp_failures": qpf, "touchdown_increase": touch}
    # the held-out figures are what the table reports; they must not steer the selection
    return {"point": {}, "gps_own_reduction": -red, "interference": 0.0, "torque_rms": 0.0, "limit_hits": 0,
            "qp_failures": 0, "touchdown_increase": 0, "selection": sel}


def test_pareto_and_selection_rule():
    points = [_point(30, 1.0, 5.0),   # 0: front
              _point(20, 1.0, 6.0),   # 1: dominated by 0
              _point(40, 3.0, 9.0),   # 2: front (most reduction), too much interference
              _point(29.8, 0.5, 4.0),  # 3: front, within the 0.5 tie of 0 and cheaper
              _point(50, 0.1, 1.0, hits=2),  # 4: would dominate all, but unsafe
              _point(30, 1.0, 5.0),   # 5: equal to 0: neither dominates the other
              _point(60, 0.1, 1.0, touch=1)]  # 6: more swing touch-downs than unassisted: unsafe
    assert pareto(points) == [0, 2, 3, 5]
    assert select(points, max_interference=2.0, tie=0.5) == 3
    assert select(points, max_interference=2.0, tie=0.0) == 0
    assert select(points, max_interference=5.0, tie=0.5) == 2
    assert select(points, max_interference=0.01, tie=0.5) is None


def test_recommended_toml_is_a_scenario(tmp_path):
    config = tune_config_from_dict({"grid": {"gain": [2.0], "deadband_scale": [0.3], "forgetting": [True]},
                                    "cohort": {"subjects": ["S7"], "pathologies": ["ankle-mass:0.5"],
                                               "cadence": 119.0},
                                    "controller": {"fixed": {"damping": 12.0}}, "duration": 9.0})
    path = write_recommended(config, config.points()[0], tmp_path / "rec.toml")
    s = scenario_from_dict(read_scenario_file(path))
    assert (s.subject, s.pathology, s.severity, s.cadence, s.duration) == ("S7", "ankle-mass", 0.5, 119.0, 9.0)
    assert s.controller == "nullspace"
    assert s.gains == {"damping": 12.0, "gain": [2.0], "deadband_scale": 0.3, "forgetting": True}


def test_torn_last_line_is_dropped_and_appends_continue(tmp_path):
    path = tmp_path / "results.jsonl"
    append_result(path, {"key": "a", "v": 1})
    append_result(path, {"key": "b", "v": math.nan})
    with open(path, "ab") as fh:
        fh.write(b'{"key": "c", "v"')  # a write cut short
    assert set(read_results(path)) == {"a", "b"}
    assert path.read_bytes().endswith(b"\n")
    append_result(path, {"key": "c", "v": 3})
    assert read_results(path)["c"]["v"] == 3 and len(path.read_text().splitlines()) == 3


def test_interrupted_sweep_resumes_without_recomputing(tmp_path):
    config = tune_config_from_dict({"grid": {"gain": [0.5, 2.0], "deadband_scale": [0.3]}, "duration": 6.0,
                                    "cohort": {"subjects": ["S6"], "pathologies": ["ankle-mass"]}})
    out = tmp_path / "sweep"
    results = out / "results.jsonl"

    def stop(_record):
        raise KeyboardInterrupt  # Ctrl-C right after the first run is written

    with pytest.raises(KeyboardInterrupt):
        sweep(config, out, processes=2, on_result=stop)
    first = read_results(results)
    assert len(first) == 1

    resumed = sweep(config, out, processes=2)
    # 2 gain points x (selection seed 0 + held-out seed 1)
    assert resumed["runs"]["computed"] == 3 and resumed["runs"]["reused"] == 1
    assert set(resumed["runs"]["computed_keys"]).isdisjoint(first)
    both = read_results(results)
    assert both[next(iter(first))] == next(iter(first.values()))  # the finished run is kept as it was

    again = sweep(config, out, processes=2)
    assert again["runs"]["computed"] == 0 and again["runs"]["stale"] == 0
    assert read_results(results) == both and again["points"] == resumed["points"]

    points = again["points"]
    assert [p["point"]["gain"] for p in points] == [0.5, 2.0]
    for p in points:
        assert p["apd_unassisted"] > 0 and p["torque_rms"] > 0 and p["gps_own_unassisted"] > 0
        assert p["held_out"] and p["selection"]["runs"] == 1 and p["runs"] == 1
        # the held-out seed is another walk: its figures are not the selection's
        assert p["gps_own_unassisted"] != p["selection"]["gps_own_unassisted"]
    # Same seeded patient, run in two different worker processes and sweeps: the same unassisted walk.
    assert points[0]["apd_unassisted"] == points[1]["apd_unassisted"]
    seeds = {(r["seed"], r["role"]) for r in read_results(results).values()}
    assert seeds == {(0, "selection"), (1, "report")}
    for name in ("table", "runs", "pareto_plot"):
        assert (out / again["outputs"][name].split("/")[-1]).stat().st_size > 0
    assert again["recommended"] is not None  # 6 s walks change cadence and step length by well under 2 %
    s = scenario_from_dict(read_scenario_file(out / "recommended.toml"))
    assert s.gains["gain"] == [again["recommended"]["point"]["gain"]]


def test_runs_made_by_other_code_are_stale(tmp_path):
    from sim.tune import source_digest, stale

    (tmp_path / "sim").mkdir()
    model = tmp_path / "sim" / "patient.py"
    model.write_text("MASS = 3.5\n")
    files = ["sim/patient.py"]
    records = {"a": {"code": {"files": files, "digest": source_digest(files, tmp_path)}},
               "old": {"metrics": {}}}  # written before digests existed
    assert stale(records, tmp_path) == {"old"}
    model.write_text("MASS = 1.0\n")
    assert stale(records, tmp_path) == {"a", "old"}


def test_loaded_sources_cover_the_simulation_not_the_driver():
    import sim.rehab  # noqa: F401
    from sim.tune import loaded_sources

    files = loaded_sources()
    assert "sim/rehab.py" in files and "sim/closed_loop.py" in files and "exoctrl/control/config.py" in files
    assert "sim/tune.py" not in files
