"""The Optuna study behind ``exoctrl tune``: storage, samplers, the ask/tell loop and the importance figure.

One trial = one gain point (``AssistConfig`` values) scored over the cohort. Its runs (``sim.tune.jobs_for``)
go to the backend one by one; when all are back the trial is told its objective values, computed exactly as
the selection rule computes them: the cohort summary (``sim.tune._cohort``) on the selection seeds only --
``gps_own_reduction`` (maximised) first, then ``interference`` / ``torque_rms`` (minimised) when the search
is multi-objective. The held-out runs are stored with the trial but never reach the sampler. The safety and
interference rules are the trial's constraints (``Trial.set_constraint``; tpe steers by them, the other
samplers do not take constraints, and the selection applies the rules to every trial in any case).

Resuming and crashes: the study lives in an RDB (``--storage``; SQLite in the output folder by default) and
only this loop writes to it. Its name is a hash of everything that determines the trials (method, sampler
seed, space, cohort, seeds, walk, reference file), so rerunning the same command continues the same study:
finished trials are read back, not rerun. Trials whose runs were computed by other simulation code (the
run records' source digests, ``sim.tune.stale``) make that study stale and a new one (``name.1``, ...) is
started. Each trial in flight has a heartbeat; one whose driver died (kill -9) goes stale after
``GRACE`` s, Optuna fails it and ``RetryHeartbeatStaleTrialCallback`` enqueues the same parameters again,
so the rerun completes the study with nothing lost or counted twice.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import hashlib
import json
import math
import warnings
from collections.abc import Callable, Iterator
from dataclasses import asdict
from pathlib import Path
from typing import Any

import optuna
from optuna.distributions import BaseDistribution, CategoricalDistribution, FloatDistribution
from optuna.storages import RDBStorage, RetryHeartbeatStaleTrialCallback, fail_stale_trials
from optuna.trial import FrozenTrial, TrialState

from exoctrl.errors import InputError
from exoctrl.fileio import atomic_path

HEARTBEAT = 2  # s between heartbeats of a trial in flight
GRACE = 10  # s without a heartbeat before a trial counts as lost

optuna.logging.set_verbosity(optuna.logging.WARNING)


@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    """Silence Optuna's warnings about heartbeats within the block.

    Heartbeats, their retry callback and fail_stale_trials are marked experimental, and Optuna warns that
    heartbeats are meant for optimize(); the ask/tell loop here is optimize's own use of them.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        warnings.filterwarnings("ignore", message="Heartbeat of storage is supposed to be used with Study.optimize")
        yield


def display_url(url: str) -> str:
    """Return the storage URL with any password masked."""
    from sqlalchemy.engine import make_url

    try:
        return make_url(url).render_as_string(hide_password=True)
    except Exception:  # noqa: BLE001 - an unparsable URL is shown as given; open_storage reports it
        return url


def open_storage(url: str) -> RDBStorage:
    """Open the study database at ``url`` (created when new), with heartbeats and retry of lost trials.

    Raises
    ------
    InputError
        The URL cannot be opened (bad URL, missing driver, unreachable server, unwritable path), named with
        its password masked.
    """
    try:
        with _quiet():
            return RDBStorage(
                url,
                heartbeat_interval=HEARTBEAT,
                grace_period=GRACE,
                heartbeat_stale_trial_callback=RetryHeartbeatStaleTrialCallback(),
            )
    except ImportError as exc:
        raise InputError(f"--storage {display_url(url)}: needs a database driver: {exc}") from None
    except Exception as exc:  # noqa: BLE001 - SQLAlchemy's errors for a bad URL, path, host or login
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise InputError(f"--storage {display_url(url)}: cannot open: {first}") from None


def _choice(value: Any) -> Any:
    """Optuna's categorical choices are scalars: a per-phase list is stored as its JSON text."""
    return value if value is None or isinstance(value, (bool, int, float, str)) else json.dumps(value)


def distributions(config: Any) -> dict[str, BaseDistribution]:
    """One distribution per searched ``AssistConfig`` field: ranges float, value lists categorical."""
    table = config.grid if config.method == "grid" else config.space
    out: dict[str, BaseDistribution] = {}
    for key, spec in table.items():
        if isinstance(spec, dict):
            out[key] = FloatDistribution(
                float(spec["low"]), float(spec["high"]), log=spec.get("log", False), step=spec.get("step")
            )
        else:
            out[key] = CategoricalDistribution([_choice(v) for v in spec])
    return out


def params_of(config: Any, trial: FrozenTrial | optuna.Trial) -> dict[str, Any]:
    """Return the trial's gain point, keys in the config's order.

    Returns
    -------
    dict
        ``AssistConfig`` field -> value, per-phase lists decoded from their categorical JSON text.
    """
    table = config.grid if config.method == "grid" else config.space
    point = {}
    for key, spec in table.items():
        value = trial.params[key]
        point[key] = {_choice(v): v for v in spec}[value] if isinstance(spec, list) else value
    return point


def set_constraints(
    trial: optuna.Trial, selection: dict[str, Any], max_interference: float, max_healthy_torque: float = math.inf
) -> None:
    """Express the selection rule's admissibility as Optuna constraints.

    Feasible when every value is <= 0 (tpe steers by them). An unknown value (NaN) counts as infeasible, except
    the healthy walkers' torque of a cohort without one.
    """
    healthy = selection.get("healthy_torque_rms", math.nan)
    values = {
        "limit_hits": selection["limit_hits"],
        "qp_failures": selection["qp_failures"],
        "touchdown_increase": selection["touchdown_increase"],
        "interference": selection["interference"] - max_interference,
        "healthy_torque": healthy - max_healthy_torque if healthy == healthy else 0.0,
    }
    for key, value in values.items():
        trial.set_constraint(key, value if math.isfinite(value) else math.inf)


def make_sampler(config: Any, seed: int) -> optuna.samplers.BaseSampler:
    """Optuna's sampler for ``config.method``, seeded with ``seed``."""
    if config.method in ("grid", "random"):  # grid: every trial is enqueued, the sampler never asked
        return optuna.samplers.RandomSampler(seed=seed)
    if config.method == "cmaes":
        return optuna.samplers.CmaEsSampler(seed=seed, warn_independent_sampling=False)
    extra = {} if config.startup_trials is None else {"n_startup_trials": config.startup_trials}
    return optuna.samplers.TPESampler(seed=seed, **extra)


def study_name(config: Any, reference_digest: str) -> str:
    """Name the study by what determines the trials; not by the budget, backend or tie rule."""
    identity = {k: v for k, v in asdict(config).items() if k not in ("trials", "processes", "tie")}
    blob = json.dumps({**identity, "reference_digest": reference_digest}, sort_keys=True, default=str)
    return f"tune-{config.method}-{hashlib.sha256(blob.encode()).hexdigest()[:12]}"


def load_study(config: Any, storage: RDBStorage, reference_digest: str) -> tuple[optuna.Study, int]:
    """Load the study to continue, or create a new one.

    Parameters
    ----------
    config : sim.tune.TuneConfig
    storage : optuna.storages.RDBStorage
    reference_digest : str
        Part of the study's name (``study_name``).

    Returns
    -------
    study : optuna.Study
        With the method's sampler; for a grid, every point enqueued once.
    skipped : int
        Finished trials of older simulation code, in studies of the same name not reused.
    """
    from exoctrl.sim.tune import stale

    base = study_name(config, reference_digest)
    existing = set(optuna.get_all_study_names(storage))
    directions = [
        optuna.study.StudyDirection.MAXIMIZE if o == "gps_own_reduction" else optuna.study.StudyDirection.MINIMIZE
        for o in config.objectives
    ]
    skipped = 0
    for version in range(10**6):
        name = base if version == 0 else f"{base}.{version}"
        study = optuna.create_study(
            storage=storage,
            study_name=name,
            directions=directions,
            load_if_exists=True,
            sampler=optuna.samplers.RandomSampler(),
        )
        done = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
        runs = {f"{t.number}/{i}": r for t in done for i, r in enumerate(t.user_attrs["runs"])}
        if name not in existing or not stale(runs):
            break
        skipped += len(done)
    # the sampler's stream restarts on every invocation: seeding it by the trials so far keeps a resumed
    # random search from drawing the first run's points again
    study.sampler = make_sampler(config, config.search_seed + len(study.get_trials(deepcopy=False)))
    if config.method == "grid":
        # Optuna's GridSampler stops the study from inside tell(), which only works under optimize(); the
        # grid's points are enqueued instead (once: a rerun finds them there), in the file's order
        for point in config.points():
            study.enqueue_trial({k: _choice(v) for k, v in point.items()}, skip_if_exists=True)
    return study, skipped


def _finished(trial: FrozenTrial) -> bool:
    """Tell whether a trial counts against the budget: complete, or failed by a run's own error (not a lost driver)."""
    return trial.state == TrialState.COMPLETE or (trial.state == TrialState.FAIL and "error" in trial.user_attrs)


def run_study(
    study: optuna.Study,
    config: Any,
    backend: Any,
    jobs_for: Callable[[dict[str, Any]], list[Any]],
    *,
    quiet: bool = True,
    on_trial: Callable[[int], None] | None = None,
) -> tuple[set[int], int]:
    """Ask, run and tell trials until ``config.budget()`` of them are finished (with any other driver).

    Other drivers of the same study count too.

    New trials are asked while fewer runs than ``backend.workers`` are in flight, so a trial's runs spread
    over the workers.

    Parameters
    ----------
    study : optuna.Study
    config : sim.tune.TuneConfig
    backend : sim.tune_backends.Backend
    jobs_for : callable
        Gain point -> its runs (``sim.tune.Job``).
    quiet : bool
        No progress bar.
    on_trial : callable or None
        Called with each trial's number after it is told (tests interrupt there).

    Returns
    -------
    ran : set of int
        Numbers of the trials finished here.
    reused : int
        Finished trials found in the study at the start.
    """
    with _quiet():
        return _run_study(study, config, backend, jobs_for, quiet=quiet, on_trial=on_trial)


def _run_study(
    study: optuna.Study,
    config: Any,
    backend: Any,
    jobs_for: Callable[[dict[str, Any]], list[Any]],
    *,
    quiet: bool,
    on_trial: Callable[[int], None] | None,
) -> tuple[set[int], int]:
    from exoctrl.sim.tune import _cohort, role_metrics

    from exoctrl.progress import progress_reporter

    storage = study._storage
    space = distributions(config)
    budget = config.budget()
    reused = sum(_finished(t) for t in study.get_trials(deepcopy=False))
    report = progress_reporter(quiet=quiet)
    inflight: dict[concurrent.futures.Future, tuple[optuna.Trial, Any]] = {}
    records: dict[int, list[dict[str, Any]]] = {}
    trials: dict[int, tuple[optuna.Trial, int]] = {}  # number -> (trial, runs expected)
    ran: set[int] = set()
    try:
        while True:
            fail_stale_trials(study)  # a dead driver's trials: failed and enqueued again (the callback)
            everything = study.get_trials(deepcopy=False)
            finished = sum(_finished(t) for t in everything)
            if report is not None:
                report("tune", min(finished, budget), budget)
            waiting = sum(t.state == TrialState.WAITING for t in everything)
            running = sum(t.state == TrialState.RUNNING for t in everything)
            if not inflight and finished >= budget:
                return ran, reused
            if len(inflight) < backend.workers and (waiting or finished + running < budget):
                trial = study.ask(space)
                jobs = jobs_for(params_of(config, trial))
                trials[trial.number] = (trial, len(jobs))
                records[trial.number] = []
                for job in jobs:
                    inflight[backend.submit(job)] = (trial, job)
                continue
            for trial, _ in trials.values():
                storage.record_heartbeat(trial._trial_id)
            done, _ = concurrent.futures.wait(
                inflight, timeout=HEARTBEAT, return_when=concurrent.futures.FIRST_COMPLETED
            )
            for future in done:
                trial, job = inflight.pop(future)
                if trial.number not in trials:
                    continue  # its trial already failed on another run
                try:
                    record = future.result()
                except Exception as exc:  # noqa: BLE001 - a run's own failure fails its trial, not the study
                    trial.set_user_attr("error", f"{type(exc).__name__}: {exc}")
                    study.tell(trial, state=TrialState.FAIL)
                    del trials[trial.number]
                    ran.add(trial.number)
                    continue
                records[trial.number].append({**record, "trial": trial.number})
                if len(records[trial.number]) == trials[trial.number][1]:
                    runs = records.pop(trial.number)
                    del trials[trial.number]
                    selection = _cohort(role_metrics(runs, "selection"))
                    values = [selection[o] for o in config.objectives]
                    trial.set_user_attr("runs", runs)
                    trial.set_user_attr("selection", selection)
                    set_constraints(trial, selection, config.max_interference, config.max_healthy_torque)
                    if all(math.isfinite(v) for v in values):
                        study.tell(trial, values)
                    else:  # e.g. no stride found: Optuna takes no NaN, and this point is no candidate
                        trial.set_user_attr("error", f"objective values {values}")
                        study.tell(trial, state=TrialState.FAIL)
                    ran.add(trial.number)
                    if on_trial is not None:
                        on_trial(trial.number)
    except BaseException:
        # Ctrl-C (or a storage error): the trials in flight are given back at once -- failed and enqueued
        # again by the same callback a lost heartbeat triggers -- so the rerun starts with them
        callback = storage.get_heartbeat_stale_trial_callback()
        for trial, _ in trials.values():
            study.tell(trial, state=TrialState.FAIL)
            callback(study, storage.get_trial(trial._trial_id))
        raise


def importance_plot(study: optuna.Study, path: Path) -> Path | None:
    """Draw Optuna's parameter-importance figure (fANOVA, Optuna's default evaluator).

    Seeded so a rerun draws the same figure; None when the study cannot say (fewer than 2 parameters or
    finished trials, or no spread).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from optuna.importance import FanovaImportanceEvaluator
    from optuna.visualization.matplotlib import plot_param_importances

    done = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    if len(done) < 2 or len({k for t in done for k in t.params}) < 2:
        return None
    try:
        with _quiet():  # every objective, each the way its study direction says is better
            ax = plot_param_importances(study, evaluator=FanovaImportanceEvaluator(seed=0))
    except (ValueError, RuntimeError, ZeroDivisionError):
        return None
    ax.figure.tight_layout()
    with atomic_path(path) as tmp:
        ax.figure.savefig(tmp, format="png", dpi=110)
    plt.close(ax.figure)
    return path
