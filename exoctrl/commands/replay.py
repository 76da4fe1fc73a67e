"""``exoctrl replay LOG``: re-read a CAN log, decode every frame and re-run the safety checks offline."""

from __future__ import annotations

import argparse
import json

HELP = "Replay a CAN log (.asc/.blf): decode every frame, re-run the checks, print a summary"


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", help="CAN log written by exoctrl (python-can .asc or .blf)")
    parser.add_argument("--config", help="TOML file with a [can] table (node ids, protocols); default: built-in")
    parser.add_argument("--watchdog-timeout", type=float, default=0.010, metavar="S",
                        help="the drives' watchdog timeout for the offline watchdog audit (default 0.010 s)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    from exoctrl.can.config import can_config
    from exoctrl.can.replay import format_summary, replay_log

    config = None
    if args.config:
        import tomllib

        from exoctrl.errors import InputError

        with open(args.config, "rb") as fh:
            try:
                table = tomllib.load(fh)
            except tomllib.TOMLDecodeError as exc:
                raise InputError(f"{args.config}: not valid TOML: {exc}") from exc
        config = can_config(table.get("can"))
    if not args.watchdog_timeout > 0:
        from exoctrl.errors import InputError

        raise InputError(f"--watchdog-timeout: must be positive, got {args.watchdog_timeout}")
    summary = replay_log(args.log, config, watchdog_timeout=args.watchdog_timeout)
    print(json.dumps(summary, indent=2) if args.json else format_summary(summary))
    return 0
