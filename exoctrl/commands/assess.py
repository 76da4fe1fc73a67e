"""``exoctrl assess DATA... --reference reference.exo``: Algorithm 2 per subject (and condition / trial)."""

from __future__ import annotations

import argparse
import sys

from exoctrl.fileio import dumps_json

HELP = "Score gait recordings against a reference policy (Algorithm 2: APD, theta_k, baselines, verdict)"


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``exoctrl assess``: what to read, and the reference to score it against."""
    from exoctrl.gait.cli_support import add_data_arguments

    add_data_arguments(parser)
    add_reference_arguments(parser)


def add_reference_arguments(parser: argparse.ArgumentParser, group_default: str = "condition") -> None:
    """Add the options shared by ``exoctrl assess`` and ``exoctrl report``: reference, threshold, Step 1.

    Parameters
    ----------
    parser : argparse.ArgumentParser
    group_default : {"condition", "trial", "subject"}, default "condition"
        The default of ``--group-by``: what one assessed group is.
    """
    from exoctrl.commands.learn import add_constraints_argument

    parser.add_argument("--reference", required=True, help="reference policy written by `exoctrl learn`")
    parser.add_argument(
        "--threshold", type=float, help="score above which a group is abnormal (default: the reference's calibrated 1)"
    )
    parser.add_argument(
        "--normative",
        metavar="FILE",
        help="normative curves for GVS/GPS (.gcd or pyCGM2 .json; default: the reference's "
        "training subjects, speed-matched by cadence)",
    )
    add_constraints_argument(parser, None)
    parser.add_argument("--n-basis", default="auto", help="RBFs of the new subject's Step-1 models: auto or a number")
    parser.add_argument("--seed", type=int, default=0, help="random seed of the Step-1 fits")
    parser.add_argument(
        "--offsets",
        choices=("keep", "align"),
        default="keep",
        help="keep: score the angles as recorded; align: first move each recorded leg's angles by their static "
        "offset from the reference's training mean curve, for sensors whose offsets were not zeroed (IMU angles "
        "without a standing calibration); a constant posture offset is then not scored",
    )
    parser.add_argument(
        "--group-by",
        default=group_default,
        help=f"condition (subject x condition label), trial (subject x trial) or subject; default {group_default}",
    )


def evaluate(args: argparse.Namespace):
    """Load the reference and the data (cut with the reference's phases) and run Algorithm 2 per group."""
    from exoctrl.commands.learn import parse_n_basis
    from exoctrl.errors import InputError
    from exoctrl.gait.assessment import assess
    from exoctrl.gait.cli_support import load_from_args, warnings_as_lines
    from exoctrl.gait.dataset import build_arrays
    from exoctrl.gait.indices import read_normative
    from exoctrl.gait.training import ScoreRule
    from exoctrl.learning import ReferencePolicy

    n_basis = parse_n_basis(args.n_basis)
    reference = ReferencePolicy.load(args.reference)
    if reference.missing:
        print(
            f"exoctrl {args.command}: warning: {args.reference}: an older reference file without "
            f"{', '.join(reference.missing)}; APD only (relearn with `exoctrl learn` for the rest)",
            file=sys.stderr,
        )
    rule = ScoreRule.of(reference)
    threshold = args.threshold if args.threshold is not None else rule.threshold
    if threshold is None:
        raise InputError(
            f"{args.reference}: no calibrated threshold in the reference (key 'score' / "
            f"'apd_threshold'); pass --threshold"
        )
    if not threshold > 0:
        raise InputError(f"--threshold {threshold}: must be positive")
    if args.offsets == "align" and "state_curve" not in reference.training_summary:
        raise InputError(
            f"{args.reference}: --offsets align needs the reference's training mean curve, which a reference learnt "
            f"before exoctrl stored it lacks: learn it again"
        )
    normative = read_normative(args.normative) if args.normative else None
    constraints = args.constraints or ("learned" if reference.constraints == "learned" else reference.constraints)
    loaded = load_from_args(args, tuple(float(b) for b in reference.phase_boundaries))
    if not loaded.prepared:
        return reference, loaded, None, [], float(threshold)
    arrays = build_arrays(loaded.prepared)
    if len(reference.training_summary.get("subjects", ())) == 1 and args.threshold is None:
        # one person's reference (a sound leg): its threshold is that leg's own variability, in sample
        print(
            f"exoctrl {args.command}: warning: {args.reference}: learnt from one person: its threshold is that leg's "
            f"own in-sample variability, which a healthy other leg's natural asymmetry can exceed (README Findings, "
            f"\"One person's reference\"); compare the APD with the sound leg's own on another walk, not the verdict "
            f"alone",
            file=sys.stderr,
        )

    def report(message: str) -> None:
        loaded.failures.append(message)
        print(f"exoctrl {args.command}: error: {message}", file=sys.stderr)

    with warnings_as_lines(args.command):
        results = assess(
            arrays,
            reference,
            threshold=float(threshold),
            group_by=args.group_by,
            n_basis=n_basis,
            random_state=args.seed,
            quiet=args.json,
            constraints=constraints,
            normative=normative,
            on_error=None if args.strict else report,
            offsets=args.offsets,
        )
    return reference, loaded, arrays, results, float(threshold)


def run(args: argparse.Namespace) -> int:
    """Run ``exoctrl assess``: print each group's score, APD (Eq. 9), GPS, theta_k and verdict.

    Returns 2 when nothing could be assessed or some file failed to read, else 0.
    """
    _, loaded, _, results, threshold = evaluate(args)
    if not results:
        return 2
    if args.json:
        print(dumps_json({"offsets": args.offsets, "subjects": [r.to_json() for r in results]}))
    else:
        print(format_table(results, threshold))
    return 2 if loaded.failures else 0


def _num(value: float | None, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def format_table(results, threshold: float) -> str:
    """Format the assessed groups as the table ``exoctrl assess`` prints (GPS in deg, theta_k in deg)."""
    head = (
        f"{'subject':<12} {'condition':<14} {'score':>7} {'APD':>9} {'GPS':>6} {'out':>5} {'per phase':<22} "
        f"{'theta (deg)':<14} {'linear':>8} {'rbf':>8}  verdict"
    )
    lines = [head, "-" * len(head)]
    for r in results:
        per = " ".join(_num(v, ".3g") for v in r.apd_per_phase)
        theta = " ".join(_num(None if v is None else v * 180 / 3.141592653589793, ".0f") for v in r.theta)
        out = _num(None if r.out_of_support is None else 100 * r.out_of_support, ".0f")
        lines.append(
            f"{r.subject:<12} {str(r.condition or '-'):<14} {_num(r.score, '.3g'):>7} {r.apd:>9.4g} "
            f"{_num(r.gps, '.1f'):>6} {out:>4}% {per:<22} {theta:<14} "
            f"{r.baselines['linear']:>8.3g} {r.baselines['rbf']:>8.3g}  "
            f"{'ABNORMAL' if r.abnormal else 'normal'}"
        )
    lines.append(
        f"abnormal: score > {threshold:.4g}; GPS in deg; out = % of states outside the reference's training support"
    )
    return "\n".join(lines)
