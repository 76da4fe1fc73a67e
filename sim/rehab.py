"""An assist-as-needed rehab trial in simulation, as `exoctrl simulate` and `exoctrl demo` run it.

1. Unassisted walk (controller ``none``, the drives transparent): the baseline, and the calibration walk
   from which the patient's per-phase constraints N_k are estimated (``calibrate_constraints``).
2. Assisted walk with the scenario's controller, the same patient, seed and cadence schedule, with the
   scenario's faults injected (the baseline stays clean so the calibration is not corrupted).
3. Per-stride outcomes and summaries of both (``sim.outcomes``), the assisted run's changes against the
   unassisted one, the CAN log of the assisted run and the figures.

``run_sessions`` repeats the trial over rehab sessions with a patient-adaptation model (see there).
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import asdict, replace
from importlib.resources import files
from pathlib import Path
from typing import Any

from exoctrl.sim.closed_loop import ClosedLoop, RunResult, calibrate_constraints
from exoctrl.sim.outcomes import changes, left_leg_rows, stride_table, summarise
from exoctrl.sim.scenario import Scenario

from exoctrl.control.constraints import ConstraintModel
from exoctrl.errors import InputError
from exoctrl.fileio import atomic_write, dumps_json

DEFAULT_REFERENCE = Path(str(files("exoctrl") / "data" / "reference.exo"))
# the same cohort with Step 2 per phase (learn --policy per-phase; exoctrl/data/README.md)
PER_PHASE_REFERENCE = Path(str(files("exoctrl") / "data" / "reference-per-phase.exo"))
SHIPPED_REFERENCES = {"default": DEFAULT_REFERENCE, "per-phase": PER_PHASE_REFERENCE}
SOUND_SIDE = "sound-side"  # [reference] path: learnt from the patient's own sound leg (sound_side_reference)
SETTLE = 3.0  # s at the start of each walk left out of the summaries (start-up transient)
MIN_CALIBRATION = 2.0  # s of walking after SETTLE that calibrating N_k needs
Progress = Callable[[str, int, int], None]


def reference_digest(spec: str | Path) -> str:
    """Return the SHA-256 (hex) of the reference file ``spec`` names (``"default"``: the shipped one).

    A run's identity in ``tune`` and a calibration saved by ``exoctrl run`` carry it, so neither is reused with
    another reference.
    """
    if str(spec) == SOUND_SIDE:  # learnt per run from its own walk: the method, not a file, names it
        return hashlib.sha256(
            b"sound-side, band from the calibration walk\0" + DEFAULT_REFERENCE.read_bytes()
        ).hexdigest()
    return hashlib.sha256(Path(SHIPPED_REFERENCES.get(str(spec), spec)).read_bytes()).hexdigest()


def load_reference(spec: str | Path) -> Any:
    """Load a reference policy file, or a shipped one by name (``SHIPPED_REFERENCES``: default, per-phase).

    Both were learned from the simulated healthy cohort S1-S5, the second with Step 2 per phase;
    ``exoctrl/data/README.md`` has the commands that regenerate them. ``"sound-side"`` (``SOUND_SIDE``) loads the
    default too: :func:`run_rehab` replaces it by the reference it learns from the patient's sound leg in the
    unassisted walk.
    """
    from exoctrl.learning import ReferencePolicy

    path = DEFAULT_REFERENCE if str(spec) == SOUND_SIDE else SHIPPED_REFERENCES.get(str(spec), spec)
    return ReferencePolicy.load(path)


def refuse_sound_side(scenario: Scenario, command: str) -> None:
    """Raise ``InputError`` for a scenario whose reference is ``"sound-side"`` in a command that learns no reference."""
    if scenario.reference == SOUND_SIDE:
        raise InputError(
            f"reference.path {SOUND_SIDE!r}: {command} needs a reference file; the sound-side reference is learnt "
            "from an unassisted walk by `exoctrl run --calibration S`, `simulate` and `tune`"
        )


def sound_side_reference(
    trace: Any, scenario: Scenario, phases: tuple[float, ...], constraints: ConstraintModel
) -> Any:
    """Learn the patient's own reference from the right (sound) leg of an unassisted walk (``learn_sound_side``).

    The pathologies (``sim.pathology``) are on the left leg. What the device has: the right hip and knee angles
    after ``SETTLE`` at 100 Hz (a motion-capture rate), the right heel strikes from the foot contact, the cadence
    they give, and the nominal leg model of the calibration (``segment_length_error``). The deadband is then the
    right leg's own error in the same walk at every controller tick (:func:`sound_leg_band`), with the patient's
    calibrated ``constraints``: the band learnt from the smoothed 100 Hz samples (``[reference] band = "learnt"``)
    is narrower than the error the tick measures on a healthy leg.
    """
    from exoctrl.sim.anthropometry import nominal_leg_chain
    from exoctrl.sim.metrics import cadence_from_strikes, heel_strikes

    from exoctrl.gait.training import learn_sound_side

    keep = trace.time >= SETTLE
    time, q = trace.time[keep], trace.q[keep]
    strikes = heel_strikes(time, trace.contact[keep, 1])
    every = max(1, int(round(0.01 / scenario.physics_dt)))
    chain = nominal_leg_chain(scenario.subject, scenario.segment_length_error)
    reference = learn_sound_side(
        time[::every],
        q[::every, 2],
        q[::every, 3],
        time[strikes],
        side="right",
        cadence=cadence_from_strikes(time, strikes),
        thigh_length=chain.thigh,
        shank_length=chain.shank,
        phases=phases,
        random_state=scenario.seed,
        subject=scenario.subject,
    )
    return reference if scenario.band == "learnt" else sound_leg_band(reference, trace, constraints)


def uses_calibration_walk(scenario: Scenario) -> bool:
    """Whether the controller's reference is completed from the unassisted walk (:func:`calibrated_reference`)."""
    return scenario.reference == SOUND_SIDE or (scenario.band == "calibration" and scenario.controller == "nullspace")


def calibrated_reference(reference: Any, trace: Any, scenario: Scenario, constraints: ConstraintModel) -> Any:
    """Return the reference the controller uses after the unassisted walk ``trace`` (calibrated ``constraints``).

    ``[reference] path = "sound-side"``: learnt from the patient's right leg (:func:`sound_side_reference`); else,
    for the nullspace controller with ``band = "calibration"`` (the default), ``reference`` with the deadband of the
    patient's sound leg (:func:`sound_leg_band`); else ``reference`` itself.
    """
    if scenario.reference == SOUND_SIDE:
        return sound_side_reference(trace, scenario, tuple(reference.phase_boundaries), constraints)
    if uses_calibration_walk(scenario):
        return sound_leg_band(reference, trace, constraints)
    return reference


def sound_leg_band(reference: Any, trace: Any, constraints: ConstraintModel) -> Any:
    """Return ``reference`` with its deadband set to the right (sound) leg's error in an unassisted walk.

    The band is that leg's ``BAND_QUANTILE`` error against ``reference`` per bin of its cycle, as the controller tick
    computes it with the patient's calibrated ``constraints`` (``exoctrl.control.band.calibrated_band``), after
    ``SETTLE``. The pathologies are on the left leg (``sim.pathology``), so the controller helps where the impaired
    leg departs from pi_ref further than the patient's own sound leg does, and leaves a leg alone that departs no
    further (README "Findings": the band of the patient's sound leg).
    """
    from exoctrl.control.band import calibrated_band

    return calibrated_band(
        reference, constraints, trace.time, trace.q, trace.qd, trace.contact, leg="right", after=SETTLE
    )


def run_rehab(
    scenario: Scenario,
    reference: Any,
    *,
    out_dir: str | Path | None = None,
    calibration: str = "kinematic",
    progress: Progress | None = None,
    own_reference: bool = True,
) -> dict[str, Any]:
    """Run the trial; write ``metrics.json``, ``can.asc`` and figures into ``out_dir`` when given.

    ``own_reference``: score ``gps_own`` against the subject's healthy unassisted walk at the same cadence
    (``sim.healthy``, simulated once and cached); False leaves ``gps_own`` None.

    Returns ``{"summary", "unassisted", "changes", "strides", "strides_unassisted", "constraints",
    "outputs", "interrupted"}``; Ctrl-C during a walk keeps what ran and still writes it.
    """
    if scenario.duration < SETTLE + MIN_CALIBRATION:
        raise InputError(
            f"duration: {scenario.duration:g} s is too short; each walk needs at least "
            f"{SETTLE + MIN_CALIBRATION:g} s ({SETTLE:g} s start-up + {MIN_CALIBRATION:g} s calibration)"
        )
    out = Path(out_dir) if out_dir is not None else None
    baseline_loop = ClosedLoop(replace(scenario, faults=()), reference=reference, controller="none")
    baseline = baseline_loop.run(on_tick=_reporter(progress, "unassisted"))
    try:
        rows = calibrate_constraints(
            baseline.trace,
            tuple(reference.phase_boundaries),
            method=calibration,
            subject=scenario.subject,
            settle=SETTLE,
            segment_length_error=scenario.segment_length_error,
        )
    except InputError:
        if not baseline.interrupted:
            raise
        rows = None  # stopped before the calibration walk was long enough: keep the trace, no APD
    if rows is not None:
        reference = calibrated_reference(reference, baseline.trace, scenario, rows)
    runs: dict[str, RunResult] = {"unassisted": baseline}
    if scenario.controller != "none" and rows is not None:
        loop = ClosedLoop(scenario, reference=reference, constraints=rows, can_log=out / "can.asc" if out else None)
        runs["assisted"] = loop.run(on_tick=_reporter(progress, scenario.controller))
    main = runs.get("assisted", baseline)
    own = None
    stopped = any(r.interrupted for r in runs.values())
    if own_reference and not stopped:  # after Ctrl-C no new walk starts: gps_own stays None
        from exoctrl.sim.healthy import healthy_mean_curves

        try:
            own = healthy_mean_curves(scenario)
        except KeyboardInterrupt:
            stopped = True
    strides = {
        name: stride_table(run, reference, left_leg_rows(rows), own) if rows is not None else []
        for name, run in runs.items()
    }
    summaries = {name: summarise(run, strides[name], settle=SETTLE, own=own) for name, run in runs.items()}
    report: dict[str, Any] = {
        "summary": summaries["assisted" if "assisted" in runs else "unassisted"],
        "unassisted": summaries["unassisted"],
        "changes": changes(summaries["assisted"], summaries["unassisted"]) if "assisted" in runs else {},
        "strides": strides["assisted" if "assisted" in runs else "unassisted"],
        "strides_unassisted": strides["unassisted"],
        "constraints": {"method": calibration, "rows": rows.rows_.tolist() if rows is not None else None},
        "scenario": asdict(scenario),
        "watchdog": main.watchdog,
        "can": {"host": main.host_status, "drives": main.drive_status, "injected": main.bus_faults},
        "interrupted": stopped,
        "outputs": {},
    }
    if out is not None:
        from exoctrl.sim.rehab_figures import write_figures

        report["outputs"] = {"figures": [str(p) for p in write_figures(runs, strides, reference, out)]}
        if main.log_path is not None:
            report["outputs"]["can_log"] = str(main.log_path)
        metrics = out / "metrics.json"
        report["outputs"]["metrics"] = str(metrics)
        atomic_write(metrics, dumps_json(report, indent=2))
    return report


ADAPTIVE_PATHOLOGIES = ("stiff-knee", "weakness", "spasticity")


def run_sessions(
    scenario: Scenario,
    reference: Any,
    sessions: int,
    *,
    learning_rate: float = 0.5,
    forgetting: float = 0.1,
    out_dir: str | Path | None = None,
    calibration: str = "kinematic",
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Rehab over ``sessions`` sessions with use-dependent recovery and forgetting.

    Patient-adaptation model (per session s, severity sev of a neural impairment): the assistance makes the
    patient walk closer to their own healthy gait, by a relative gait-deviation reduction
    r_s = (GPS_own unassisted - GPS_own assisted) / GPS_own unassisted (``gps_own``: an outcome the
    controller does not optimise, unlike APD), and the patient keeps part of it:
    ``sev_{s+1} = sev_s (1 - learning_rate r_s) + forgetting (sev_0 - sev_s)``
    (clipped to [0, 1]; forgetting pulls back towards the initial impairment). Strapped masses do not
    adapt, so only ``stiff-knee``, ``weakness`` and ``spasticity`` are accepted. Each session is a full
    ``run_rehab`` (unassisted measurement walk, then assisted walk) with its own seed.
    """
    if scenario.pathology not in ADAPTIVE_PATHOLOGIES:
        raise InputError(
            f"sessions: pathology {scenario.pathology!r} does not adapt; use one of {', '.join(ADAPTIVE_PATHOLOGIES)}"
        )
    if scenario.controller == "none":
        raise InputError("sessions: need an assisting controller (controller.kind is 'none')")
    if not (isinstance(sessions, int) and 1 <= sessions <= 50):
        raise InputError(f"sessions: {sessions!r} must be an integer 1..50")
    for name, value in (("learning_rate", learning_rate), ("forgetting", forgetting)):
        if not 0.0 <= value <= 1.0:
            raise InputError(f"sessions: {name} {value!r} must be in [0, 1]")
    severity0 = severity = scenario.severity
    records = []
    for k in range(sessions):
        session = replace(scenario, severity=severity, seed=scenario.seed + k)
        where = Path(out_dir) / f"session_{k + 1:02d}" if out_dir is not None else None
        report = run_rehab(session, reference, out_dir=where, calibration=calibration, progress=progress)
        un, a = report["unassisted"], report["summary"]
        g_un, g_a = un.get("gps_own"), a.get("gps_own")
        gain = max(0.0, (g_un - g_a) / g_un) if g_un and g_a is not None else 0.0
        apd_red = (un["apd"] - a["apd"]) / un["apd"] if un["apd"] > 0 else float("nan")
        records.append(
            {
                "session": k + 1,
                "severity": severity,
                "gps_own_unassisted": g_un,
                "gps_own_assisted": g_a,
                "gps_own_reduction": gain,
                "apd_unassisted": un["apd"],
                "apd_assisted": a["apd"],
                "apd_reduction": apd_red,
                "torque_rms": a["torque_rms"],
                "torque_rms_by_joint": a.get("torque_rms_by_joint"),
                "cadence": a["cadence"],
                "step_length": a["step_length"],
                "swing_touchdowns": a.get("swing_touchdowns"),
                "outputs": report["outputs"],
            }
        )
        if report["interrupted"]:
            break
        severity = min(1.0, max(0.0, severity * (1.0 - learning_rate * gain) + forgetting * (severity0 - severity)))
    result = {
        "sessions": records,
        "model": {"learning_rate": learning_rate, "forgetting": forgetting, "initial_severity": severity0},
        "interrupted": len(records) < sessions,
    }
    if out_dir is not None:
        atomic_write(Path(out_dir) / "sessions.json", dumps_json(result, indent=2))
    return result


def _reporter(progress: Progress | None, name: str, every: int = 500) -> Callable[[int, int], None] | None:
    """Make the loop's per-tick callback, calling ``progress`` every ``every`` ticks only (it runs at 1 kHz)."""
    if progress is None:
        return None

    def on_tick(i: int, total: int) -> None:
        if (i + 1) % every == 0 or i + 1 == total:
            progress(name, i + 1, total)

    return on_tick
