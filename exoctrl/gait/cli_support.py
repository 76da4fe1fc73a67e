"""Command-line options shared by ``exoctrl learn``, ``assess`` and ``report``: what to read and how to cut it.

Bad files are reported as one line each on stderr (``exoctrl CMD: error: FILE: ...``) while the other files are
still processed; ``--strict`` stops at the first. The caller exits 2 when anything failed.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import warnings
from collections.abc import Iterator
from typing import TYPE_CHECKING

from exoctrl.control.phase import check_phase_boundaries
from exoctrl.errors import InputError
from exoctrl.gait.phases import DEFAULT_PHASES

if TYPE_CHECKING:  # the readers and filters load scipy: only when a command runs
    from exoctrl.gait.pipeline import LoadResult
    from exoctrl.gait.preprocess import PreprocessConfig
    from exoctrl.gait.readers import ReadOptions


def add_data_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the DATA arguments and the reading options shared by ``learn``, ``assess`` and ``report``.

    Parameters
    ----------
    parser : argparse.ArgumentParser
    """
    parser.add_argument(
        "data",
        nargs="+",
        metavar="DATA",
        help="gait files (.csv long format or NONAN, .mot/.sto, .c3d, .gcd, .json) or folders",
    )
    parser.add_argument("--units", default="deg", help="angle units of long-format CSV files: deg (default) or rad")
    parser.add_argument(
        "--knee",
        default="auto",
        help="knee sign of OpenSim files: auto (median knee angle made positive; default), "
        "positive (Rajagopal) or negative (Gait23xx)",
    )
    parser.add_argument(
        "--events", metavar="CSV", help="events table file,side,event,time_s for .mot files without a sibling .c3d"
    )
    parser.add_argument(
        "--stride-time",
        type=float,
        metavar="S",
        help="stride time (s) for cycle-normalised curves without cadence, and to close the cycle "
        "of a leg with a single heel strike",
    )
    parser.add_argument(
        "--cutoff",
        type=float,
        default=6.0,
        metavar="HZ",
        help="low-pass cut-off in Hz (zero-lag Butterworth; 0 = no filter; default 6)",
    )
    parser.add_argument(
        "--partial-cycles",
        action="store_true",
        help="keep samples before the first / after the last heel strike, phase extrapolated by "
        "one stride (short IK windows)",
    )
    parser.add_argument("--samples-per-cycle", type=int, metavar="N", help="resample each cycle to N samples")
    parser.add_argument(
        "--side",
        default="both",
        help="legs to use: both (default), left or right; e.g. learn one person's sound leg with --side right, then "
        "assess the other with --side left",
    )
    parser.add_argument("--strict", action="store_true", help="stop at the first bad file")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def parse_phases(text: str) -> tuple[float, ...]:
    """Phase boundaries from a ``--phases`` text such as ``"0,0.5,0.73"``, checked by ``check_phase_boundaries``.

    Text that is not comma-separated numbers, or invalid boundaries, is an ``InputError``.
    """
    try:
        values = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise InputError(f"--phases {text!r}: expected comma-separated fractions such as 0,0.5,0.73") from None
    try:
        return check_phase_boundaries(values)
    except InputError as exc:  # name the option the user typed, not the parameter
        raise InputError(f"--phases {text!r}: {str(exc).partition(': ')[2]}") from None


def read_options(args: argparse.Namespace) -> ReadOptions:
    """Build the reader options from parsed arguments.

    Parameters
    ----------
    args : argparse.Namespace
        From a parser with :func:`add_data_arguments`.

    Returns
    -------
    ReadOptions

    Raises
    ------
    InputError
        For unknown ``--units`` or ``--knee`` or a non-positive ``--stride-time``.
    """
    from exoctrl.gait.readers import ReadOptions

    if args.units not in ("deg", "rad"):
        raise InputError(f"--units {args.units!r}: unknown units (use deg or rad)")
    if args.knee not in ("auto", "positive", "negative"):
        raise InputError(f"--knee {args.knee!r}: use auto, positive or negative")
    if args.stride_time is not None and not args.stride_time > 0:
        raise InputError(f"--stride-time {args.stride_time}: must be positive")
    return ReadOptions(units=args.units, knee=args.knee, stride_time=args.stride_time, events=args.events)


def preprocess_config(args: argparse.Namespace, phases: tuple[float, ...] = DEFAULT_PHASES) -> PreprocessConfig:
    """Build the preprocessing configuration from parsed arguments.

    Parameters
    ----------
    args : argparse.Namespace
        From a parser with :func:`add_data_arguments`.
    phases : tuple of float, default DEFAULT_PHASES
        Phase boundaries.

    Returns
    -------
    PreprocessConfig

    Raises
    ------
    InputError
        For ``--samples-per-cycle`` below 4, a negative ``--cutoff`` or an unknown ``--side``.
    """
    from exoctrl.gait.preprocess import PreprocessConfig

    sides = {"both": ("left", "right"), "left": ("left",), "right": ("right",)}
    if args.side not in sides:
        raise InputError(f"--side {args.side!r}: use both, left or right")
    if args.samples_per_cycle is not None and args.samples_per_cycle < 4:
        raise InputError(f"--samples-per-cycle {args.samples_per_cycle}: need at least 4")
    if args.cutoff < 0:
        raise InputError(f"--cutoff {args.cutoff}: must be >= 0")
    return PreprocessConfig(
        cutoff_hz=args.cutoff,
        phase_boundaries=phases,
        partial_cycles=args.partial_cycles,
        samples_per_cycle=args.samples_per_cycle,
        stride_time=args.stride_time,
        sides=sides[args.side],
    )


def load_from_args(args: argparse.Namespace, phases: tuple[float, ...] = DEFAULT_PHASES) -> LoadResult:
    """Read and prepare every DATA file of parsed arguments; each failure is printed as one line at once.

    Parameters
    ----------
    args : argparse.Namespace
        From a parser with :func:`add_data_arguments` (and ``command``).
    phases : tuple of float, default DEFAULT_PHASES
        Phase boundaries.

    Returns
    -------
    LoadResult
        When everything failed it has no trials, and the caller exits 2 (the lines are out already: no extra
        summary line).

    Raises
    ------
    InputError
        When nothing is usable and nothing failed (e.g. an empty folder).
    """
    from exoctrl.gait.pipeline import load_trials

    options, config = read_options(args), preprocess_config(args, phases)

    def report(message: str) -> None:
        print(f"exoctrl {args.command}: error: {message}", file=sys.stderr)

    result = load_trials(args.data, options, config, strict=args.strict, quiet=args.json, on_failure=report)
    if not result.prepared and not result.failures:
        raise InputError(f"no gait file found in {', '.join(map(str, args.data))}")
    return result


@contextlib.contextmanager
def warnings_as_lines(command: str) -> Iterator[list[str]]:
    """Print the Python warnings raised inside as one line each.

    E.g. a subset whose nullspace component is not identifiable: one ``exoctrl CMD: warning: ...`` line each on
    stderr, duplicates dropped.

    Parameters
    ----------
    command : str
        The command's name, for the lines.

    Yields
    ------
    list of str
        The messages (filled when the block ends).
    """
    messages: list[str] = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            yield messages
        finally:
            for w in caught:
                text = " ".join(str(w.message).split())
                if text not in messages:
                    messages.append(text)
                    print(f"exoctrl {command}: warning: {text}", file=sys.stderr)
