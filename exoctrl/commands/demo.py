"""``exoctrl demo``: the README's main job, on embedded defaults.

The paper's ankle-mass patient (3.5 kg on the left ankle) walks 30 s unassisted, then 30 s with the
nullspace assist-as-needed controller, both through the virtual CAN bus; the shipped reference policy is
the one learned from the simulated healthy cohort. Prints the comparison and writes the figures, metrics
and CAN log.
"""

from __future__ import annotations

import argparse
import time

from exoctrl.fileio import dumps_json

HELP = "Ankle-mass patient, 30 s unassisted then 30 s nullspace-assisted over the virtual CAN bus"

DEMO_SCENARIO = {
    "duration": 30.0,
    "seed": 0,
    "patient": {"subject": "S6", "pathology": "ankle-mass", "severity": 1.0},
    "treadmill": {"cadence": 106.0},
    # the library's defaults (gain 1, deadband = the sound leg's band from the unassisted walk), chosen on
    # held-out runs (README, Findings)
    "controller": {"kind": "nullspace"},
}


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``exoctrl demo``: output folder, seconds per walk, ``--json``."""
    parser.add_argument("-o", "--output", default="exoctrl-demo", help="folder for figures, metrics and CAN log")
    parser.add_argument("--duration", type=float, default=DEMO_SCENARIO["duration"], help="seconds per walk")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    """Run ``exoctrl demo``: the ankle-mass patient unassisted, then nullspace-assisted, and its report.

    Returns 130 when interrupted, else 0.
    """
    from exoctrl.commands.simulate import format_report
    from exoctrl.progress import progress_reporter
    from exoctrl.sim.rehab import load_reference, run_rehab
    from exoctrl.sim.scenario import scenario_from_dict

    scenario = scenario_from_dict({**DEMO_SCENARIO, "duration": args.duration}, source="demo")
    start = time.perf_counter()
    report = run_rehab(
        scenario, load_reference("default"), out_dir=args.output, progress=progress_reporter(quiet=args.json)
    )
    report["wall_seconds"] = time.perf_counter() - start
    if args.json:
        print(dumps_json(report, default=str))
    else:
        print(
            f"exoctrl demo: {scenario.subject} with a 3.5 kg left ankle mass at {scenario.cadence:g} steps/min, "
            f"{scenario.duration:g} s unassisted then {scenario.duration:g} s nullspace-assisted, virtual CAN bus"
        )
        print(format_report(report))
        print(f"done in {report['wall_seconds']:.0f} s")
    return 130 if report["interrupted"] else 0
