"""``exoctrl tune``: search correction gains over a simulated cohort, as a resumable Optuna study.

See ``sim.tune`` and ``sim.study``.
"""

from __future__ import annotations

import argparse
import sys

from exoctrl.fileio import dumps_json

HELP = (
    "Search correction gains over simulated patients (grid, random, tpe, cmaes): table, Pareto plot, "
    "recommended scenario; a resumable study, on local processes or Ray"
)


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``exoctrl tune``: tune file, output folder, backend, workers, storage."""
    parser.add_argument(
        "--config",
        help="tune TOML file (see examples/tune.toml); default: a 6-point grid on S6, ankle mass and healthy",
    )
    parser.add_argument(
        "-o",
        "--output",
        default="exoctrl-tune",
        help="folder for study.db (the default storage), tune.csv, runs.csv, pareto.png, "
        "importance.png, recommended.toml",
    )
    parser.add_argument(
        "--storage",
        help="study database URL (default: sqlite:///OUTPUT/study.db; a "
        "postgresql:// or mysql:// URL for a study shared between machines)",
    )
    parser.add_argument("--backend", default="local", help="local (worker processes, default) or ray")
    parser.add_argument(
        "--workers",
        "--processes",
        dest="workers",
        type=int,
        help="runs at a time (default: the file's processes, else all cores; ray joined to a cluster: its CPUs)",
    )
    parser.add_argument(
        "--address",
        help="with --backend ray: auto or HOST:PORT of a running Ray cluster (default: start one on 127.0.0.1)",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    """Run ``exoctrl tune`` and print its table (or JSON object).

    Returns 130 when interrupted (the finished trials stay in the study, the same command continues it),
    else 0.
    """
    from exoctrl.errors import InputError
    from exoctrl.sim.tune import format_table, load_tune_config, sweep

    if args.workers is not None and args.workers < 1:
        raise InputError(f"--workers {args.workers}: must be >= 1")
    config = load_tune_config(args.config)
    try:
        result = sweep(
            config,
            args.output,
            backend=args.backend,
            workers=args.workers,
            address=args.address,
            storage=args.storage,
            quiet=args.json,
        )
    except KeyboardInterrupt:
        print(
            "exoctrl tune: interrupted; the finished trials are kept in the study, the same command continues it",
            file=sys.stderr,
        )
        return 130
    print(dumps_json(result) if args.json else format_table(result))
    return 0
