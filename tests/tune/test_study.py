"""exoctrl tune as an Optuna study: [search] / [space] validation, the objective being the selection quantity,
resuming a finished tpe study, kill -9 in the middle, bad storage / backend input, and the same scores on
the local and Ray backends (tiny trials: one patient, 6 s walks)."""

from __future__ import annotations

import contextlib
import importlib.util
import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import optuna
import pytest
from exoctrl.sim import study as st
from exoctrl.sim.tune import jobs_for, load_tune_config, reference_digest, sweep, tune_config_from_dict

from exoctrl.cli import main
from exoctrl.errors import InputError

os.environ["RAY_USAGE_STATS_ENABLED"] = "0"
NO_RAY = pytest.mark.skipif(
    importlib.util.find_spec("ray") is None,
    reason="ray not installed: the Ray backend needs pip install 'exoctrl[cluster]'",
)
TPE_TOML = """duration = 6.0
[search]
method = "tpe"
trials = 3
seed = 1
startup_trials = 2
[space]
gain = {low = 0.5, high = 3.0, log = true}
deadband_scale = {low = 0.3, high = 1.5}
"""
TPE = tomllib.loads(TPE_TOML)
COMPLETE = (optuna.trial.TrialState.COMPLETE,)


def _study(out: Path) -> optuna.Study:
    storage = f"sqlite:///{out / 'study.db'}"
    (name,) = optuna.get_all_study_names(storage)
    return optuna.load_study(study_name=name, storage=storage)


@pytest.mark.parametrize(
    "table, part",
    [
        ({"search": {"method": "bayes"}, "space": {"gain": [1.0]}}, "search.method: 'bayes'"),
        ({"search": {"method": "tpe"}, "space": {"gain": {"low": 2.0, "high": 1.0}}}, "space.gain: low 2.0 >= high"),
        (
            {"search": {"method": "tpe"}, "space": {"gain": {"low": 0.0, "high": 1.0, "log": True}}},
            "space.gain: a log range must be > 0",
        ),
        ({"search": {"method": "tpe"}, "space": {"forgetting": {"low": 0, "high": 1}}}, "space.forgetting: forgetting"),
        (
            {"search": {"method": "tpe"}, "space": {"gain": {"low": 0.5, "high": 2.0, "spread": 1}}},
            "space.gain.spread: unknown",
        ),
        ({"search": {"method": "tpe"}, "space": {"gain": {"low": -1.0, "high": 2.0}}}, "tpe point {'gain': -1.0}"),
        ({"search": {"method": "tpe"}, "grid": {"gain": [1.0]}}, "space: method tpe needs"),
        (
            {
                "search": {"method": "cmaes", "objectives": ["gps_own_reduction", "torque_rms"]},
                "space": {"gain": [1.0]},
            },
            "cmaes is single-objective",
        ),
        (
            {"search": {"method": "tpe", "objectives": ["torque_rms"]}, "space": {"gain": [1.0]}},
            "must start with gps_own_reduction",
        ),
        ({"search": {"trials": 4}, "grid": {"gain": [1.0]}}, "search.trials: method grid runs every"),
    ],
)
def test_search_and_space_problems_are_named(table, part):
    with pytest.raises(InputError) as err:
        tune_config_from_dict(table, source="t.toml")
    assert part in str(err.value)


def test_space_becomes_optuna_distributions_and_list_values_round_trip():
    config = tune_config_from_dict(
        {
            "search": {"method": "random", "trials": 2},
            "space": {
                "gain": [[1.0, 2.0, 1.0, 1.0], 3.0],
                "deadband_scale": {"low": 0.1, "high": 2.0, "log": True},
                "damping": {"low": 5.0, "high": 15.0, "step": 5.0},
            },
        }
    )
    dists = st.distributions(config)
    assert dists["gain"].choices == ("[1.0, 2.0, 1.0, 1.0]", 3.0)
    assert dists["deadband_scale"].log and dists["damping"].step == 5.0
    study = optuna.create_study(sampler=st.make_sampler(config, 0))
    for _ in range(6):
        point = st.params_of(config, study.ask(dists))
        assert point["gain"] in ([1.0, 2.0, 1.0, 1.0], 3.0) and point["damping"] in (5.0, 10.0, 15.0)
    for method, kind in (("random", "RandomSampler"), ("tpe", "TPESampler"), ("cmaes", "CmaEsSampler")):
        cfg = tune_config_from_dict({"search": {"method": method}, "space": {"gain": {"low": 0.5, "high": 2.0}}})
        assert type(st.make_sampler(cfg, 0)).__name__ == kind


def test_cli_bad_input_one_line_exit_2_before_any_trial(tmp_path, capsys):
    cfg = tmp_path / "tune.toml"
    cfg.write_text('duration = 6.0\n[search]\nmethod = "tpe"\ntrials = 2\n[space]\ngain = {low = 0.5, high = 2.0}\n')
    cases = [
        (["--backend", "slurm"], "--backend 'slurm'"),
        (["--address", "127.0.0.1:1"], "--address 127.0.0.1:1: only with --backend ray"),
        (["--storage", f"sqlite:///{tmp_path}/no/such/dir/x.db"], "--storage sqlite:///"),
        (["--storage", "postgresql://me:secret@127.0.0.1:1/exo"], "--storage postgresql://me:***@127.0.0.1:1/exo"),
    ]
    for extra, part in cases:
        out = tmp_path / "out"
        assert main(["tune", "--config", str(cfg), "-o", str(out), *extra]) == 2, extra
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and part in err[0] and "secret" not in err[0], (extra, err)
        assert not (out / "tune.csv").exists()  # nothing ran
    cfg.write_text('[search]\nmethod = "tpe"\n[space]\ngain = {low = 0.0, high = 2.0, log = true}\n')
    assert main(["tune", "--config", str(cfg), "-o", str(tmp_path / "o2")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "space.gain: a log range must be > 0" in err[0]
    assert not (tmp_path / "o2").exists()


def test_study_of_older_code_is_not_reused(tmp_path):
    config = tune_config_from_dict(TPE)
    storage = st.open_storage(f"sqlite:///{tmp_path / 'study.db'}")
    digest = reference_digest(config)
    old = optuna.create_study(storage=storage, study_name=st.study_name(config, digest), direction="maximize")
    old.add_trial(
        optuna.create_trial(  # a trial whose runs were computed by other simulation code
            value=10.0,
            params={"gain": 1.0, "deadband_scale": 1.0},
            distributions=st.distributions(config),
            user_attrs={"runs": [{"code": {"files": ["sim/patient.py"], "digest": "0" * 64}}]},
        )
    )
    study, skipped = st.load_study(config, storage, digest)
    assert skipped == 1 and study.study_name == f"{old.study_name}.1" and not study.trials
    again, skipped = st.load_study(config, storage, digest)
    assert again.study_name == study.study_name and skipped == 1


@pytest.fixture(scope="module")
def tpe_study(tmp_path_factory):
    out = tmp_path_factory.mktemp("tpe")
    return out, sweep(tune_config_from_dict(TPE), out, workers=2)


def test_tpe_objective_is_the_selection_quantity_and_reports_are_held_out(tpe_study):
    out, result = tpe_study
    assert result["trials_run"] == 3 and result["trials_reused"] == 0 and len(result["trials"]) == 3
    for trial in _study(out).get_trials(states=COMPLETE):
        runs = trial.user_attrs["runs"]
        sel = [r["metrics"]["gps_own_reduction"] for r in runs if r["role"] == "selection"]
        held = [r["metrics"]["gps_own_reduction"] for r in runs if r["role"] == "report"]
        assert trial.values == [sum(sel) / len(sel)]  # the selection seeds' mean, nothing else
        assert held and held != sel
        # tpe's constraints are the selection rule's admissibility
        assert trial.constraints["limit_hits"] == trial.user_attrs["selection"]["limit_hits"]
    gains = [t["params"]["gain"] for t in result["trials"]]
    assert len(set(gains)) == 3 and all(0.5 <= g <= 3.0 for g in gains)
    for name in ("table", "runs", "pareto_plot", "importance_plot"):
        assert Path(result["outputs"][name]).stat().st_size > 0


def test_rerunning_a_finished_study_runs_nothing_and_prints_the_json_keys(tpe_study, tmp_path, capsys):
    out, first = tpe_study
    cfg = tmp_path / "tpe.toml"
    cfg.write_text(TPE_TOML)
    assert main(["tune", "--config", str(cfg), "-o", str(out), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert {"backend", "search", "trials", "best", "trials_run", "trials_reused", "storage"} <= set(result)
    assert result["trials_run"] == 0 and result["trials_reused"] == 3
    assert result["storage"].endswith("study.db") and result["search"]["method"] == "tpe"
    row = result["trials"][0]
    assert {
        "params",
        "patient",
        "apd_reduction",
        "gps_own_reduction",
        "interference",
        "torque_rms",
        "limit_hits",
        "qp_failures",
    } <= set(row)
    assert [t["gps_own_reduction"] for t in result["trials"]] == [t["gps_own_reduction"] for t in first["trials"]]
    assert len(_study(out).get_trials()) == 3


def test_multi_objective_study(tmp_path):
    table = {**TPE, "search": {**TPE["search"], "trials": 2, "objectives": ["gps_own_reduction", "torque_rms"]}}
    result = sweep(tune_config_from_dict(table), tmp_path, workers=2)
    study = _study(tmp_path)
    assert [d.name for d in study.directions] == ["MAXIMIZE", "MINIMIZE"]
    for trial in study.get_trials(states=COMPLETE):
        sel = trial.user_attrs["selection"]
        assert trial.values == [sel["gps_own_reduction"], sel["torque_rms"]]
    assert result["search"]["objectives"] == ["gps_own_reduction", "torque_rms"]


def _counts(out: Path) -> tuple[int, int]:
    """(complete, running) trials in ``out/study.db``, read-only: an Optuna reader here could race the
    driver creating the schema."""
    try:
        with contextlib.closing(sqlite3.connect(f"file:{out / 'study.db'}?mode=ro", uri=True)) as db:
            states = dict(db.execute("SELECT state, COUNT(*) FROM trials GROUP BY state").fetchall())
    except sqlite3.Error:  # not there yet
        return 0, 0
    return states.get("COMPLETE", 0), states.get("RUNNING", 0)


def test_kill_9_loses_only_the_trials_in_flight_and_duplicates_none(tmp_path):
    cfg = tmp_path / "random.toml"
    cfg.write_text(
        'duration = 6.0\n[search]\nmethod = "random"\ntrials = 3\nseed = 3\n[space]\ngain = {low = 0.5, high = 3.0}\n'
    )
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "exoctrl.cli", "tune", "--config", str(cfg), "-o", str(out), "--workers", "2"]
    log = open(tmp_path / "killed.log", "wb")
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=log, stderr=log)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            complete, running = _counts(out)
            if complete >= 1 and running >= 1:
                break
            time.sleep(0.2)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the driver and its worker processes, mid-study
        proc.wait()
        log.close()
    assert proc.returncode == -signal.SIGKILL, (tmp_path / "killed.log").read_text()[-3000:]
    before = {t.number: (t.params, t.values) for t in _study(out).get_trials(states=COMPLETE)}
    assert 1 <= len(before) < 3
    in_flight = [t for t in _study(out).get_trials() if t.state == optuna.trial.TrialState.RUNNING]
    assert in_flight  # killed with trials under way

    result = sweep(load_tune_config(cfg), out, workers=2)
    done = _study(out).get_trials(states=COMPLETE)
    assert len(done) == 3 and result["trials_reused"] == len(before)
    assert {t.number: (t.params, t.values) for t in done if t.number in before} == before
    params = [t.params["gain"] for t in done]
    assert len(set(params)) == 3  # no trial counted twice
    # every trial lost in flight was failed by its stale heartbeat and its point run again, once
    for lost in in_flight:
        assert [t.params for t in done].count(lost.params) == 1


@NO_RAY
def test_same_trial_same_seed_same_scores_on_local_and_ray(tpe_study):
    from exoctrl.sim.tune_backends import open_backend

    out, _ = tpe_study
    config = tune_config_from_dict(TPE)
    trial = _study(out).get_trials(states=COMPLETE)[0]
    local = {r["key"]: r["metrics"] for r in trial.user_attrs["runs"]}  # run by the local backend
    jobs = jobs_for(config, st.params_of(config, trial), reference_digest(config))
    with open_backend("ray", 2) as backend:
        on_ray = {r["key"]: r["metrics"] for r in [f.result() for f in [backend.submit(j) for j in jobs]]}
        import ray  # after the backend: it sets what ray reads on import

        # the cluster this code starts is on the loopback only
        assert {n["NodeManagerAddress"] for n in ray.nodes()} == {"127.0.0.1"}
    assert on_ray == local and len(local) == 2  # the selection and the held-out run, to the last bit


@NO_RAY
def test_unreachable_ray_address_one_line_exit_2(tmp_path, capsys):
    assert main(["tune", "-o", str(tmp_path / "o"), "--backend", "ray", "--address", "127.0.0.1:1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--address 127.0.0.1:1: no Ray cluster reachable" in err[0]


def test_benchmark_configs_are_valid():
    configs = Path(__file__).parent / "configs"
    budgets = {p.stem: (load_tune_config(p).method, load_tune_config(p).budget()) for p in configs.glob("*.toml")}
    assert budgets == {"grid25": ("grid", 25), "tpe8": ("tpe", 8), "random8": ("random", 8)}
