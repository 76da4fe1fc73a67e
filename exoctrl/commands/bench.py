"""``exoctrl bench NAME [--json]``: run one benchmark and print its table or one JSON object."""

from __future__ import annotations

import argparse

from exoctrl import bench
from exoctrl.fileio import dumps_json

HELP = "Measure speed and accuracy (benchmarks print tables; --json prints one object)"


def configure(parser: argparse.ArgumentParser) -> None:
    """Add one subcommand per benchmark of ``exoctrl.bench``, each with ``--json`` and its own options."""
    sub = parser.add_subparsers(dest="bench_name", metavar="NAME", required=True)
    for name in sorted(bench.available()):
        module = bench.load(name)
        bp = sub.add_parser(name, help=module.HELP, description=module.HELP)
        bp.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
        module.configure(bp)


def run(args: argparse.Namespace) -> int:
    """Run the chosen benchmark and print its table (or its JSON object with ``--json``); return 0."""
    module = bench.load(args.bench_name)
    result = module.run(args)
    print(dumps_json(result, indent=2) if args.json else module.format_table(result))
    return 0
