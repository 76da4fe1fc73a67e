"""``exoctrl learn DATA... -o reference.exo``: Algorithm 1 (seed paper) over subjects x phases of healthy gait."""

from __future__ import annotations

import argparse
import time

from exoctrl.fileio import dumps_json

HELP = "Learn a reference nullspace policy from healthy gait recordings (Algorithm 1)"


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``exoctrl learn``: what to read, the output file, phases, RBFs and constraints."""
    from exoctrl.gait.cli_support import add_data_arguments

    add_data_arguments(parser)
    parser.add_argument("-o", "--output", required=True, help="reference policy file to write (atomically)")
    parser.add_argument("--phases", default="0,0.5,0.73", help="phase boundaries, fractions of the cycle")
    parser.add_argument("--n-basis", default="auto", help="RBFs per model: auto (held-out choice) or a number")
    parser.add_argument("--seed", type=int, default=0, help="random seed (k-means centres, restarts)")
    parser.add_argument(
        "--condition", metavar="LABEL", help="learn only from trials with this condition label (e.g. normal)"
    )
    add_constraints_argument(parser, "kinematic")
    parser.add_argument(
        "--actions",
        default="phase",
        choices=("phase", "velocity"),
        help="learning actions: phase (default: dx/d(cycle) = velocity x stride time, so cadence "
        "does not scale them) or velocity (rad/s, the paper's; needed by the controller)",
    )
    parser.add_argument(
        "--policy",
        default="pooled",
        choices=("pooled", "per-phase"),
        help="Step 2: pooled (default, Eq. 7: one pi_ref(x) from every phase) or per-phase (one pi_k(x) per "
        "phase k, so that terminal swing and loading response, which meet on the hip-knee plane, are not averaged)",
    )
    parser.add_argument(
        "--score-rule",
        default="combined",
        help="abnormality score (exoctrl.gait.training.RULES): combined (default), geometric, "
        "geometric-shape, max, apd, gps, gps-shape",
    )


def add_constraints_argument(parser: argparse.ArgumentParser, default: str | None) -> None:
    """Add ``--constraints {learned,kinematic,auto}``, shared by ``exoctrl learn``, ``assess`` and ``report``.

    Parameters
    ----------
    parser : argparse.ArgumentParser
    default : str or None
        The option's default; None lets the command choose (``assess``: the reference's own).
    """
    parser.add_argument(
        "--constraints",
        default=default,
        choices=("learned", "kinematic", "auto"),
        help="where each phase's constraint comes from: learned (the paper's Step 1 + Eq. 8), "
        "kinematic (the leg's ankle Jacobian) or auto (learned where identifiable); "
        + (f"default {default}" if default else "default: as the reference was learned"),
    )


def parse_n_basis(text: str) -> str | int:
    """Parse ``--n-basis``: ``"auto"`` (the held-out choice) or a positive number of RBFs.

    Raises
    ------
    InputError
        For anything else, naming the option.
    """
    from exoctrl.errors import InputError

    if text == "auto":
        return "auto"
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise InputError(f"--n-basis {text!r}: use auto or a positive integer")
    return value


def run(args: argparse.Namespace) -> int:
    """Run ``exoctrl learn``: Algorithm 1 on the recordings, then write the reference file atomically.

    Returns 2 when nothing could be learned or some file failed to read, else 0.
    """
    from exoctrl.errors import InputError
    from exoctrl.gait.cli_support import load_from_args, parse_phases, warnings_as_lines
    from exoctrl.gait.dataset import build_arrays
    from exoctrl.gait.training import RULES, learn_from_arrays, training_metadata

    start = time.perf_counter()
    phases = parse_phases(args.phases)
    n_basis = parse_n_basis(args.n_basis)
    if args.score_rule not in RULES:
        raise InputError(f"--score-rule {args.score_rule!r}: use one of {', '.join(RULES)}")
    loaded = load_from_args(args, phases)
    if args.condition is not None:
        loaded.prepared = [p for p in loaded.prepared if p.trial.condition == args.condition]
        if not loaded.prepared:
            raise InputError(f"--condition {args.condition!r}: no trial has this condition label")
    if not loaded.prepared:
        return 2
    arrays = build_arrays(loaded.prepared)
    metadata = training_metadata(args, loaded, arrays, phases)
    with warnings_as_lines(args.command) as warned:
        try:
            reference = learn_from_arrays(
                arrays,
                constraints=args.constraints,
                rule=args.score_rule,
                actions=args.actions,
                phases=phases,
                n_basis=n_basis,
                random_state=args.seed,
                metadata=metadata,
                policy=args.policy,
            )
        except ValueError as exc:
            raise InputError(f"learning failed: {exc}") from None
    calibration = reference.metadata
    reference.metadata["warnings"] = warned
    reference.save(args.output)
    summary = {
        "output": str(args.output),
        "subjects": arrays.subject_names,
        "trials": len(loaded.prepared),
        "cycles": arrays.n_cycles,
        "samples": arrays.n_samples,
        "samples_per_phase": arrays.samples_per_phase(len(phases)),
        "phase_boundaries": list(phases),
        "training_summary": reference.training_summary,
        "constraints": args.constraints,
        "apd_threshold": calibration["apd_threshold"],
        "gps_threshold": calibration["score"]["gps_threshold"],
        "score_rule": calibration["score"]["rule"],
        "files_failed": len(loaded.failures),
        "warnings": len(warned),
        "seconds": round(time.perf_counter() - start, 3),
    }
    if args.json:
        print(dumps_json(summary, default=float))
    else:
        print(format_summary(summary))
    return 2 if loaded.failures else 0


def format_summary(s: dict) -> str:
    """Format what ``exoctrl learn`` did (data read, samples per phase, thresholds) as lines of text."""
    names = ", ".join(s["subjects"][:8]) + (", ..." if len(s["subjects"]) > 8 else "")
    lines = [
        f"reference written to {s['output']}",
        f"subjects {len(s['subjects'])} ({names}), trials {s['trials']}, cycles {s['cycles']}, samples {s['samples']}",
        "samples per phase " + ", ".join(f"k={k}: {n}" for k, n in enumerate(s["samples_per_phase"])),
    ]
    ts = s["training_summary"] or {}
    groups = ts.get("groups", [])
    if groups:
        lines.append(
            f"  {'subject':<12} {'phase':>5} {'samples':>8} {'constraint':>10} {'n_basis':>8} "
            f"{'Eq.5 obj':>10} {'|u_ns - N pi_ref| rms':>22}  identifiable"
        )
        for g in groups:
            learned = g["n_basis"] is not None
            ident = (
                "-"
                if g["identifiable"] is None
                else "yes"
                if g["identifiable"]
                else "NO (left out of Step 2)"
                if g["constraints"] == "learned"
                else "NO (kinematic used)"
            )
            lines.append(
                f"  {str(g['subject']):<12} {g['phase']:>5} {g['n_samples']:>8} {g['constraints']:>10} "
                f"{g['n_basis'] if learned else '-':>8} "
                f"{format(g['eq5_objective'], '.3g') if learned else '-':>10} "
                f"{g['nullspace_error_rms']:>22.3g}  {ident}"
            )
    if "step2" in ts:
        lines.append(
            f"Step 2: {ts['step2'].get('n_basis')} RBFs, {ts['step2'].get('n_skipped')} samples with "
            f"|u_ns| ~ 0 skipped; Algorithm 1 {ts.get('seconds', float('nan')):.2f} s"
        )
    gps = "-" if s["gps_threshold"] is None else f"{s['gps_threshold']:.3g} deg"
    lines.append(
        f"constraints {s['constraints']}; score {s['score_rule']}: APD threshold {s['apd_threshold']:.4g}, "
        f"GPS threshold {gps} (leave-one-subject-out training values, see README)"
    )
    if s["files_failed"]:
        lines.append(f"{s['files_failed']} input(s) failed (listed above)")
    lines.append(f"time {s['seconds']:.2f} s")
    return "\n".join(lines)
