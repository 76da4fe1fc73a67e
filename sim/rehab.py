"""An assist-as-needed rehab trial in simulation, as `exoctrl simulate` and `exoctrl demo` run it.

1. Unassisted walk (controller ``none``, the drives transparent): the baseline, and the calibration walk
   from which the patient's per-phase constraints N_k are estimated (``calibrate_constraints``).
2. Assisted walk with the scenario's controller, the same patient, seed and cadence schedule, with the
   scenario's faults injected (the baseline stays clean so the calibration is not corrupted).
3. Per-stride outcomes and summaries of both (``sim.outcomes``), the assisted run's changes against the
   unassisted one, the CAN log of the assisted run and the figures.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any, Callable

from exoctrl.fileio import atomic_write
from sim.closed_loop import ClosedLoop, RunResult, calibrate_constraints
from sim.outcomes import changes, stride_table, summarise
from sim.scenario import Scenario

DEFAULT_REFERENCE = Path(__file__).resolve().parents[1] / "exoctrl" / "data" / "reference.exo"
SETTLE = 3.0  # s at the start of each walk left out of the summaries (start-up transient)
Progress = Callable[[str, int, int], None]


def load_reference(spec: str | Path) -> Any:
    """A reference policy file, or ``"default"``: the one shipped with exoctrl (learned from the simulated
    healthy cohort S1-S5; ``exoctrl/data/README.md`` has the commands that regenerate it)."""
    from exoctrl.learning import ReferencePolicy

    return ReferencePolicy.load(DEFAULT_REFERENCE if str(spec) == "default" else spec)


def run_rehab(scenario: Scenario, reference: Any, *, out_dir: str | Path | None = None,
              calibration: str = "kinematic", progress: Progress | None = None) -> dict[str, Any]:
    """Run the trial; write ``metrics.json``, ``can.asc`` and figures into ``out_dir`` when given.

    Returns ``{"summary", "unassisted", "changes", "strides", "strides_unassisted", "constraints",
    "outputs", "interrupted"}``; Ctrl-C during a walk keeps what ran and still writes it."""
    out = Path(out_dir) if out_dir is not None else None
    baseline_loop = ClosedLoop(replace(scenario, faults=()), reference=reference, controller="none")
    baseline = baseline_loop.run(on_tick=_reporter(progress, "unassisted"))
    rows = calibrate_constraints(baseline.trace, tuple(reference.phase_boundaries), method=calibration,
                                 subject=scenario.subject, settle=SETTLE)
    runs: dict[str, RunResult] = {"unassisted": baseline}
    if scenario.controller != "none" and not baseline.interrupted:
        loop = ClosedLoop(scenario, reference=reference, constraints=rows,
                          can_log=out / "can.asc" if out else None)
        runs["assisted"] = loop.run(on_tick=_reporter(progress, scenario.controller))
    main = runs.get("assisted", baseline)
    strides = {name: stride_table(run, reference, rows.rows_[0]) for name, run in runs.items()}
    summaries = {name: summarise(run, strides[name], settle=SETTLE) for name, run in runs.items()}
    report: dict[str, Any] = {
        "summary": summaries["assisted" if "assisted" in runs else "unassisted"],
        "unassisted": summaries["unassisted"],
        "changes": changes(summaries["assisted"], summaries["unassisted"]) if "assisted" in runs else {},
        "strides": strides["assisted" if "assisted" in runs else "unassisted"],
        "strides_unassisted": strides["unassisted"],
        "constraints": {"method": calibration, "rows": rows.rows_.tolist()},
        "scenario": _scenario_dict(scenario),
        "watchdog": main.watchdog,
        "can": {"host": main.host_status, "drives": main.drive_status, "injected": main.bus_faults},
        "interrupted": any(r.interrupted for r in runs.values()),
        "outputs": {},
    }
    if out is not None:
        from sim.rehab_figures import write_figures

        report["outputs"] = {"figures": [str(p) for p in write_figures(runs, strides, reference, out)]}
        if main.log_path is not None:
            report["outputs"]["can_log"] = str(main.log_path)
        metrics = out / "metrics.json"
        report["outputs"]["metrics"] = str(metrics)
        atomic_write(metrics, json.dumps(report, indent=2, default=_jsonable))
    return report


def _reporter(progress: Progress | None, name: str, every: int = 500) -> Callable[[int, int], None] | None:
    """The loop's per-tick callback, calling ``progress`` every ``every`` ticks only (it runs at 1 kHz)."""
    if progress is None:
        return None

    def on_tick(i: int, total: int) -> None:
        if (i + 1) % every == 0 or i + 1 == total:
            progress(name, i + 1, total)

    return on_tick


def _scenario_dict(s: Scenario) -> dict[str, Any]:
    return {"subject": s.subject, "pathology": s.pathology, "severity": s.severity, "cadence": s.cadence,
            "schedule": [list(r) for r in s.schedule], "controller": s.controller, "gains": s.gains,
            "reference": s.reference, "bus": s.bus, "duration": s.duration, "seed": s.seed,
            "faults": [f.__dict__ for f in s.faults]}


def _jsonable(obj: Any) -> Any:
    import numpy as np

    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return str(obj)
