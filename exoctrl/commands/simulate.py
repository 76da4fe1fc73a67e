"""``exoctrl simulate``: a closed-loop assist-as-needed run through the CAN bus (see ``sim.rehab``)."""

from __future__ import annotations

import argparse
import sys

from exoctrl.fileio import dumps_json

HELP = "Simulate a patient walking in the exoskeleton, unassisted then assisted, over the virtual CAN bus"


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``exoctrl simulate``: scenario file and the flags that override it."""
    parser.add_argument("--config", help="scenario TOML file (see README: Scenario files)")
    parser.add_argument("-o", "--output", default="exoctrl-run", help="folder for metrics.json, can.asc, figures")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--patient", help="subject S1..S7")
    parser.add_argument("--pathology", help="NAME[:SEVERITY], e.g. ankle-mass:0.5, or none")
    parser.add_argument("--controller", help="nullspace, path, template or none")
    parser.add_argument("--duration", type=float, help="seconds per walk")
    parser.add_argument("--cadence", type=float, help="steps/min")
    parser.add_argument("--seed", type=int)
    parser.add_argument(
        "--inject",
        action="append",
        default=[],
        metavar="FAULT",
        help="bus-silence@T[:DURATION], drop:PROB, late:MS, garbage:FRAMES_PER_S, sensor-nan@T, "
        "stuck-sensor@T (repeatable)",
    )
    parser.add_argument(
        "--reference",
        help="reference policy file (default: the one shipped with exoctrl), or sound-side: learnt from the "
        "patient's right leg in the unassisted walk",
    )
    parser.add_argument(
        "--band",
        help="where the deadband comes from: calibration (default: the right, sound leg's own error in the "
        "unassisted walk) or learnt (the reference file's)",
    )
    parser.add_argument(
        "--sessions",
        type=int,
        help="rehab over N sessions with patient adaptation (neural impairments: stiff-knee, weakness, spasticity)",
    )
    parser.add_argument("--learning-rate", type=float, default=0.5, help="patient adaptation per session (0..1)")
    parser.add_argument("--forgetting", type=float, default=0.1, help="pull back to the initial impairment (0..1)")
    parser.add_argument(
        "--calibration",
        choices=("kinematic", "algorithm2", "simulator-model"),
        default="kinematic",
        help="how the patient's per-phase constraints are estimated from the unassisted walk "
        "(kinematic: the nominal leg model; simulator-model: the simulator's exact one, "
        "for comparison only)",
    )


def scenario_from_args(args: argparse.Namespace):
    """Build the scenario of a command line: the file, then the flags, validated together."""
    from exoctrl.errors import InputError
    from exoctrl.sim.anthropometry import SUBJECTS
    from exoctrl.sim.pathology import PATHOLOGIES
    from exoctrl.sim.scenario import read_scenario_file, scenario_from_dict

    data: dict = read_scenario_file(args.config) if args.config else {}
    source = args.config or "command line"
    section = lambda name: data.setdefault(name, {}) if isinstance(data.get(name, {}), dict) else {}  # noqa: E731
    if args.patient:
        section("patient")["subject"] = args.patient
    if args.pathology:
        name, _, severity = args.pathology.partition(":")
        section("patient")["pathology"] = name
        if severity:
            try:
                section("patient")["severity"] = float(severity)
            except ValueError:
                raise InputError(f"--pathology {args.pathology!r}: severity is not a number") from None
    if args.controller:
        section("controller")["kind"] = args.controller
    if args.duration is not None:
        data["duration"] = args.duration
    if args.cadence is not None:
        section("treadmill")["cadence"] = args.cadence
    if args.seed is not None:
        data["seed"] = args.seed
    if args.inject:
        data["faults"] = list(data.get("faults", [])) + list(args.inject)
    if args.reference:
        section("reference")["path"] = args.reference
    if getattr(args, "band", None):
        section("reference")["band"] = args.band
    return scenario_from_dict(data, source=source, subjects=tuple(SUBJECTS), pathologies=PATHOLOGIES)


def run(args: argparse.Namespace) -> int:
    """Run ``exoctrl simulate``: the walk unassisted then assisted (or ``--sessions``), and print the report.

    Returns 130 when interrupted, else 0.
    """
    from exoctrl.progress import progress_reporter
    from exoctrl.sim.rehab import load_reference, run_rehab, run_sessions

    scenario = scenario_from_args(args)
    reference = load_reference(scenario.reference)
    if args.sessions is not None:
        result = run_sessions(
            scenario,
            reference,
            args.sessions,
            learning_rate=args.learning_rate,
            forgetting=args.forgetting,
            out_dir=args.output,
            calibration=args.calibration,
            progress=progress_reporter(quiet=args.json),
        )
        print(dumps_json(result, default=str) if args.json else format_sessions(result))
        return 130 if result["interrupted"] else 0
    report = run_rehab(
        scenario,
        reference,
        out_dir=args.output,
        calibration=args.calibration,
        progress=progress_reporter(quiet=args.json),
    )
    if args.json:
        print(dumps_json(report, default=str))
    else:
        print(format_report(report))
    if report["interrupted"]:
        print(f"exoctrl simulate: interrupted; what ran is written to {args.output}", file=sys.stderr)
        return 130
    return 0


def format_report(report: dict) -> str:
    """Format the comparison table: unassisted vs assisted, with changes."""
    un, a, ch = report["unassisted"], report["summary"], report["changes"]
    rows = [
        ("GPS own (deg)", "gps_own", "{:.2f}", "%"),
        ("GPS normative (deg)", "gps_normative", "{:.2f}", "%"),
        ("APD vs reference", "apd", "{:.4f}", "%"),
        ("cadence (steps/min)", "cadence", "{:.1f}", "%"),
        ("step length (m)", "step_length", "{:.3f}", "%"),
        ("hip ROM (deg)", "hip_rom", "{:.1f}", "%"),
        ("knee ROM (deg)", "knee_rom", "{:.1f}", "%"),
        ("swing touch-downs", "swing_touchdowns", "{:d}", ""),
        ("step length SI (%)", "step_length_symmetry", "{:+.1f}", " pt"),
        ("swing time SI (%)", "swing_time_symmetry", "{:+.1f}", " pt"),
    ]
    lines = [f"{'':22} {'unassisted':>11} {a['controller']:>11} {'change':>8}"]
    show = lambda fmt, v: "-" if v is None else fmt.format(v)  # noqa: E731
    for label, key, fmt, unit in rows:
        c = ch.get(key)
        change = f"{c:+.1f}{unit}" if isinstance(c, float) and c == c else ""
        lines.append(f"{label:22} {show(fmt, un.get(key)):>11} {show(fmt, a.get(key)):>11} {change:>8}")
    lines.append(f"{'exo torque RMS (N m)':22} {un['torque_rms']:>11.2f} {a['torque_rms']:>11.2f}")
    by_joint = a.get("torque_rms_by_joint") or {}
    if by_joint:
        lines.append(f"{'  per joint (N m)':22} " + " ".join(f"{j} {v:.2f}" for j, v in by_joint.items()))
    lines.append(f"{'exo torque peak (N m)':22} {un['torque_peak']:>11.2f} {a['torque_peak']:>11.2f}")
    lines.append(
        f"{'torque saturation':22} {un.get('torque_saturation', 0):>11.2%} {a.get('torque_saturation', 0):>11.2%}"
    )
    lines.append(
        f"limit hits {a['limit_hits']} {a['limit_hits_by_kind']} (before clamping; worst drive torque demand "
        f"{a.get('torque_demand_excess_max', 0):.3f} N m over its limit), QP failures {a['qp_failures']} "
        f"(rate widened at {a.get('qp_rate_relaxed', 0)} phase changes, largest jump "
        f"{a.get('qp_max_rate_jump', 0):.2f} rad/s), "
        "watchdog events "
        f"{a['watchdog_events']} (silences {a['silences_safe']}/{a['silences_injected']} safe, max latency "
        f"{a['watchdog_latency_ms']} ms), frames rejected {a['frames_rejected']}, "
        f"real-time factor {a['realtime_factor']:.1f}x"
    )
    for name, path in sorted(report["outputs"].items()):
        lines.append(f"{name}: {path}")
    return "\n".join(lines)


def format_sessions(result: dict) -> str:
    """Format one row per rehabilitation session: severity, GPS (deg) and APD unassisted and assisted, torque."""
    lines = [
        f"{'session':>7} {'severity':>8} {'GPS own unassisted':>19} {'GPS own assisted':>17} "
        f"{'APD unassisted':>15} {'APD assisted':>13} {'torque RMS':>11}"
    ]
    f = lambda v, fmt: "-" if v is None else fmt.format(v)  # noqa: E731
    for r in result["sessions"]:
        lines.append(
            f"{r['session']:>7} {r['severity']:>8.3f} {f(r['gps_own_unassisted'], '{:.2f}'):>19} "
            f"{f(r['gps_own_assisted'], '{:.2f}'):>17} {r['apd_unassisted']:>15.4f} "
            f"{r['apd_assisted']:>13.4f} "
            f"{r['torque_rms']:>11.2f}"
        )
    return "\n".join(lines)
