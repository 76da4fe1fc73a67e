"""``exoctrl replay LOG``: re-read a CAN log, decode every frame and re-run the safety checks offline."""

from __future__ import annotations

import argparse
import json

from exoctrl.fileio import dumps_json

HELP = "Replay a CAN log (.asc/.blf): decode every frame, re-run the checks, print a summary"


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``exoctrl replay``: the log, a ``[can]`` configuration, the watchdog timeout (s)."""
    parser.add_argument("log", help="CAN log written by exoctrl (python-can .asc or .blf)")
    parser.add_argument("--config", help="TOML file with a [can] table (node ids, protocols); default: built-in")
    parser.add_argument(
        "--watchdog-timeout",
        type=float,
        default=0.010,
        metavar="S",
        help="the drives' watchdog timeout for the offline watchdog audit (default 0.010 s)",
    )
    parser.add_argument(
        "--controller",
        choices=("none", "nullspace", "template", "path"),
        help="also re-run this controller on the logged feedback (phase from the hip phase "
        "portrait: the log has no foot switches)",
    )
    parser.add_argument("--reference", default="default", help="reference policy for --controller nullspace")
    parser.add_argument("--metrics", help="metrics.json of the simulate run: the patient's constraints and gains")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    """Run ``exoctrl replay``: decode and re-check every frame of the log, print the summary, return 0."""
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
    rerun = _controller_replay(args) if args.controller else None
    summary = replay_log(args.log, config, on_frame=rerun, watchdog_timeout=args.watchdog_timeout)
    if rerun is not None:
        summary["controller"] = {"kind": args.controller, **rerun.summary()}
    print(dumps_json(summary, indent=2, default=str) if args.json else format_summary(summary))
    if rerun is not None and not args.json:
        c = summary["controller"]
        print(
            f"controller {args.controller} re-run on {c['ticks']} ticks: set-point RMS difference to the log "
            f"{c['setpoint_rms_difference']:.4f} rad/s, correction RMS {c['correction_rms']:.4f} rad/s"
        )
    return 0


def _controller_replay(args: argparse.Namespace):
    from pathlib import Path

    import numpy as np

    from exoctrl.control.config import AssistConfig
    from exoctrl.control.constraints import PhaseConstraints
    from exoctrl.control.phase import PhasePortraitEstimator
    from exoctrl.control.replay import ControllerReplay
    from exoctrl.errors import InputError
    from exoctrl.sim.closed_loop import build_controller, healthy_template
    from exoctrl.sim.rehab import load_reference

    reference = load_reference(args.reference)
    gains, constraints = {}, None
    if args.metrics:
        try:
            metrics = json.loads(Path(args.metrics).read_text())
            gains = metrics["scenario"]["gains"]
            constraints = PhaseConstraints(np.asarray(metrics["constraints"]["rows"]))
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise InputError(f"{args.metrics}: not a metrics.json of exoctrl simulate ({exc})") from None
    elif args.controller == "nullspace":
        raise InputError("--controller nullspace needs --metrics (the patient's calibrated constraints)")
    estimator = PhasePortraitEstimator.from_template(healthy_template()[:, 0], boundaries=reference.phase_boundaries)
    controller = build_controller(
        args.controller,
        AssistConfig.from_mapping(gains),
        reference=reference,
        constraints=constraints,
        estimator=estimator,
    )
    return ControllerReplay(controller)
