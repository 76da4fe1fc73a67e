"""Correction-gain searches over a simulated cohort: what `exoctrl tune` runs.

A search is an Optuna study (``sim.study``) over fields of ``exoctrl.control.config.AssistConfig``
(``gain``, ``deadband_scale``, ``damping``, ``forgetting``, ...): every point of a ``[grid]`` (method
``grid``), or ``trials`` points drawn from a ``[space]`` by Optuna's ``random``, ``tpe`` or ``cmaes``
sampler. One trial = one gain point crossed with a cohort of simulated patients (subjects x pathologies);
each (gain point, patient, seed) is one rehab run (``sim.rehab.run_rehab``: unassisted walk, calibration,
assisted walk) on a backend (``sim.tune_backends``: local worker processes or Ray). Scores per run:

* outcome: ``gps_own`` reduction (%) = -change of the Gait Profile Score against the subject's own healthy
  walk (``sim.healthy``), an outcome the controller does not optimise; and, for reference, the APD
  reduction (%), the nullspace error against the reference the controller itself minimises;
* interference: max(|cadence change|, |step-length change|) in %;
* effort: exo torque RMS (N m), and the peak;
* safety: limit hits (counted before any clamp, ``sim.outcomes.limit_hits``), QP failures, and swing
  touch-downs beyond the unassisted walk's.

Held-out seeds: every (gain point, patient) runs on the ``selection`` seeds (``seed`` or
``selection.seeds``) and on the ``report_seeds`` (default ``seed + 1``), which must differ. The selection
uses only the selection seeds; the table reports the held-out ones, so the reported figures are not the
ones the gains were picked on.

Per gain point and seed set the cohort is summarised by the mean gps_own and APD reductions and the mean
torque RMS of the impaired patients (every patient when the cohort has none), the worst (max) interference,
the worst touch-down increase, the max torque peak and the summed limit hits / QP failures of all, and the
healthy walkers' largest joint torque RMS (``healthy_torque_rms``, NaN without one) and mean gps_own change.
The Pareto set is taken over the safe points on the selection seeds (no limit hit, no QP failure, no extra
touch-down) on (gps_own reduction up, interference down, torque RMS down).

Selection rule of the recommended gain set (``select``), on the selection seeds: among gain points with no
limit hit, no QP failure, no more swing touch-downs than unassisted for any patient, worst interference
<= ``selection.max_interference`` (default 2 %, the issue's target), every patient's torque saturation (ticks with a
drive within 1 % of its limit) <= ``selection.max_saturation`` (default 1 %, the issue's target) and, when the
cohort has healthy walkers
(pathology ``none``), assistance as needed: no joint's torque RMS on a healthy walker above
``selection.max_healthy_torque`` (default 1 N m, the issue's target), the one with the largest mean
gps_own reduction of the impaired patients; ties within ``selection.tie`` percentage points go to the lower
torque RMS. No admissible point: no recommendation (said so, nothing written). Without the healthy walker a
deadband of 0 wins (held-out S5 / S7: -9.9 % against -5.2 % at the shipped deadband) while it gives a healthy
S6 2.8 / 5.7 N m at the hips / knees and worsens its gait by 7 %: the rule exists for that.

The Optuna objective is the selection quantity on the selection seeds (the cohort's mean gps_own
reduction; with ``search.objectives`` also its worst interference and mean torque RMS), and the safety and
interference rules are the trial's constraints. Resuming, kill -9 and runs made by other simulation code:
see ``sim.study``.

File format (``examples/tune.toml``; all keys optional except ``[grid]`` (method grid) or ``[space]``)::

    duration = 15.0            # s per walk (unassisted and assisted)
    seed = 0                   # the selection seed (or selection.seeds = [...])
    report_seeds = [1]         # held-out seeds the table reports (default: seed + 1)
    calibration = "kinematic"  # or "algorithm2" (sim.rehab)
    processes = 2              # workers (default: the machine's cores); --processes overrides

    [cohort]
    subjects = ["S6"]
    pathologies = ["ankle-mass"]   # NAME or NAME:SEVERITY; "none" = healthy
    cadence = 106.0                # steps/min
    style = 0.0                    # 0..2: every subject's own walking style (sim.style); a list: the cohort
                                   # walks at each (subjects x pathologies x styles)

    [controller]
    kind = "nullspace"             # nullspace, path, template
    fixed = {}                     # AssistConfig values used at every point

    [grid]                         # method grid: AssistConfig field -> list of values; every point of
    gain = [1.0, 2.0, 3.0]         # their product is a trial (a number: every phase, or a list per phase)
    deadband_scale = [0.3, 1.0]

    [search]                       # optional; without it: method grid
    method = "tpe"                 # grid, random, tpe, cmaes
    trials = 20                    # finished trials that make the study complete (not for grid)
    seed = 0                       # the sampler's
    objectives = ["gps_own_reduction"]  # + "interference", "torque_rms": multi-objective (not cmaes)
    startup_trials = 10            # tpe: random trials first (Optuna's default 10)

    [space]                        # random / tpe / cmaes: field -> a range or a list of values
    gain = {low = 0.5, high = 3.0, log = true}
    deadband_scale = {low = 0.0, high = 1.5, step = 0.1}
    forgetting = [true, false]

    [selection]
    max_interference = 2.0         # %
    max_healthy_torque = 1.0       # N m: largest joint torque RMS on a healthy walker ("none" in the cohort)
    max_saturation = 1.0           # %: largest share of ticks with a drive at its torque limit
    tie = 0.5                      # percentage points of gps_own reduction
    seeds = [0]                    # optional: several selection seeds (overrides seed)

    [reference]
    path = "default"
    band = "calibration"           # or "learnt" (sim.scenario: where the controller's deadband comes from)
"""

from __future__ import annotations

import csv
import hashlib
import io
import itertools
import json
import math
import time
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from exoctrl.errors import InputError
from exoctrl.fileio import atomic_path, atomic_write

_TOP = {
    "duration",
    "seed",
    "report_seeds",
    "calibration",
    "processes",
    "cohort",
    "controller",
    "grid",
    "search",
    "space",
    "selection",
    "reference",
}
_SECTIONS = {
    "cohort": {"subjects", "pathologies", "cadence", "style"},
    "controller": {"kind", "fixed"},
    "search": {"method", "trials", "seed", "objectives", "startup_trials"},
    "selection": {"max_interference", "max_healthy_torque", "max_saturation", "tie", "seeds"},
    "reference": {"path", "band"},
}
METHODS = ("grid", "random", "tpe", "cmaes")
# What a trial can be scored on (selection seeds), and which way is better. The first objective is always
# the selection quantity, gps_own_reduction; the others make the search multi-objective.
OBJECTIVES = {"gps_own_reduction": "maximize", "interference": "minimize", "torque_rms": "minimize"}
# Per-run measures taken from run_rehab's report (deterministic for a seeded scenario and fixed code).
_RUN_KEYS = (
    "gps_own_unassisted",
    "gps_own",
    "gps_own_reduction",
    "apd_unassisted",
    "apd",
    "apd_reduction",
    "cadence_change",
    "step_length_change",
    "interference",
    "swing_touchdowns",
    "swing_touchdowns_unassisted",
    "touchdown_increase",
    "torque_rms",
    "torque_peak",
    "torque_saturation",
    "limit_hits",
    "qp_failures",
    "qp_rate_relaxed",
    "strides",
)


@dataclass(frozen=True)
class TuneConfig:
    """A validated sweep (see the module docstring)."""

    grid: dict[str, list[Any]] = field(default_factory=dict)
    subjects: tuple[str, ...] = ("S6",)
    pathologies: tuple[str, ...] = ("ankle-mass",)
    cadence: float = 106.0
    styles: tuple[float, ...] = (0.0,)
    controller: str = "nullspace"
    fixed: dict[str, Any] = field(default_factory=dict)
    duration: float = 15.0
    seed: int = 0
    selection_seeds: tuple[int, ...] | None = None  # None: (seed,)
    report_seeds: tuple[int, ...] | None = None  # None: (seed + 1,)
    calibration: str = "kinematic"
    processes: int | None = None
    max_interference: float = 2.0
    max_healthy_torque: float = 1.0
    max_saturation: float = 1.0
    tie: float = 0.5
    reference: str = "default"
    band: str = "calibration"
    method: str = "grid"
    trials: int | None = None  # None: every grid point (grid), 20 (other methods)
    search_seed: int = 0
    objectives: tuple[str, ...] = ("gps_own_reduction",)
    startup_trials: int | None = None  # tpe's random start (None: Optuna's default)
    space: dict[str, Any] = field(default_factory=dict)  # field -> {"low", "high", "log", "step"} or values

    def points(self) -> list[dict[str, Any]]:
        """Return the grid's gain points (product of the value lists, keys in file order)."""
        keys = list(self.grid)
        return [dict(zip(keys, values)) for values in itertools.product(*(self.grid[k] for k in keys))]

    def budget(self) -> int:
        """How many finished trials make the study complete."""
        if self.method == "grid":
            return len(self.points())
        return self.trials if self.trials is not None else 20

    def patients(self) -> list[tuple[str, str, float]]:
        """Return every (subject, pathology, style) of the cohort."""
        return [(s, p, st) for st in self.styles for s in self.subjects for p in self.pathologies]

    def seeds(self, role: str) -> tuple[int, ...]:
        """Return the ``selection`` or ``report`` (held-out) seeds."""
        if role == "selection":
            return self.selection_seeds if self.selection_seeds is not None else (self.seed,)
        return self.report_seeds if self.report_seeds is not None else (self.seeds("selection")[0] + 1,)

    def scenario_dict(
        self,
        point: dict[str, Any],
        subject: str,
        pathology: str,
        seed: int | None = None,
        style: float | None = None,
    ) -> dict[str, Any]:
        """Build the scenario table (``sim.scenario`` format) of one run.

        ``seed``: default the selection seed; ``style``: default the cohort's first.
        """
        name, _, severity = pathology.partition(":")
        patient: dict[str, Any] = {"subject": subject, "pathology": name}
        if severity:
            patient["severity"] = float(severity)
        style = self.styles[0] if style is None else style
        if style:  # absent at 0: the runs of a study made before styles keep their identity
            patient["style"] = style
        gains = {k: _as_config_value(k, v) for k, v in {**self.fixed, **point}.items()}
        seed = self.seeds("selection")[0] if seed is None else seed
        return {
            "duration": self.duration,
            "seed": seed,
            "patient": patient,
            "treadmill": {"cadence": self.cadence},
            "controller": {"kind": self.controller, **gains},
            "reference": {"path": self.reference, "band": self.band},
        }


def _assist_fields() -> dict[str, Any]:
    from exoctrl.control.config import AssistConfig

    return {f.name: f.default for f in fields(AssistConfig)}


def _as_config_value(key: str, value: Any) -> Any:
    """Per-phase tuples of AssistConfig accept one number for every phase."""
    default = _assist_fields()[key]
    if (isinstance(default, tuple) or key == "deadband") and isinstance(value, (int, float)):
        return [value]
    return value


def _type_problem(key: str, value: Any) -> str | None:
    default = _assist_fields()[key]
    number = lambda v: isinstance(v, (int, float)) and not isinstance(v, bool)  # noqa: E731
    if isinstance(default, bool):
        ok = isinstance(value, bool)
        want = "true or false"
    elif isinstance(default, str):
        ok, want = isinstance(value, str), "a string"
    elif isinstance(default, tuple) or key == "deadband":
        ok = number(value) or (isinstance(value, list) and bool(value) and all(number(v) for v in value))
        want = "a number or a list of numbers"
    else:
        ok, want = number(value), "a number"
    return None if ok else f"expected {want}, got {value!r}"


def tune_config_from_dict(data: dict[str, Any], *, source: str = "tune config") -> TuneConfig:
    """Validate a parsed tune table; every problem, each naming its key, in ONE InputError."""
    from exoctrl.sim.anthropometry import SUBJECTS
    from exoctrl.sim.pathology import parse_pathology
    from exoctrl.sim.scenario import BAND_SOURCES, CADENCE_RANGE, CONTROLLER_KINDS
    from exoctrl.sim.style import STYLE_RANGE

    from exoctrl.control.config import AssistConfig

    problems: list[str] = []
    values: dict[str, Any] = {}
    known_fields = set(_assist_fields())
    for key in sorted(set(data) - _TOP):
        problems.append(f"{key}: unknown key (known: {', '.join(sorted(_TOP))})")
    tables: dict[str, dict[str, Any]] = {}
    for section in (*_SECTIONS, "grid", "space"):
        table = data.get(section, {})
        if not isinstance(table, dict):
            problems.append(f"{section}: expected a table, got {table!r}")
            table = {}
        tables[section] = table
        for key in sorted(set(table) - _SECTIONS.get(section, known_fields)):
            known = _SECTIONS.get(section, known_fields)
            problems.append(f"{section}.{key}: unknown key (known: {', '.join(sorted(known))})")

    def number(key: str, value: Any, low: float, high: float, integer: bool = False) -> Any:
        ok = isinstance(value, int) if integer else isinstance(value, (int, float))
        if isinstance(value, bool) or not ok:
            problems.append(f"{key}: expected {'an integer' if integer else 'a number'}, got {value!r}")
        elif not (low <= value <= high) or not math.isfinite(value):
            problems.append(f"{key}: {value!r} is outside {low:g}..{high:g}")
        else:
            return value
        return None

    def strings(key: str, value: Any) -> tuple[str, ...] | None:
        if not (isinstance(value, list) and value and all(isinstance(v, str) for v in value)):
            problems.append(f"{key}: expected a non-empty list of strings, got {value!r}")
            return None
        return tuple(value)

    if "duration" in data:
        values["duration"] = number("duration", data["duration"], 5.5, 3600.0)  # calibration needs > 5 s
    if "seed" in data:
        values["seed"] = number("seed", data["seed"], 0, 2**32 - 1, integer=True)

    def seed_list(key: str, value: Any) -> tuple[int, ...] | None:
        if not (
            isinstance(value, list)
            and value
            and all(isinstance(v, int) and not isinstance(v, bool) and 0 <= v < 2**32 for v in value)
        ):
            problems.append(f"{key}: expected a non-empty list of integer seeds 0..2^32-1, got {value!r}")
            return None
        return tuple(value)

    if "report_seeds" in data:
        values["report_seeds"] = seed_list("report_seeds", data["report_seeds"])
    if "processes" in data:
        values["processes"] = number("processes", data["processes"], 1, 256, integer=True)
    if "calibration" in data:
        if data["calibration"] not in ("kinematic", "algorithm2"):
            problems.append(f"calibration: {data['calibration']!r} is not 'kinematic' or 'algorithm2'")
        else:
            values["calibration"] = data["calibration"]
    cohort = tables["cohort"]
    if "subjects" in cohort and (subjects := strings("cohort.subjects", cohort["subjects"])) is not None:
        unknown = [s for s in subjects if s not in SUBJECTS]
        if unknown:
            problems.append(f"cohort.subjects: unknown {', '.join(unknown)} (known: {', '.join(SUBJECTS)})")
        values["subjects"] = subjects
    if "pathologies" in cohort and (paths := strings("cohort.pathologies", cohort["pathologies"])) is not None:
        for p in paths:
            try:
                parse_pathology(p)
            except InputError as exc:
                problems.append(f"cohort.pathologies: {exc}")
        values["pathologies"] = paths
    if "cadence" in cohort:
        values["cadence"] = number("cohort.cadence", cohort["cadence"], *CADENCE_RANGE)
    if "style" in cohort:
        given = cohort["style"]
        styles = given if isinstance(given, list) and given else [given]
        checked = [number("cohort.style", v, *STYLE_RANGE) for v in styles]
        if len(set(checked)) != len(checked):
            problems.append(f"cohort.style: {given!r} repeats a value")
        values["styles"] = tuple(checked)
    controller = tables["controller"]
    if "kind" in controller:
        kinds = tuple(k for k in CONTROLLER_KINDS if k != "none")
        if controller["kind"] not in kinds:
            problems.append(f"controller.kind: {controller['kind']!r} is not one of {', '.join(kinds)}")
        else:
            values["controller"] = controller["kind"]
    fixed = controller.get("fixed", {})
    if not isinstance(fixed, dict):
        problems.append(f"controller.fixed: expected a table, got {fixed!r}")
        fixed = {}
    for key, value in fixed.items():
        if key not in known_fields:
            problems.append(f"controller.fixed.{key}: unknown key (known: {', '.join(sorted(known_fields))})")
        elif (why := _type_problem(key, value)) is not None:
            problems.append(f"controller.fixed.{key}: {why}")
    values["fixed"] = dict(fixed)
    search = tables["search"]
    method = search.get("method", "grid")
    if method not in METHODS:
        problems.append(f"search.method: {method!r} is not one of {', '.join(METHODS)}")
    values["method"] = method
    if "trials" in search:
        values["trials"] = number("search.trials", search["trials"], 1, 100000, integer=True)
        if method == "grid":
            problems.append("search.trials: method grid runs every [grid] point; set trials for random, tpe or cmaes")
    if "seed" in search:
        values["search_seed"] = number("search.seed", search["seed"], 0, 2**32 - 1, integer=True)
    if "startup_trials" in search:
        values["startup_trials"] = number("search.startup_trials", search["startup_trials"], 1, 100000, integer=True)
    if "objectives" in search:
        objectives = strings("search.objectives", search["objectives"])
        if objectives is not None:
            if unknown := [o for o in objectives if o not in OBJECTIVES]:
                problems.append(f"search.objectives: unknown {', '.join(unknown)} (known: {', '.join(OBJECTIVES)})")
            elif objectives[0] != "gps_own_reduction" or len(set(objectives)) != len(objectives):
                problems.append(
                    f"search.objectives: {list(objectives)} must start with gps_own_reduction (the "
                    "selection quantity) and name each objective once"
                )
            elif method == "cmaes" and len(objectives) > 1:
                problems.append("search.objectives: cmaes is single-objective; use tpe, random or grid")
            values["objectives"] = objectives
    grid, space = tables["grid"], tables["space"]
    if method == "grid" and not grid:
        problems.append("grid: needs at least one AssistConfig key with a list of values")
    if method != "grid" and method in METHODS:
        if grid:
            problems.append(f"grid: method {method} searches [space]; [grid] is for method grid")
        if not space:
            problems.append(f"space: method {method} needs at least one AssistConfig key (a range or values)")
    for section, table in (("grid", grid), ("space", space)):
        for key, options in table.items():
            if key not in known_fields:
                continue
            if section == "space" and isinstance(options, dict):
                problems.extend(_range_problems(key, options))
                continue
            if not isinstance(options, list) or not options:
                problems.append(
                    f"{section}.{key}: expected a non-empty list of values"
                    f"{' or a {low, high} range' if section == 'space' else ''}, got {options!r}"
                )
                continue
            for i, value in enumerate(options):
                if (why := _type_problem(key, value)) is not None:
                    problems.append(f"{section}.{key}[{i}]: {why}")
    values["grid"], values["space"] = dict(grid), dict(space)
    selection = tables["selection"]
    if "max_interference" in selection:
        values["max_interference"] = number("selection.max_interference", selection["max_interference"], 0, 100)
    if "max_healthy_torque" in selection:
        values["max_healthy_torque"] = number("selection.max_healthy_torque", selection["max_healthy_torque"], 0, 100)
    if "max_saturation" in selection:
        values["max_saturation"] = number("selection.max_saturation", selection["max_saturation"], 0, 100)
    if "tie" in selection:
        values["tie"] = number("selection.tie", selection["tie"], 0, 100)
    if "seeds" in selection:
        values["selection_seeds"] = seed_list("selection.seeds", selection["seeds"])
    chosen = values.get("selection_seeds") or (values.get("seed") or 0,)
    held = values.get("report_seeds") or (chosen[0] + 1,)
    if set(chosen) & set(held):
        problems.append(
            f"report_seeds: {sorted(set(chosen) & set(held))} also selection seeds; the reported "
            "runs must be held out from the selection"
        )
    reference = tables["reference"]
    if "path" in reference:
        if not isinstance(reference["path"], str):
            problems.append(f"reference.path: expected a string, got {reference['path']!r}")
        else:
            values["reference"] = reference["path"]
    if "band" in reference:
        if reference["band"] not in BAND_SOURCES:
            problems.append(f"reference.band: unknown value {reference['band']!r} (one of {', '.join(BAND_SOURCES)})")
        else:
            values["band"] = reference["band"]
    if not problems:  # the values' ranges, point by point, through the controller's own checks
        config = TuneConfig(**{k: v for k, v in values.items() if v is not None})
        for point in config.points() if config.method == "grid" else _space_corners(config.space):
            gains = {k: _as_config_value(k, v) for k, v in {**config.fixed, **point}.items()}
            try:
                AssistConfig.from_mapping(gains)
            except InputError as exc:
                problems.append(f"{config.method} point {point}: {exc}")
        if not problems:
            return config
    raise InputError(f"{source}: " + "; ".join(problems))


def _range_problems(key: str, spec: dict[str, Any]) -> list[str]:
    """List what is wrong with one ``[space]`` range ``{low, high, log, step}`` (empty: nothing)."""
    name = f"space.{key}"
    if extra := set(spec) - {"low", "high", "log", "step"}:
        return [f"{name}.{sorted(extra)[0]}: unknown key (known: high, log, low, step)"]
    if _type_problem(key, 1.0) is not None:
        return [f"{name}: {key} is not a number; give a list of values"]
    num = lambda v: isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)  # noqa: E731
    if not (num(spec.get("low")) and num(spec.get("high"))):
        return [f"{name}: needs numbers low and high, got {spec!r}"]
    low, high, log, step = spec["low"], spec["high"], spec.get("log", False), spec.get("step")
    if not isinstance(log, bool):
        return [f"{name}.log: expected true or false, got {log!r}"]
    if low >= high:
        return [f"{name}: low {low!r} >= high {high!r}"]
    if log and low <= 0:
        return [f"{name}: a log range must be > 0, got low {low!r}"]
    if step is not None and (not num(step) or step <= 0 or log):
        return [f"{name}.step: expected a number > 0 (and no log), got {step!r}"]
    return []


def _space_corners(space: dict[str, Any]) -> list[dict[str, Any]]:
    """One point per range end and listed value (the rest at their first value), to check every bound."""
    first = {k: v["low"] if isinstance(v, dict) else v[0] for k, v in space.items()}
    ends = [
        (k, v) for k, spec in space.items() for v in ((spec["low"], spec["high"]) if isinstance(spec, dict) else spec)
    ]
    return [{**first, k: v} for k, v in ends]


def load_tune_config(path: str | Path | None) -> TuneConfig:
    """Read and validate a tune TOML file; None: the built-in sweep ``DEFAULT_GRID`` (S6, ankle mass, healthy)."""
    if path is None:
        return tune_config_from_dict(
            {"grid": dict(DEFAULT_GRID), "cohort": {"pathologies": ["ankle-mass", "none"]}}, source="default sweep"
        )
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{path}: no such tune file") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not valid TOML: {exc}") from None
    return tune_config_from_dict(data, source=str(path))


DEFAULT_GRID = {"gain": [1.0, 2.0, 3.0], "deadband_scale": [0.3, 1.0]}


def run_key(scenario: dict[str, Any], calibration: str, reference_digest: str) -> str:
    """Hash the identity of one run: what it depends on, canonically serialised."""
    blob = json.dumps(
        {"scenario": scenario, "calibration": calibration, "reference": reference_digest},
        sort_keys=True,
        separators=(",", ":"),
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


@dataclass(frozen=True)
class Job:
    """One run of a gain point: its identity ``key``, the patient, the scenario table and the seed's role."""

    key: str
    point: dict[str, Any]
    subject: str
    pathology: str
    scenario: dict[str, Any]
    calibration: str
    seed: int = 0
    role: str = "selection"  # or "report" (held out)


def reference_digest(config: TuneConfig) -> str:
    """SHA-256 of the reference file the runs load (part of every run's identity): ``sim.rehab.reference_digest``."""
    from exoctrl.sim.rehab import reference_digest as digest_of

    return digest_of(config.reference)


def jobs_for(config: TuneConfig, point: dict[str, Any], digest: str) -> list[Job]:
    """List one gain point's runs: every patient on the selection and the held-out seeds.

    Each run is validated as a scenario.
    """
    from exoctrl.sim.anthropometry import SUBJECTS
    from exoctrl.sim.pathology import PATHOLOGIES
    from exoctrl.sim.scenario import scenario_from_dict

    jobs = []
    for subject, pathology, style in config.patients():
        for role in ("selection", "report"):
            for seed in config.seeds(role):
                scenario = config.scenario_dict(point, subject, pathology, seed, style)
                scenario_from_dict(scenario, source=f"point {point}", subjects=tuple(SUBJECTS), pathologies=PATHOLOGIES)
                jobs.append(
                    Job(
                        run_key(scenario, config.calibration, digest),
                        point,
                        subject,
                        pathology,
                        scenario,
                        config.calibration,
                        seed,
                        role,
                    )
                )
    return jobs


ROOT = Path(__file__).resolve().parents[1]
_DRIVERS = (
    "exoctrl.sim.tune",
    "exoctrl.sim.study",
    "exoctrl.sim.tune_backends",
    "exoctrl.sim.reproduce",
)  # the search, not what a run computes


def loaded_sources() -> list[str]:
    """Source files (relative to the project root) of the ``sim`` and ``exoctrl`` modules loaded now."""
    import sys

    out = set()
    for name, module in list(sys.modules.items()):
        path = getattr(module, "__file__", None)
        if path and name.split(".")[0] == "exoctrl" and name not in _DRIVERS:
            out.add(Path(path).resolve().relative_to(ROOT).as_posix())
    return sorted(out)


def source_digest(files: Sequence[str], root: Path = ROOT) -> str:
    """Digest of the named files' code, docstrings and comments left out (:func:`sim.provenance.code_digest`)."""
    from exoctrl.sim.provenance import code_digest

    return code_digest(files, root)


def stale(records: dict[str, dict[str, Any]], root: Path = ROOT) -> set[str]:
    """Keys of records whose simulation source changed since they ran (or that carry no digest)."""
    cache: dict[tuple[str, ...], str] = {}
    out = set()
    for key, rec in records.items():
        code = rec.get("code") or {}
        files = tuple(code.get("files", ()))
        if files not in cache:
            cache[files] = source_digest(files, root)
        if not files or cache[files] != code.get("digest"):
            out.add(key)
    return out


_REFERENCES: dict[str, Any] = {}  # per worker process: each reference file is loaded once


def run_metrics(assisted: dict[str, Any], unassisted: dict[str, Any], changes: dict[str, float]) -> dict[str, Any]:
    """One assisted run's scores (module docstring) from its summary, the unassisted walk's and their changes.

    The summaries are ``sim.outcomes.summarise``'s, ``changes`` is ``sim.outcomes.changes``' (percent).
    """
    a, un, ch = assisted, unassisted, changes
    nan = float("nan")
    return {
        "gps_own_unassisted": un["gps_own"] if un["gps_own"] is not None else nan,
        "gps_own": a["gps_own"] if a["gps_own"] is not None else nan,
        "gps_own_reduction": -ch["gps_own"],
        "swing_touchdowns": a["swing_touchdowns"],
        "swing_touchdowns_unassisted": un["swing_touchdowns"],
        "touchdown_increase": a["swing_touchdowns"] - un["swing_touchdowns"],
        "torque_saturation": a["torque_saturation"],
        "torque_rms_by_joint": a["torque_rms_by_joint"],
        "apd_unassisted": un["apd"],
        "apd": a["apd"],
        "apd_reduction": -ch["apd"],
        "cadence_change": ch["cadence"],
        "step_length_change": ch["step_length"],
        "interference": max(abs(ch["cadence"]), abs(ch["step_length"])),
        "torque_rms": a["torque_rms"],
        "torque_peak": a["torque_peak"],
        "limit_hits": a["limit_hits"],
        "qp_failures": a["qp_failures"],
        "qp_rate_relaxed": a["qp_rate_relaxed"],
        "strides": a["strides"],
    }


def run_job(job: Job) -> dict[str, Any]:
    """One rehab trial -> the run's record (one line of ``results.jsonl``)."""
    from exoctrl.sim.anthropometry import SUBJECTS
    from exoctrl.sim.pathology import PATHOLOGIES
    from exoctrl.sim.rehab import load_reference, run_rehab
    from exoctrl.sim.scenario import scenario_from_dict

    scenario = scenario_from_dict(job.scenario, subjects=tuple(SUBJECTS), pathologies=PATHOLOGIES)
    if scenario.reference not in _REFERENCES:
        _REFERENCES[scenario.reference] = load_reference(scenario.reference)
    start = time.perf_counter()
    report = run_rehab(scenario, _REFERENCES[scenario.reference], calibration=job.calibration)
    a, un = report["summary"], report["unassisted"]
    ch = report["changes"] or {
        "apd": 0.0,
        "cadence": 0.0,
        "step_length": 0.0,  # controller none: no change
        "gps_own": 0.0,
    }
    metrics = run_metrics(a, un, ch)
    files = loaded_sources()
    return {
        "key": job.key,
        "point": job.point,
        "subject": job.subject,
        "pathology": job.pathology,
        "style": job.scenario["patient"].get("style", 0.0),
        "seed": job.seed,
        "role": job.role,
        "metrics": metrics,
        "code": {"files": files, "digest": source_digest(files)},
        "wall_seconds": round(time.perf_counter() - start, 3),
        "finished_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def sweep(
    config: TuneConfig,
    out_dir: str | Path,
    *,
    backend: str = "local",
    workers: int | None = None,
    address: str | None = None,
    storage: str | None = None,
    quiet: bool = True,
    on_trial: Callable[[int], None] | None = None,
) -> dict[str, Any]:
    """Run (or resume) the study of ``config``, then score, plot and recommend.

    Parameters
    ----------
    config : TuneConfig
        The search.
    out_dir : str or Path
        Folder of the outputs and of the default storage ``study.db``.
    backend, workers, address : str, int or None, str or None
        Where the runs execute (``sim.tune_backends.open_backend``).
    storage : str or None
        Study database URL; None: ``sqlite:///out_dir/study.db``.
    quiet : bool
        No progress bar.
    on_trial : callable or None
        Called with each trial's number once it is told (tests interrupt there).

    Returns
    -------
    dict
        ``backend``, ``search``, ``storage``, ``study``, ``trials`` (one row per finished trial, see
        ``score``), ``best`` (the recommended row or None), ``pareto``, ``trials_run``, ``trials_reused``,
        ``trials_stale``, ``selection_rule``, ``outputs``, ``seconds``.

    Raises
    ------
    InputError
        Bad scenario, storage or backend input, before any trial runs.
    """
    from exoctrl.sim import study as st
    from exoctrl.sim.tune_backends import open_backend

    out = Path(out_dir)
    digest = reference_digest(config)
    for point in config.points() if config.method == "grid" else _space_corners(config.space):
        jobs_for(config, point, digest)  # every scenario valid before anything runs
    url = storage or f"sqlite:///{(out / 'study.db').resolve()}"
    with open_backend(backend, workers or config.processes, address) as engine:
        out.mkdir(parents=True, exist_ok=True)
        study, stale_trials = st.load_study(config, st.open_storage(url), digest)
        t0 = time.perf_counter()
        ran, reused = st.run_study(
            study, config, engine, lambda point: jobs_for(config, point, digest), quiet=quiet, on_trial=on_trial
        )
    trials = [t for t in study.get_trials(deepcopy=False) if t.state.name == "COMPLETE"]
    rows = score(config, trials)
    front = pareto(rows, config.max_healthy_torque)
    chosen = select(rows, config.max_interference, config.tie, config.max_healthy_torque, config.max_saturation)
    outputs = {
        "table": str(write_table(rows, out / "tune.csv")),
        "runs": str(write_runs([r for t in trials for r in t.user_attrs["runs"]], out / "runs.csv")),
        "pareto_plot": str(pareto_plot(rows, front, chosen, out / "pareto.png", config.max_healthy_torque)),
    }
    if (importance := st.importance_plot(study, out / "importance.png")) is not None:
        outputs["importance_plot"] = str(importance)
    if chosen is not None:
        outputs["recommended"] = str(write_recommended(config, rows[chosen]["params"], out / "recommended.toml"))
    for i, row in enumerate(rows):
        row["pareto"], row["reused"] = i in front, row["number"] not in ran
    return {
        "backend": {"name": backend, "workers": engine.workers, "address": address},
        "search": {
            "method": config.method,
            "trials": config.budget(),
            "seed": config.search_seed,
            "objectives": list(config.objectives),
            "space": config.space or config.grid,
        },
        "storage": st.display_url(url),
        "study": study.study_name,
        "trials": rows,
        "best": None if chosen is None else rows[chosen],
        "pareto": front,
        "trials_run": len(ran),
        "trials_reused": reused,
        "trials_stale": stale_trials,
        "selection_rule": selection_rule(config),
        "outputs": outputs,
        "seconds": round(time.perf_counter() - t0, 1),
    }


def role_metrics(runs: Sequence[dict[str, Any]], role: str) -> list[dict[str, Any]]:
    """Return the metrics of a trial's runs in ``role`` ("selection" / "report"), each marked ``healthy`` or not."""
    from exoctrl.sim.pathology import parse_pathology

    return [{**r["metrics"], "healthy": parse_pathology(r["pathology"]) is None} for r in runs if r["role"] == role]


def _cohort(mine: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Summarise one gain point's runs (see the module docstring)."""
    import numpy as np

    healthy = [m for m in mine if m.get("healthy")]
    impaired = [m for m in mine if not m.get("healthy")] or list(mine)
    get = lambda key, runs=mine: np.array([m.get(key, math.nan) for m in runs], dtype=float)  # noqa: E731
    treated = lambda key: get(key, impaired)  # noqa: E731
    return {
        "runs": len(mine),
        "gps_own_unassisted": float(treated("gps_own_unassisted").mean()),
        "gps_own": float(treated("gps_own").mean()),
        "gps_own_reduction": float(treated("gps_own_reduction").mean()),
        "healthy_torque_rms": max((max(m["torque_rms_by_joint"].values()) for m in healthy), default=math.nan),
        "healthy_gps_own_change": float(-get("gps_own_reduction", healthy).mean()) if healthy else math.nan,
        "touchdown_increase": float(get("touchdown_increase").max()),
        "swing_touchdowns": float(get("swing_touchdowns").sum()),
        "torque_saturation": float(get("torque_saturation").max()),
        "apd_unassisted": float(treated("apd_unassisted").mean()),
        "apd": float(treated("apd").mean()),
        "apd_reduction": float(treated("apd_reduction").mean()),
        "cadence_change": float(get("cadence_change")[np.argmax(np.abs(get("cadence_change")))]),
        "step_length_change": float(get("step_length_change")[np.argmax(np.abs(get("step_length_change")))]),
        "interference": float(get("interference").max()),
        "torque_rms": float(treated("torque_rms").mean()),
        "torque_peak": float(get("torque_peak").max()),
        "limit_hits": int(get("limit_hits").sum()),
        "qp_failures": int(get("qp_failures").sum()),
        # runs stored before the rate bound could be widened carry no count
        "qp_rate_relaxed": int(np.nansum(get("qp_rate_relaxed"))),
    }


def score(config: TuneConfig, trials: Sequence[Any]) -> list[dict[str, Any]]:
    """Tabulate the finished trials, one row each.

    A trial is an Optuna ``FrozenTrial`` whose ``user_attrs["runs"]`` holds its run records: the held-out (report-seed)
    cohort summary at the top level and the selection-seed summary under ``"selection"`` (see ``_cohort``). Grid rows in
    the grid's order, others by trial number.
    """
    rows = []
    for trial in trials:
        runs = trial.user_attrs["runs"]
        sel, held = role_metrics(runs, "selection"), role_metrics(runs, "report")
        rows.append(
            {
                "number": trial.number,
                "params": runs[0]["point"],
                "patient": [patient_label(*patient) for patient in config.patients()],
                "patients": len(config.patients()),
                **_cohort(held or sel),
                "held_out": bool(held),
                "selection": _cohort(sel),
            }
        )
    if config.method == "grid":
        order = config.points()
        rows.sort(key=lambda r: order.index(r["params"]))
    return rows


def _sel(p: dict[str, Any]) -> dict[str, Any]:
    return p.get("selection", p)


def _safe(p: dict[str, Any], max_healthy_torque: float = math.inf) -> bool:
    """Safe on the selection seeds: no limit hit, no QP failure, no extra touch-down, assistance as needed.

    As needed: no healthy walker's joint torque RMS above ``max_healthy_torque`` (a cohort without one, NaN,
    is not held back).
    """
    q = _sel(p)
    return (
        q["limit_hits"] == 0
        and q["qp_failures"] == 0
        and q.get("touchdown_increase", 0) <= 0
        and not q.get("healthy_torque_rms", math.nan) > max_healthy_torque
    )


def pareto(points: Sequence[dict[str, Any]], max_healthy_torque: float = math.inf) -> list[int]:
    """Find the Pareto front of the safe gain points (indices; safe as :func:`select` takes it, ``_safe``).

    A point is on the front when no other safe point beats it on all of (gps_own reduction up, interference
    down, torque RMS down) while being strictly better on one.
    """

    def vec(p: dict[str, Any]) -> tuple[float, float, float]:
        q = _sel(p)
        return (-q["gps_own_reduction"], q["interference"], q["torque_rms"])

    safe = [i for i, p in enumerate(points) if _safe(p, max_healthy_torque)]
    front = []
    for i in safe:
        a = vec(points[i])
        dominated = any(all(x <= y for x, y in zip(vec(points[j]), a)) and vec(points[j]) != a for j in safe if j != i)
        if not dominated:
            front.append(i)
    return front


def select(
    points: Sequence[dict[str, Any]],
    max_interference: float,
    tie: float,
    max_healthy_torque: float = math.inf,
    max_saturation: float = math.inf,
) -> int | None:
    """Pick the recommended point's index (rule in the module docstring), or None when none is admissible.

    ``max_saturation`` in % (the points carry ``torque_saturation`` as a fraction).
    """
    ok = [
        i
        for i, p in enumerate(points)
        if _safe(p, max_healthy_torque)
        and _sel(p)["interference"] <= max_interference
        and not 100.0 * _sel(p)["torque_saturation"] > max_saturation
        and math.isfinite(_sel(p)["gps_own_reduction"])
    ]
    if not ok:
        return None
    best = max(_sel(points[i])["gps_own_reduction"] for i in ok)
    close = [i for i in ok if _sel(points[i])["gps_own_reduction"] >= best - tie]
    return min(close, key=lambda i: _sel(points[i])["torque_rms"])


def selection_rule(config: TuneConfig) -> str:
    """Describe the selection rule in words, with the config's seeds and thresholds."""
    from exoctrl.sim.pathology import parse_pathology

    return (
        f"on seeds {list(config.seeds('selection'))} (reported: held-out seeds {list(config.seeds('report'))}): "
        f"no limit hit, no QP failure, no more swing touch-downs than unassisted, worst |cadence| and "
        f"|step length| change <= {config.max_interference:g} %, torque saturation <= {config.max_saturation:g} %"
        + (
            f", no healthy walker's joint torque RMS above {config.max_healthy_torque:g} N m"
            if any(parse_pathology(p) is None for p in config.pathologies)
            else ""
        )
        + f"; then the largest mean gps_own reduction, ties within {config.tie:g} points to the lower torque RMS"
    )


def _value_label(value: Any) -> str:
    return f"{value:.4g}" if isinstance(value, float) else json.dumps(value)


def _point_label(point: dict[str, Any]) -> str:
    return " ".join(f"{k}={_value_label(v)}" for k, v in point.items())


_TABLE = (
    "gps_own_unassisted",
    "gps_own",
    "gps_own_reduction",
    "apd_unassisted",
    "apd",
    "apd_reduction",
    "cadence_change",
    "step_length_change",
    "interference",
    "touchdown_increase",
    "torque_rms",
    "torque_peak",
    "torque_saturation",
    "limit_hits",
    "qp_failures",
    "qp_rate_relaxed",
)


def _write_csv(path: Path, header: Sequence[str], rows: Sequence[Sequence[Any]]) -> Path:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(rows)
    return atomic_write(path, buf.getvalue())


def write_table(points: Sequence[dict[str, Any]], path: Path) -> Path:
    """Write one CSV row per gain point (``tune.csv``): parameters, held-out and selection summaries."""
    keys = list(points[0]["params"]) if points else []
    return _write_csv(
        path,
        ["trial", *keys, "patients", *_TABLE, *(f"selection_{c}" for c in _TABLE)],
        [
            [p["number"], *(json.dumps(p["params"][k]) for k in keys), p["patients"]]
            + [p[c] for c in _TABLE]
            + [p["selection"][c] for c in _TABLE]
            for p in points
        ],
    )


def write_runs(records: Sequence[dict[str, Any]], path: Path) -> Path:
    """Write one CSV row per run (``runs.csv``): trial, point, patient, seed, role and outcomes."""
    keys = list(records[0]["point"]) if records else []
    return _write_csv(
        path,
        ["trial", "key", *keys, "subject", "pathology", "style", "seed", "role", *_RUN_KEYS, "wall_seconds"],
        [
            [
                r["trial"],
                r["key"],
                *(json.dumps(r["point"][k]) for k in keys),
                r["subject"],
                r["pathology"],
                r.get("style", 0.0),
                r.get("seed"),
                r.get("role"),
                *(r["metrics"].get(c) for c in _RUN_KEYS),
                r["wall_seconds"],
            ]
            for r in records
        ],
    )


def pareto_plot(
    points: Sequence[dict[str, Any]],
    front: Sequence[int],
    chosen: int | None,
    path: Path,
    max_healthy_torque: float = math.inf,
) -> Path:
    """Plot gps_own reduction (selection seeds) against interference (left) and torque RMS (right).

    Unsafe points (``_safe`` with ``max_healthy_torque``) are crosses, Pareto points ringed, the recommended one
    starred.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.4), sharey=True)
    for ax, key, label in (
        (axes[0], "interference", "worst |cadence| / |step length| change (%)"),
        (axes[1], "torque_rms", "exo torque RMS (N m)"),
    ):
        for i, p in enumerate(points):
            unsafe = not _safe(p, max_healthy_torque)
            p = {**_sel(p), "params": p["params"]}
            ax.plot(p[key], p["gps_own_reduction"], "x" if unsafe else "o", color="#c0392b" if unsafe else "#1f77b4")
            if i in front:
                ax.plot(p[key], p["gps_own_reduction"], "o", ms=12, mfc="none", color="black")
            if i == chosen:
                ax.plot(p[key], p["gps_own_reduction"], "*", ms=16, color="#e6b800")
            ax.annotate(
                _point_label(p["params"]),
                (p[key], p["gps_own_reduction"]),
                fontsize=6,
                xytext=(3, 3),
                textcoords="offset points",
            )
        ax.set_xlabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("gps_own reduction (%), selection seeds")
    fig.suptitle(
        "gain sweep: o safe, x limit hit, QP failure or extra touch-down, ringed = Pareto (safe points), "
        "star = recommended",
        fontsize=9,
    )
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
    return path


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(float(value)) if isinstance(value, float) else str(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise InputError(f"cannot write {value!r} to TOML")


def scenario_toml(scenario: dict[str, Any], comment: str = "") -> str:
    """Format a scenario table (top-level scalars, then one level of tables) as TOML text."""
    lines = [f"# {line}" for line in comment.splitlines()]
    for key, value in scenario.items():
        if not isinstance(value, dict):
            lines.append(f"{key} = {_toml_value(value)}")
    for key, value in scenario.items():
        if isinstance(value, dict):
            lines.append(f"\n[{key}]")
            lines.extend(f"{k} = {_toml_value(v)}" for k, v in value.items())
    return "\n".join(lines) + "\n"


def patient_label(subject: str, pathology: str, style: float) -> str:
    """``S5/ankle-mass``, with ``@style 0.8`` for a styled one."""
    return f"{subject}/{pathology}" + (f"@style {style:g}" if style else "")


def write_recommended(config: TuneConfig, point: dict[str, Any], path: Path) -> Path:
    """Write the recommended gain set as a scenario for ``exoctrl simulate --config`` (first cohort patient)."""
    subject, pathology, style = config.patients()[0]
    scenario = config.scenario_dict(point, subject, pathology, style=style)
    comment = (
        f"Recommended by `exoctrl tune` over {len(config.patients())} patient(s): "
        f"{', '.join(patient_label(*patient) for patient in config.patients())}.\n"
        f"Rule: {selection_rule(config)}."
    )
    return atomic_write(path, scenario_toml(scenario, comment))


def format_table(result: dict[str, Any]) -> str:
    """Format the sweep's trials as the table ``exoctrl tune`` prints."""
    points = result["trials"]
    keys = list(points[0]["params"]) if points else []
    head = (
        f"{'trial':>5} {' '.join(f'{k:>14}' for k in keys)} {'sel.GPS%':>8} {'GPS un':>7} {'GPS':>7} "
        f"{'GPS%':>7} {'APD%':>7} {'cad.%':>7} {'step%':>7} {'TD+':>4} {'tau RMS':>8} {'tau pk':>7} "
        f"{'sat%':>6} {'hits':>5} {'QPf':>4} {'hlt tau':>7}"
    )
    lines = [head, "-" * len(head)]
    for p in points:
        mark = (" *" if result["best"] is p else "") + (" P" if p["pareto"] else "")
        label = " ".join(f"{_value_label(p['params'][k]):>14}" for k in keys)
        lines.append(
            f"{p['number']:>5} {label} {-p['selection']['gps_own_reduction']:>+8.1f} "
            f"{p['gps_own_unassisted']:>7.2f} "
            f"{p['gps_own']:>7.2f} {-p['gps_own_reduction']:>+7.1f} {-p['apd_reduction']:>+7.1f} "
            f"{p['cadence_change']:>+7.2f} {p['step_length_change']:>+7.2f} {p['touchdown_increase']:>+4.0f} "
            f"{p['torque_rms']:>8.2f} {p['torque_peak']:>7.1f} {100 * p['torque_saturation']:>6.2f} "
            f"{p['limit_hits']:>5} {p['qp_failures']:>4} {p.get('healthy_torque_rms', math.nan):>7.2f}{mark}"
        )
    lines.append(
        "columns: sel.GPS% = gps_own change on the selection seeds; the rest on the held-out seeds "
        "(GPS = gps_own deg, TD+ = worst extra swing touch-downs, sat% = worst torque saturation, hlt tau = "
        "a healthy walker's largest joint torque RMS, N m)"
    )
    backend = result["backend"]
    lines.append(
        f"{result['search']['method']} study {result['study']} in {result['storage']}: {len(points)} "
        f"trial(s), {result['trials_run']} run now on {backend['name']} ({backend['workers']} worker(s)) "
        f"in {result['seconds']} s, {result['trials_reused']} reused"
        + (f", {result['trials_stale']} made by older code not reused" if result["trials_stale"] else "")
        + "; P = Pareto, * = recommended"
    )
    lines.append(f"rule: {result['selection_rule']}")
    if result["best"] is None:
        lines.append("no trial meets the rule: no recommended.toml written")
    for name, path in sorted(result["outputs"].items()):
        lines.append(f"{name}: {path}")
    return "\n".join(lines)
