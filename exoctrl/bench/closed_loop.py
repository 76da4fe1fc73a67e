"""``exoctrl bench closed-loop``: speed of the whole closed loop with the CAN bus in it, at 1 kHz.

Per tick: CAN feedback reception, the controller tick (phase, pi_ref, OSQP, limits), four command frames
out through python-can's virtual bus, the drives' reception, torque law and feedback frames, one MuJoCo
step of the patient, and (optionally) the ASC log of every frame. The calibration walk is not timed.

JSON keys: ``realtime_factor`` (simulated / wall seconds, nullspace controller, CAN log on),
``realtime_factor_cpu`` (the same over process CPU time: less sensitive to other jobs on a shared
machine), ``realtime_factor_no_log``, ``realtime_factor_transparent`` (controller ``none``), ``tick_us``
(wall microseconds per tick, nullspace with log), ``ticks``, ``seconds`` (simulated per run).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

HELP = "Closed loop (patient + drives + virtual CAN + controller) at 1 kHz: real-time factor"


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quick", action="store_true", help="3 s walks instead of 10 s")
    parser.add_argument("--seconds", type=float, default=None, help="simulated seconds per timed run")


def _timed(scenario, **kwargs) -> tuple[float, float, int]:
    from sim.closed_loop import ClosedLoop

    loop = ClosedLoop(scenario, **kwargs)
    wall, cpu = time.perf_counter(), time.process_time()
    result = loop.run()
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    return result.trace.time[-1] / wall, result.trace.time[-1] / cpu, result.trace.n


def run(args: argparse.Namespace) -> dict:
    from dataclasses import replace

    from sim.closed_loop import ClosedLoop, calibrate_constraints
    from sim.rehab import load_reference
    from sim.scenario import scenario_from_dict

    seconds = args.seconds or (3.0 if args.quick else 10.0)
    reference = load_reference("default")
    scenario = scenario_from_dict({"duration": 6.0, "patient": {"subject": "S6", "pathology": "ankle-mass"},
                                   "controller": {"kind": "nullspace", "gain": [3.0], "deadband_scale": 0.3}})
    calibration = ClosedLoop(scenario, controller="none").run()
    rows = calibrate_constraints(calibration.trace, tuple(reference.phase_boundaries), subject="S6")
    timed = replace(scenario, duration=seconds)
    with tempfile.TemporaryDirectory() as tmp:
        rt, rt_cpu, ticks = _timed(timed, reference=reference, constraints=rows, can_log=Path(tmp) / "can.asc")
    rt_no_log, _, _ = _timed(timed, reference=reference, constraints=rows)
    rt_none, _, _ = _timed(timed, controller="none")
    return {"realtime_factor": rt, "realtime_factor_cpu": rt_cpu, "realtime_factor_no_log": rt_no_log,
            "realtime_factor_transparent": rt_none, "tick_us": 1e6 * seconds / rt / ticks, "ticks": ticks,
            "seconds": seconds, "target_realtime_factor": 5.0}


def format_table(r: dict) -> str:
    return "\n".join([
        f"closed loop at 1 kHz, {r['seconds']:g} s simulated per run ({r['ticks']} ticks)",
        f"  nullspace controller + CAN log : {r['realtime_factor']:6.2f}x real time "
        f"({r['tick_us']:.0f} us/tick; CPU-time factor {r['realtime_factor_cpu']:.2f}x)",
        f"  nullspace controller, no log   : {r['realtime_factor_no_log']:6.2f}x",
        f"  transparent (controller none)  : {r['realtime_factor_transparent']:6.2f}x",
        f"  target >= {r['target_realtime_factor']:g}x: {'met' if r['realtime_factor'] >= 5 else 'NOT met'}",
    ])
