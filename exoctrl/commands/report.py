"""``exoctrl report DATA... --reference reference.exo -o DIR``: cyclograms, Fig. 8 and Fig. 9 style PNGs."""

from __future__ import annotations

import argparse
from pathlib import Path

from exoctrl.fileio import dumps_json

HELP = (
    "Write PNG figures: hip-knee cyclograms with N_k pi_ref, APD bars (paper Fig. 8), APD vs speed (Fig. 9), "
    "Movement Analysis Profiles and curves on the normative band"
)


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``exoctrl report``: those of ``assess`` (one group per trial) and the output folder."""
    from exoctrl.commands.assess import add_reference_arguments
    from exoctrl.gait.cli_support import add_data_arguments

    add_data_arguments(parser)
    add_reference_arguments(parser, group_default="trial")  # a trial is one speed, as Fig. 9 needs
    parser.add_argument("-o", "--output", required=True, help="folder for the PNG files")


def run(args: argparse.Namespace) -> int:
    """Run ``exoctrl report``: assess the recordings and write the figures (``exoctrl.gait.figures``).

    Returns 2 when nothing could be assessed or some file failed to read, else 0.
    """
    from exoctrl.commands.assess import evaluate
    from exoctrl.gait import figures
    from exoctrl.gait.training import ScoreRule

    reference, loaded, arrays, results, _ = evaluate(args)
    if not results:
        return 2
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    written = figures.cyclograms(results, arrays, reference, out)
    written.append(figures.apd_bars(results, out))
    written += figures.movement_analysis_profiles(results, out, ScoreRule.of(reference).gps_threshold)
    written += figures.normative_curves(results, out)
    speed = figures.apd_speed(results, out)
    notes = []
    if speed is None:
        notes.append("apd_speed.png not written: the groups carry no speed or cadence (or fewer than 3 groups)")
    else:
        written.append(speed)
    if args.json:
        print(dumps_json({"written": [str(p) for p in written], "notes": notes}))
    else:
        print("\n".join([f"wrote {p}" for p in written] + notes))
    return 2 if loaded.failures else 0
