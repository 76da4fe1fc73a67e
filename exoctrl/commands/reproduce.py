"""``exoctrl reproduce``: the seed paper's experiment on the simulated cohort, then the closed-loop comparison.

The experiment gives Fig. 8, Fig. 9 and the ROC AUCs; the comparison is of the controllers (see
``sim.reproduce``).
"""

from __future__ import annotations

import argparse
import sys

from exoctrl.commands import add_patient_policy
from exoctrl.fileio import dumps_json

HELP = "Reproduce the paper's experiment on the simulated cohort (Fig. 8, Fig. 9, AUCs) and the closed-loop table"


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``exoctrl reproduce``: output folder, ``--quick``, closed-loop scenario, processes."""
    parser.add_argument(
        "-o",
        "--output",
        default="exoctrl-reproduce",
        help="folder for the cohort CSVs, reference.exo, figures and reproduce.json",
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help="small version: S1-S3 train, S6 held out, 1 trial of 10 s per cadence, 8 s walks",
    )
    parser.add_argument(
        "--route",
        choices=("defaults", "paper"),
        default="defaults",
        help="defaults: kinematic constraints and phase-normalised actions, as `exoctrl learn` / `assess`; "
        "paper: Step 1 learns the constraints from joint velocities (Algorithm 1 and 2 as published)",
    )
    parser.add_argument(
        "--closed-loop",
        metavar="SCENARIO",
        help="scenario TOML for the closed-loop table (patient, cadence, duration, nullspace "
        "gains; e.g. the recommended.toml of `exoctrl tune`); default S6 ankle mass, 15 s",
    )
    parser.add_argument(
        "--style",
        type=float,
        default=None,
        help="the subjects' own walking style, 0..2 (sim.style; 0: every subject walks the normative mean curves; "
        "default 0.8)",
    )
    parser.add_argument(
        "--policy",
        choices=("pooled", "per-phase"),
        default="pooled",
        help="Step 2 on the defaults route: pooled (Eq. 7) or per-phase (learn's --policy)",
    )
    add_patient_policy(parser, "--patient-policy")
    parser.add_argument("--processes", type=int, default=2, help="worker processes (cohort, closed loop)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    """Run ``exoctrl reproduce`` and print its report; return 0."""
    from dataclasses import replace

    from exoctrl.errors import InputError
    from exoctrl.sim.anthropometry import SUBJECTS
    from exoctrl.sim.pathology import PATHOLOGIES
    from exoctrl.sim.reproduce import QUICK, ReproduceConfig, format_report, reproduce
    from exoctrl.sim.scenario import read_scenario_file, scenario_from_dict
    from exoctrl.sim.style import check_style

    if args.processes < 1:
        raise InputError(f"--processes {args.processes}: must be >= 1")
    config = QUICK if args.quick else ReproduceConfig()
    config = replace(
        config, processes=args.processes, route=args.route, policy=args.policy, patient_policy=args.patient_policy
    )
    if args.style is not None:
        config = replace(config, style=check_style(args.style, "--style"))
    if args.closed_loop:
        base = read_scenario_file(args.closed_loop)
        base.pop("reference", None)  # the table always uses the reference learned here
        scenario_from_dict(base, source=args.closed_loop, subjects=tuple(SUBJECTS), pathologies=PATHOLOGIES)
        config = replace(config, closed_loop=base)
    log = None if args.json else (lambda msg: print(msg, file=sys.stderr))
    report = reproduce(config, args.output, quiet=args.json, log=log)
    if args.json:
        print(dumps_json(report, default=str))
    else:
        print(format_report(report))
    return 0
