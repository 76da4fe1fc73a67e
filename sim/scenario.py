"""Closed-loop scenarios: what `exoctrl simulate` runs, read from TOML and overridden by flags.

A scenario names the patient, the treadmill cadence schedule, the controller and its gains, the reference
policy, the python-can bus configuration, the duration, the faults to inject and the seed. Every problem
in a file is collected and reported together, each naming its key, before anything runs.

Example (all keys optional; these are the defaults)::

    duration = 60.0          # s
    seed = 0
    physics_dt = 0.001       # s, MuJoCo step = controller tick = CAN frame period
    faults = []              # e.g. ["bus-silence@10:0.05", "drop:0.01", "garbage:200", "sensor-nan@20"]

    [patient]
    subject = "S1"           # S1..S7 (seed paper Table II)
    pathology = "none"       # none, ankle-mass, shank-mass, weakness, stiff-knee, spasticity
    severity = 1.0           # 0..1, scales the pathology
    strength = 1.0           # 0.05..5, scales every muscle's stiffness, damping and torque limit
    policy = "template"      # the patient's healthy policy: template (default) or limit-cycle (experimental)
    style = 0.0              # 0..2, the subject's own walking style (sim.style; 0: the normative mean curves)

    [treadmill]
    cadence = 106.0          # steps/min
    schedule = []            # [[t_s, cadence], ...] cadence changes during the run

    [controller]
    kind = "nullspace"       # nullspace, path, template, none
    # any field of exoctrl.control's assist configuration, e.g. gain, deadband_scale, damping

    [reference]
    path = "default"         # "default" = the reference shipped with exoctrl; "per-phase" = the same with Step 2
                             # per phase; "sound-side" = learnt from the patient's right leg in the unassisted
                             # walk (sim.rehab.sound_side_reference)
    band = "calibration"     # the deadband: "calibration" = the right (sound) leg's own error against the
                             # reference in the unassisted walk, as the tick measures it (sim.rehab.sound_leg_band);
                             # "learnt" = the band the reference file carries (its training cohort's)

    [calibration]
    segment_length_error = 0.05  # 0..0.3: the device's leg model (Table II leg length, Winter's segment
                                 # ratios) has thigh x (1 + e), shank x (1 - e)

    [bus]                    # python-can's own configuration keys, passed to can.Bus(**bus); default:
    interface = "exoctrl-sim"  # exoctrl.can.config.DEFAULT_BUS (in-process, CAN FD 1 / 5 Mbit/s)
    channel = "exoctrl"
    fd = true
    data_bitrate = 5000000
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from exoctrl.sim.patient import CADENCE_RANGE, POLICIES
from exoctrl.sim.style import STYLE_RANGE

from exoctrl.can.config import DEFAULT_BUS
from exoctrl.control.config import AssistConfig
from exoctrl.errors import InputError

CONTROLLER_KINDS = ("nullspace", "path", "template", "none")
BAND_SOURCES = ("calibration", "learnt")  # [reference] band: where the nullspace controller's deadband comes from


@dataclass(frozen=True)
class Fault:
    """One injected fault. ``kind``: bus-silence, drop, late, garbage, sensor-nan, stuck-sensor.

    ``at`` and ``duration`` in s (for timed faults), ``value``: drop probability, lateness in ms or
    garbage frames per second.
    """

    kind: str
    at: float | None = None
    duration: float | None = None
    value: float | None = None

    def active(self, t: float) -> bool:
        """Whether a timed fault is in force at time ``t`` (rate faults are always in force)."""
        if self.at is None:
            return True
        end = self.at + (self.duration if self.duration is not None else math.inf)
        return self.at <= t < end


# kind -> (timed, valued, default duration in s for timed faults)
_FAULT_KINDS = {
    "bus-silence": (True, False, 0.05),
    "sensor-nan": (True, False, 0.01),
    "stuck-sensor": (True, False, 0.5),
    "drop": (False, True, None),
    "late": (False, True, None),
    "garbage": (False, True, None),
}
_TIMED = re.compile(r"^(?P<kind>[a-z-]+)@(?P<at>[^:]+)(?::(?P<duration>.+))?$")
_VALUED = re.compile(r"^(?P<kind>[a-z-]+):(?P<value>.+)$")


def parse_fault(text: str) -> Fault:
    """Parse one fault injection.

    ``bus-silence@T[:DURATION]``, ``sensor-nan@T[:DURATION]``, ``stuck-sensor@T[:DURATION]``, ``drop:PROB``,
    ``late:MS`` or ``garbage:FRAMES_PER_S`` (times in seconds).
    """
    text = text.strip()
    timed, valued = _TIMED.match(text), _VALUED.match(text)
    match = timed or valued
    kind = match["kind"] if match else text
    if kind not in _FAULT_KINDS:
        raise InputError(f"fault {text!r}: unknown kind {kind!r} (known: {', '.join(_FAULT_KINDS)})")
    is_timed, _, default_duration = _FAULT_KINDS[kind]
    try:
        if is_timed:
            if not timed:
                raise InputError(f"fault {text!r}: {kind} takes a time, {kind}@T[:DURATION]")
            at = float(timed["at"])
            duration = float(timed["duration"]) if timed["duration"] else default_duration
            if at < 0 or duration <= 0 or not math.isfinite(at + duration):
                raise InputError(f"fault {text!r}: time must be >= 0 and duration > 0")
            return Fault(kind, at=at, duration=duration)
        if not valued:
            raise InputError(f"fault {text!r}: {kind} takes a value, {kind}:VALUE")
        value = float(valued["value"])
    except ValueError as exc:
        if isinstance(exc, InputError):
            raise
        raise InputError(f"fault {text!r}: not a number") from None
    if kind == "drop" and not 0.0 <= value <= 1.0:
        raise InputError(f"fault {text!r}: drop probability must be in [0, 1]")
    if value < 0 or not math.isfinite(value):
        raise InputError(f"fault {text!r}: value must be a finite number >= 0")
    return Fault(kind, value=value)


@dataclass(frozen=True)
class Scenario:
    """A validated closed-loop scenario (see the module docstring for the file format)."""

    subject: str = "S1"
    pathology: str = "none"
    severity: float = 1.0
    strength: float = 1.0
    policy: str = "template"
    style: float = 0.0
    cadence: float = 106.0
    schedule: tuple[tuple[float, float], ...] = ()
    controller: str = "nullspace"
    gains: dict[str, Any] = field(default_factory=dict)
    reference: str = "default"
    band: str = "calibration"
    bus: dict[str, Any] = field(default_factory=lambda: dict(DEFAULT_BUS))
    duration: float = 60.0
    seed: int = 0
    physics_dt: float = 0.001
    faults: tuple[Fault, ...] = ()
    segment_length_error: float = 0.05

    def cadence_at(self, t: float) -> float:
        """Commanded cadence (steps/min) at time ``t`` following the schedule."""
        cadence = self.cadence
        for start, value in self.schedule:
            if t >= start:
                cadence = value
        return cadence


_TOP_KEYS = {
    "duration",
    "seed",
    "physics_dt",
    "faults",
    "patient",
    "treadmill",
    "controller",
    "reference",
    "bus",
    "calibration",
}
_SECTION_KEYS = {
    "patient": {"subject", "pathology", "severity", "strength", "policy", "style"},
    "treadmill": {"cadence", "schedule"},
    "reference": {"path", "band"},
    "calibration": {"segment_length_error"},
}


class _Problems(list):
    def number(self, key: str, value: Any, low: float, high: float, *, integer: bool = False) -> Any:
        ok_type = isinstance(value, int) if integer else isinstance(value, (int, float))
        if isinstance(value, bool) or not ok_type:
            self.append(f"{key}: expected {'an integer' if integer else 'a number'}, got {value!r}")
            return None
        if not (low <= value <= high) or not math.isfinite(value):
            self.append(f"{key}: {value!r} is outside {low:g}..{high:g}")
            return None
        return value

    def string(self, key: str, value: Any, choices: tuple[str, ...] | None = None) -> str | None:
        if not isinstance(value, str):
            self.append(f"{key}: expected a string, got {value!r}")
            return None
        if choices is not None and value not in choices:
            self.append(f"{key}: unknown value {value!r} (one of {', '.join(choices)})")
            return None
        return value


def scenario_from_dict(
    data: dict[str, Any], *, source: str = "scenario", subjects: tuple[str, ...] = (), pathologies: tuple[str, ...] = ()
) -> Scenario:
    """Validate a parsed scenario table.

    ``subjects`` / ``pathologies``: the names the simulation knows (empty: not checked here). All problems are
    reported in one InputError, each naming its key.
    """
    problems = _Problems()
    values: dict[str, Any] = {}
    for key in sorted(set(data) - _TOP_KEYS):
        problems.append(f"{key}: unknown key (known: {', '.join(sorted(_TOP_KEYS))})")
    for section, known in _SECTION_KEYS.items():
        table = data.get(section, {})
        if not isinstance(table, dict):
            problems.append(f"{section}: expected a table, got {table!r}")
            continue
        for key in sorted(set(table) - known):
            problems.append(f"{section}.{key}: unknown key (known: {', '.join(sorted(known))})")

    if "duration" in data:
        values["duration"] = problems.number("duration", data["duration"], 0.01, 3600.0)
    if "seed" in data:
        values["seed"] = problems.number("seed", data["seed"], 0, 2**32 - 1, integer=True)
    if "physics_dt" in data:
        values["physics_dt"] = problems.number("physics_dt", data["physics_dt"], 1e-4, 0.01)
    if "faults" in data:
        faults = data["faults"]
        if not isinstance(faults, list):
            problems.append(f"faults: expected a list of strings, got {faults!r}")
        else:
            parsed = []
            for i, text in enumerate(faults):
                if not isinstance(text, str):
                    problems.append(f"faults[{i}]: expected a string, got {text!r}")
                    continue
                try:
                    parsed.append(parse_fault(text))
                except InputError as exc:
                    problems.append(f"faults[{i}]: {exc}")
            values["faults"] = tuple(parsed)

    patient = data.get("patient", {}) if isinstance(data.get("patient", {}), dict) else {}
    if "subject" in patient:
        values["subject"] = problems.string("patient.subject", patient["subject"], subjects or None)
    if "pathology" in patient:
        values["pathology"] = problems.string(
            "patient.pathology", patient["pathology"], ("none", *pathologies) if pathologies else None
        )
    if "severity" in patient:
        values["severity"] = problems.number("patient.severity", patient["severity"], 0.0, 1.0)
    if "strength" in patient:
        values["strength"] = problems.number("patient.strength", patient["strength"], 0.05, 5.0)
    if "policy" in patient:
        values["policy"] = problems.string("patient.policy", patient["policy"], POLICIES)
    if "style" in patient:
        values["style"] = problems.number("patient.style", patient["style"], *STYLE_RANGE)

    treadmill = data.get("treadmill", {}) if isinstance(data.get("treadmill", {}), dict) else {}
    if "cadence" in treadmill:
        values["cadence"] = problems.number("treadmill.cadence", treadmill["cadence"], *CADENCE_RANGE)
    if "schedule" in treadmill:
        schedule = treadmill["schedule"]
        rows = []
        if not isinstance(schedule, list):
            problems.append(f"treadmill.schedule: expected a list of [time_s, cadence], got {schedule!r}")
        else:
            for i, row in enumerate(schedule):
                if not (isinstance(row, list) and len(row) == 2):
                    problems.append(f"treadmill.schedule[{i}]: expected [time_s, cadence], got {row!r}")
                    continue
                t = problems.number(f"treadmill.schedule[{i}][0]", row[0], 0.0, 3600.0)
                c = problems.number(f"treadmill.schedule[{i}][1]", row[1], *CADENCE_RANGE)
                if t is not None and c is not None:
                    rows.append((float(t), float(c)))
            if [r[0] for r in rows] != sorted(r[0] for r in rows):
                problems.append("treadmill.schedule: times must increase")
            values["schedule"] = tuple(rows)

    controller = data.get("controller", {})
    if not isinstance(controller, dict):
        problems.append(f"controller: expected a table, got {controller!r}")
        controller = {}
    controller = dict(controller)
    if "kind" in controller:
        values["controller"] = problems.string("controller.kind", controller.pop("kind"), CONTROLLER_KINDS)
    try:
        AssistConfig.from_mapping(controller)
    except (InputError, TypeError) as exc:
        problems.append(f"controller: {exc}")
    values["gains"] = controller

    reference = data.get("reference", {}) if isinstance(data.get("reference", {}), dict) else {}
    if "path" in reference:
        values["reference"] = problems.string("reference.path", reference["path"])
    if "band" in reference:
        values["band"] = problems.string("reference.band", reference["band"], BAND_SOURCES)

    calibration = data.get("calibration", {}) if isinstance(data.get("calibration", {}), dict) else {}
    if "segment_length_error" in calibration:
        values["segment_length_error"] = problems.number(
            "calibration.segment_length_error", calibration["segment_length_error"], 0.0, 0.3
        )

    if "bus" in data:
        bus = data["bus"]
        if not isinstance(bus, dict):
            problems.append(f"bus: expected a table of python-can settings, got {bus!r}")
        elif not isinstance(bus.get("interface"), str):
            problems.append("bus.interface: python-can needs an interface name (e.g. 'virtual', 'socketcan')")
        else:
            values["bus"] = dict(bus)

    if problems:
        raise InputError(f"{source}: " + "; ".join(problems))
    return replace(Scenario(), **{k: v for k, v in values.items() if v is not None})


def read_scenario_file(path: str | Path) -> dict[str, Any]:
    """Read the raw table of a scenario TOML file (validated by ``scenario_from_dict``)."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{path}: no such scenario file") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not valid TOML: {exc}") from None


def load_scenario(path: str | Path, **known: tuple[str, ...]) -> Scenario:
    """Read and validate a scenario TOML file (see ``scenario_from_dict``)."""
    return scenario_from_dict(read_scenario_file(path), source=str(path), **known)
