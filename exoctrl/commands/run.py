"""``exoctrl run``: the controller as it runs on the exoskeleton's computer, on any python-can bus.

It runs ``exoctrl.host.DeviceHost`` at 1 kHz in wall-clock time. See the README section "On the device".
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from exoctrl.fileio import dumps_json

HELP = "Run the controller in real time against the drives on a CAN bus (the device host process)"

CALIBRATION_FORMAT = "exoctrl-calibration-1"
CLEAN_STOPS = ("duration", "SIGINT", "SIGTERM")


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``exoctrl run``: bus, scenario, controller, calibration, log, priority, ``--json``."""
    from exoctrl.commands.patient import add_realtime_priority

    parser.add_argument(
        "--bus",
        help="INTERFACE[:CHANNEL] (any python-can interface: socketcan:can0, "
        "pcan:PCAN_USBBUS1, "
        "remote:ws://127.0.0.1:54701/, ...; the channel is everything after the first colon), "
        "or a [bus] table in --config",
    )
    parser.add_argument("--config", help="scenario TOML file: its [controller] section (kind and gains) and [bus]")
    parser.add_argument("--reference", help="reference policy file (default: the one shipped with exoctrl)")
    parser.add_argument("--controller", help="nullspace, path, template or none")
    parser.add_argument(
        "--band", help="deadband from the calibration walk's sound (right) leg (calibration, default) or learnt"
    )
    parser.add_argument("--patient", help="subject S1..S7: the nominal leg model for the calibration")
    parser.add_argument("--cadence", type=float, help="steps/min (the template controller's timing)")
    parser.add_argument("--duration", type=float, help="seconds (default: until SIGINT / SIGTERM)")
    parser.add_argument(
        "--calibration",
        type=float,
        metavar="S",
        help="seconds of unassisted walk first, to calibrate the patient's N_k (nullspace)",
    )
    parser.add_argument("--calibration-file", help="load a saved calibration instead of walking for it")
    parser.add_argument(
        "--save-calibration",
        default="exoctrl-calibration.json",
        help="where a new calibration is saved (default: %(default)s)",
    )
    parser.add_argument("--log", help="CAN log of every frame (.asc or .blf)")
    parser.add_argument("--dbc", help="CAN database (default: robots/hipknee_exo/exoctrl.dbc)")
    parser.add_argument("--no-fd", action="store_true", help="classical CAN frames instead of CAN FD")
    parser.add_argument("--wait", type=float, default=10.0, help="seconds to wait for every drive's heartbeat")
    parser.add_argument(
        "--stale-stop", type=float, default=0.5, help="stop when any drive's feedback is older than this (s)"
    )
    parser.add_argument("--spin", type=float, default=0.0, help="busy-wait the last SPIN s before each tick")
    add_realtime_priority(parser)
    parser.add_argument("--quiet", action="store_true", help="no status line")
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON object at exit")


def _scenario(args: argparse.Namespace):
    from exoctrl.commands.simulate import scenario_from_args

    ns = argparse.Namespace(
        config=args.config,
        patient=args.patient,
        pathology=None,
        controller=args.controller,
        duration=None,
        cadence=args.cadence,
        seed=None,
        inject=[],
        reference=args.reference,
        band=args.band,
    )
    return scenario_from_args(ns)


def walk_reference_key(scenario) -> str | None:
    """Return the calibration file's key of the reference completed in the walk (``sim.rehab.calibrated_reference``).

    ``sound_side_reference``: learnt from the right leg; ``band_reference``: the reference with the sound leg's
    deadband; None when the reference file is used as it is.
    """
    from exoctrl.sim.rehab import SOUND_SIDE, uses_calibration_walk

    if not uses_calibration_walk(scenario):
        return None
    return "sound_side_reference" if scenario.reference == SOUND_SIDE else "band_reference"


def load_calibration(path: str, scenario, reference, digest: str):
    """Load a calibration saved by ``exoctrl run --calibration``: N_k, and the reference completed in its walk.

    Returns
    -------
    (constraints, reference or None)

    Raises
    ------
    InputError
        For another format, subject, reference (by ``digest``) or phase boundaries, malformed rows, or a reference
        file completed in the walk (:func:`walk_reference_key`) that is missing or not the one the calibration saved
        (by its SHA-256).
    """
    import hashlib

    import numpy as np

    from exoctrl.control.constraints import LegChainConstraints, PhaseConstraints
    from exoctrl.errors import InputError
    from exoctrl.kinematics import LegChain
    from exoctrl.learning import ReferencePolicy

    try:
        data = json.loads(Path(path).read_text())
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not a calibration file ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != CALIBRATION_FORMAT:
        raise InputError(f"{path}: not an exoctrl calibration file (format {CALIBRATION_FORMAT})")
    if data.get("subject") != scenario.subject:
        raise InputError(f"{path}: calibration is for subject {data.get('subject')!r}, not {scenario.subject!r}")
    if data.get("reference_sha256") != digest:
        raise InputError(f"{path}: calibration was made with another reference policy ({data.get('reference')!r})")
    if tuple(data.get("boundaries", ())) != tuple(reference.phase_boundaries):
        raise InputError(f"{path}: phase boundaries {data.get('boundaries')} differ from the reference's")
    learnt = None
    key = walk_reference_key(scenario)
    if key is not None:
        saved = data.get(key) or {}
        ref_path = Path(path).parent / str(saved.get("file", ""))
        if not saved.get("file") or not ref_path.is_file():
            raise InputError(
                f"{path}: {key}: the reference completed in the walk is missing ({ref_path}); calibrate again"
                + ("" if key == "sound_side_reference" else ', or set [reference] band = "learnt"')
            )
        if hashlib.sha256(ref_path.read_bytes()).hexdigest() != saved.get("sha256"):
            raise InputError(f"{path}: {key}: {ref_path} is not the file this calibration saved")
        learnt = ReferencePolicy.load(ref_path)
    try:
        if "leg_chains" in data:  # the kinematic calibration: rows of the current state, from these chains
            chains = [LegChain(c["thigh_length"], c["shank_length"], c["pelvic_tilt"]) for c in data["leg_chains"]]
            model = LegChainConstraints(chains)
            model.rows_ = np.asarray(data["rows"], dtype=float)
            return model, learnt
        return PhaseConstraints(data["rows"]), learnt
    except (KeyError, ValueError, TypeError) as exc:
        raise InputError(f"{path}: rows or leg_chains: {exc}") from None


def calibration_worker():
    """Start the process that completes the reference from the calibration walk; call before the 1 kHz loop starts.

    Algorithm 1 (sound side) and the band's replay of the walk take seconds of Python: in the host's thread they would
    hold the interpreter lock against the loop, which keeps the walk going unassisted meanwhile. Starting a process
    holds that lock for milliseconds, so it is started (and waited for) before the loop; it runs at a lower priority
    (nice +10), so that on a machine with few cores its work does not take CPU from the loop and the drives, whose
    watchdogs would trip (measured: 4 trips at the end of a 30 s calibration walk with a process started then).
    """
    import multiprocessing
    import os
    from concurrent.futures import ProcessPoolExecutor

    spawn = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(max_workers=1, mp_context=spawn, initializer=os.nice, initargs=(10,))
    pool.submit(int).result()  # the process runs from now on
    return pool


def calibrated_reference_apart(pool, reference, trace, scenario, constraints):
    """Complete the reference from a calibration walk (``sim.rehab.calibrated_reference``) in ``pool``'s process.

    Only what it reads of the walk (time, q, qd, contact) is sent: the rest of the trace would be pickled under the
    interpreter lock for nothing.
    """
    from types import SimpleNamespace

    from exoctrl.sim.rehab import calibrated_reference

    walk = SimpleNamespace(time=trace.time, q=trace.q, qd=trace.qd, contact=trace.contact)
    return pool.submit(calibrated_reference, reference, walk, scenario, constraints).result()


def run(args: argparse.Namespace) -> int:
    """Run ``exoctrl run``: wait for the drives' heartbeats, then the host loop (:meth:`DeviceHost.run`).

    With ``--calibration S`` the first S seconds are an unassisted walk from which the patient's constraint
    rows are calibrated, saved to ``--save-calibration`` and used by the assisting controller; with
    ``--calibration-file`` saved rows are used from the start. The bus and the log are closed on every exit.

    Returns
    -------
    int
        0 when stopped by the duration, SIGINT or SIGTERM; 1 for any other stop (E-stop, bus error, stale
        feedback, failed calibration), which is reported on stderr.
    """
    from exoctrl.can.config import can_config
    from exoctrl.can.messages import MessageSet, default_message_set, velocity_tolerance
    from exoctrl.can.transport import BusLog, open_bus
    from exoctrl.commands.patient import _shutdown, bus_config
    from exoctrl.control.config import AssistConfig
    from exoctrl.control.loop import check_priority
    from exoctrl.errors import InputError
    from exoctrl.fileio import atomic_write
    from exoctrl.host import DeviceHost
    from exoctrl.sim.closed_loop import Trace, build_controller, calibrate_constraints
    from exoctrl.sim.rehab import SETTLE, load_reference, reference_digest

    scenario = _scenario(args)
    kind = scenario.controller
    walk_key = walk_reference_key(scenario) if kind == "nullspace" else None  # completed in the calibration walk
    reference = load_reference(scenario.reference)
    boundaries = tuple(reference.phase_boundaries)
    digest = reference_digest(scenario.reference)  # a saved calibration records it: not used with another reference
    messages = MessageSet(args.dbc) if args.dbc else default_message_set()
    if not messages.has("FootSwitch"):
        raise InputError(f"{messages.path}: DBC has no FootSwitch message (foot contact comes from the bus)")
    gains = dict(scenario.gains)
    gains.setdefault("dt", 0.001)
    # at least the rounding of the DBC's velocity steps; latency and the drives' own sensing come on top, from
    # [controller] velocity_tolerance
    gains.setdefault("velocity_tolerance", velocity_tolerance(messages))
    assist = AssistConfig.from_mapping(gains)
    constraints = None
    if args.calibration_file:
        constraints, learnt = load_calibration(args.calibration_file, scenario, reference, digest)
        reference = learnt or reference
    elif kind == "nullspace" and not args.calibration:
        raise InputError("--calibration S or --calibration-file: the nullspace controller needs the patient's N_k")
    if args.calibration is not None and not 2.0 <= args.calibration <= 600.0:
        raise InputError(f"--calibration {args.calibration:g}: seconds of walk, 2..600")
    if args.duration is not None and not args.duration > 0:
        raise InputError(f"--duration {args.duration:g}: must be positive")
    cfg_bus = bus_config(args, scenario)
    can_cfg = can_config({"bus": cfg_bus, **({"dbc": args.dbc} if args.dbc else {})})
    check_priority(args.realtime_priority, "--realtime-priority")

    def make(kind_: str, rows=None, learnt=None):
        return build_controller(
            kind_, assist, reference=learnt or reference, constraints=rows, cadence=scenario.cadence_at(0.0)
        )

    walk = args.calibration if (args.calibration and constraints is None) else None
    first = make("none") if walk else make(kind, constraints)
    saved: dict = {}

    def calibrate(rec: dict):
        n = len(rec["time"])
        tr = Trace.empty(n)
        for key in ("time", "q", "qd", "contact", "phase_est", "phase_valid", "faults"):
            getattr(tr, key)[:] = rec[key]
        tr.n = n
        rows = calibrate_constraints(
            tr,
            boundaries,
            subject=scenario.subject,
            settle=min(SETTLE, walk / 2),
            segment_length_error=scenario.segment_length_error,
        )
        path = Path(args.save_calibration)
        learnt, extra = None, {}
        if walk_key is not None:
            import hashlib

            learnt = calibrated_reference_apart(worker, reference, tr, scenario, rows)
            # the reference file beside the calibration (written first: the calibration names it by its digest)
            ref_path = learnt.save(path.with_name(f"{path.stem}.reference.exo"))
            extra[walk_key] = {
                "file": ref_path.name,
                "sha256": hashlib.sha256(ref_path.read_bytes()).hexdigest(),
            }
        atomic_write(
            path,
            json.dumps(
                {
                    "format": CALIBRATION_FORMAT,
                    "subject": scenario.subject,
                    "reference": str(scenario.reference),
                    "reference_sha256": digest,
                    "boundaries": list(boundaries),
                    "method": "kinematic",
                    "walk_s": walk,
                    "rows": rows.rows_.tolist(),
                    "leg_chains": [c.as_dict() for c in rows.chains],
                    **extra,
                },
                indent=2,
            ),
        )
        saved["path"] = str(path)
        return make(kind, rows, learnt)

    bus = open_bus(cfg_bus)
    log = worker = None
    try:
        worker = calibration_worker() if walk and walk_key is not None else None
        log = BusLog(cfg_bus, args.log) if args.log else None
        host = DeviceHost(
            bus,
            can_cfg,
            messages,
            spin=args.spin,
            priority=args.realtime_priority,
            stale_stop=args.stale_stop,
            log=log,
            status=None if args.quiet else sys.stderr,
        )
        waited = host.wait_for_drives(args.wait)
        summary = host.run(first, duration=args.duration, calibration=(walk, calibrate) if walk else None)
        summary["waited_for_drives_s"] = round(waited, 3)
    finally:
        if worker is not None:
            worker.shutdown(cancel_futures=True)
        if log is not None:
            log.close()
        _shutdown(bus)
    summary["controller_kind"] = kind
    summary["calibration_file"] = saved.get("path") or args.calibration_file
    if args.json:
        print(dumps_json(summary, default=str))
    else:
        print(
            f"exoctrl run: {summary['ticks']} ticks ({summary['stopped_by']}), {summary['overruns']} overruns, "
            f"period p50 {summary['period_p50_ms']} ms p99 {summary['period_p99_ms']} ms max "
            f"{summary['period_max_ms']} ms, watchdog events {summary['watchdog_events']}, "
            f"faults {summary['faults']}"
        )
    sys.stdout.flush()
    if summary["stopped_by"] not in CLEAN_STOPS:
        print(
            f"exoctrl run: stopped by {summary['stopped_by']}"
            + (f": {summary['calibration_error']}" if summary.get("calibration_error") else "")
            + (f": {summary['bus_error']}" if summary.get("bus_error") else ""),
            file=sys.stderr,
        )
        return 1
    return 0
