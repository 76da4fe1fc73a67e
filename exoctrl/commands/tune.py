"""``exoctrl tune``: sweep correction gains over a simulated cohort, resumably (see ``sim.tune``)."""

from __future__ import annotations

import argparse
import json
import sys

HELP = "Sweep correction gains over simulated patients: table, Pareto plot, recommended scenario (resumable)"


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", help="tune TOML file (see examples/tune.toml); default: a 6-point sweep on S6")
    parser.add_argument("-o", "--output", default="exoctrl-tune",
                        help="folder for results.jsonl (resumed when present), tune.csv, runs.csv, pareto.png, "
                             "recommended.toml")
    parser.add_argument("--processes", type=int, help="worker processes (default: the file's, else all cores)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    from exoctrl.errors import InputError
    from pathlib import Path

    from sim.tune import RESULTS, format_table, load_tune_config, read_results, sweep

    if args.processes is not None and args.processes < 1:
        raise InputError(f"--processes {args.processes}: must be >= 1")
    config = load_tune_config(args.config)
    try:
        result = sweep(config, args.output, processes=args.processes, quiet=args.json)
    except KeyboardInterrupt:
        kept = len(read_results(Path(args.output) / RESULTS))
        print(f"exoctrl tune: interrupted; {kept} finished run(s) kept in {Path(args.output) / RESULTS}, "
              "the same command continues the sweep", file=sys.stderr)
        return 130
    if args.json:
        print(json.dumps(result))
    else:
        print(format_table(result))
    return 0
