"""``exoctrl cohort``: simulate the seed paper's experiment and write gait CSVs with their ground truth.

The experiment is subjects x cadences x trials, normal and abnormal (see ``sim.cohort``).
"""

from __future__ import annotations

import argparse
import os

from exoctrl.fileio import dumps_json

HELP = "Simulate a cohort of patients on the treadmill and write gait CSVs + ground truth"


def _list(text: str) -> list[str]:
    return [item.strip() for item in text.split(",") if item.strip()]


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``exoctrl cohort``: output folder, subjects, cadences (steps/min), trials, conditions."""
    parser.add_argument("-o", "--output", required=True, help="folder for the CSV and .npz files")
    parser.add_argument("--subjects", default="S1,S2,S3,S4,S5,S6,S7", help="comma-separated (S1..S7)")
    parser.add_argument("--cadences", default="93,106,119,129,140", help="steps/min, comma-separated")
    parser.add_argument("--trials", type=int, default=2, help="trials per subject, cadence and condition")
    parser.add_argument("--conditions", default="normal,abnormal", help="normal and/or abnormal")
    parser.add_argument("--abnormal", default="ankle-mass", help="pathology of 'abnormal' (NAME[:SEVERITY])")
    parser.add_argument("--duration", type=float, default=20.0, help="recorded seconds per trial")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--style",
        type=float,
        default=None,
        help="the subjects' own walking style, 0..2 (sim.style; 0: the normative mean curves; default 0.8)",
    )
    parser.add_argument("--processes", type=int, default=min(2, os.cpu_count() or 1))
    parser.add_argument("--json", action="store_true", help="print what was written as one JSON object")


def run(args: argparse.Namespace) -> int:
    """Run ``exoctrl cohort``: plan the cohort, simulate it and write its files; return 0."""
    from exoctrl.errors import InputError
    from exoctrl.sim.cohort import plan_cohort, run_cohort
    from exoctrl.sim.style import DEFAULT_STYLE, check_style

    try:
        cadences = [float(c) for c in _list(args.cadences)]
    except ValueError:
        raise InputError(f"--cadences {args.cadences!r}: not a list of numbers") from None
    style = DEFAULT_STYLE if args.style is None else check_style(args.style, "--style")
    specs = plan_cohort(
        _list(args.subjects),
        cadences,
        args.trials,
        _list(args.conditions),
        args.duration,
        args.seed,
        args.abnormal,
        style=style,
    )
    results = run_cohort(args.output, specs, processes=args.processes, quiet=args.json)
    summary = {
        "output": args.output,
        "files": [
            {
                "csv": r["csv"],
                "ground_truth": r["ground_truth"],
                "subject": r["subject"],
                "condition": r["condition"],
                "cadence": r["cadence"],
                "trial": r["trial"],
                "seed": r["seed"],
                "heel_strikes": r["heel_strikes"],
            }
            for r in results
        ],
        "subjects": sorted({r["subject"] for r in results}),
        "cadences": sorted({r["cadence"] for r in results}),
        "conditions": sorted({r["condition"] for r in results}),
        "trials": len(results),
        "duration": args.duration,
        "style": style,
    }
    if args.json:
        print(dumps_json(summary, indent=2))
    else:
        print(f"wrote {len(results)} trials ({args.duration:g} s each) to {args.output}")
    return 0
