"""``exoctrl patient``: the simulated patient, its drives and foot switches as a process on a python-can bus.

It runs in wall-clock time: the hardware-in-the-loop counterpart of ``exoctrl run``.

Every 1 ms of wall clock: hand the frames waiting on the bus to the drives (decode, checks, counters,
watchdog: ``exoctrl.can.drive`` with ``sim.drives``' torque law), take their torques, step MuJoCo by 1 ms,
publish each drive's feedback (and its heartbeat every 100 ms) and the foot-switch frame; half-way between
two steps the drives read the bus and run their watchdog again (a drive's loop is faster than the host's). MuJoCo
runs far faster than real time, so the loop
sleeps to the clock (``RealTimeLoop``); ``lag_p99_ms`` is how late the steps started. Until the first valid
command the drives are transparent (zero torque); after it, a drive that gets no valid command for 10 ms
latches its watchdog fault and applies its safe law (damping) until the host clears it.
"""

from __future__ import annotations

import argparse
import gc
import sys
import time

from exoctrl.fileio import dumps_json

HELP = "The simulated patient and its drives as a separate process on a CAN bus, in wall-clock time"

SUPPORTED_FAULTS = ("bus-silence", "drop", "garbage")


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``exoctrl patient``: bus, scenario, patient, pathology, cadence, faults, outcomes."""
    parser.add_argument("--bus", help="INTERFACE[:CHANNEL], e.g. remote:ws://127.0.0.1:54701/ (or [bus] in --config)")
    parser.add_argument("--config", help="scenario TOML file (its patient, treadmill and bus tables)")
    parser.add_argument("--patient", help="subject S1..S7")
    parser.add_argument("--pathology", help="NAME[:SEVERITY], e.g. ankle-mass:0.5, or none")
    parser.add_argument("--cadence", type=float, help="steps/min")
    parser.add_argument(
        "--duration",
        type=float,
        help="seconds (default: until SIGINT / SIGTERM, at most 600 recorded for the outcomes)",
    )
    parser.add_argument("--seed", type=int)
    parser.add_argument(
        "--inject",
        action="append",
        default=[],
        metavar="FAULT",
        help="bus-silence@T[:DURATION] (no feedback), drop:PROB (feedback frames), "
        "garbage:FRAMES_PER_S (random frames on the bus); repeatable",
    )
    parser.add_argument("--reference", help="reference policy for the outcomes' APD (default: the shipped one)")
    parser.add_argument("--dbc", help="CAN database (default: robots/hipknee_exo/exoctrl.dbc)")
    parser.add_argument("--no-fd", action="store_true", help="classical CAN frames instead of CAN FD")
    parser.add_argument(
        "--gps-own", action="store_true", help="also score gps_own (simulates the subject's healthy twin once, cached)"
    )
    parser.add_argument(
        "--stop-on-estop",
        action="store_true",
        help="end the walk when an E-stop frame arrives "
        "(the host's clean stop), so the outcomes cover only the controlled walk",
    )
    parser.add_argument(
        "--outcomes-last",
        type=float,
        metavar="S",
        help="summarise only the last S seconds of the walk (e.g. the assisted part)",
    )
    parser.add_argument("--spin", type=float, default=0.0, help="busy-wait the last SPIN s before each step")
    add_realtime_priority(parser)
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON object")


def add_realtime_priority(parser: argparse.ArgumentParser) -> None:
    """Add ``--realtime-priority N``, the same for ``exoctrl patient`` and ``exoctrl run``.

    The value is checked by ``exoctrl.control.loop.check_priority`` before anything runs.
    """
    parser.add_argument(
        "--realtime-priority",
        type=int,
        default=0,
        metavar="N",
        help="run the loop under SCHED_FIFO at priority N (1..99; needs CAP_SYS_NICE); 0 = no",
    )


def _scenario(args: argparse.Namespace):
    from exoctrl.commands.simulate import scenario_from_args

    ns = argparse.Namespace(
        config=args.config,
        patient=args.patient,
        pathology=args.pathology,
        controller="none",
        duration=args.duration,
        cadence=args.cadence,
        seed=args.seed,
        inject=args.inject,
        reference=args.reference,
    )
    return scenario_from_args(ns)


def bus_config(args: argparse.Namespace, scenario) -> dict:
    """Return the python-can keyword arguments of ``--bus``, else of the scenario file's ``[bus]`` table.

    Raises
    ------
    InputError
        Without either (the in-process ``exoctrl-sim`` bus does not count), or for an interface python-can
        does not know.
    """
    from exoctrl.errors import InputError
    from exoctrl.host import known_interface, parse_bus

    if args.bus:
        cfg = parse_bus(args.bus, fd=not args.no_fd)
    elif args.config and scenario.bus.get("interface") not in (None, "exoctrl-sim"):
        cfg = dict(scenario.bus)
    else:
        raise InputError("--bus: required (INTERFACE[:CHANNEL]) unless --config has a [bus] table")
    known_interface(cfg)
    return cfg


def run(args: argparse.Namespace) -> int:
    """Run ``exoctrl patient`` until SIGINT / SIGTERM / the scenario's duration (module docstring: the tick).

    Prints the run's counters (and with ``--json`` one object with the walk's outcomes); returns 0.
    """
    import numpy as np

    from exoctrl.can.config import can_config
    from exoctrl.can.faults import random_frames
    from exoctrl.can.footswitch import FootSwitchSender
    from exoctrl.can.host import FAULT_ESTOP, FAULT_WATCHDOG
    from exoctrl.can.messages import MessageSet, default_message_set
    from exoctrl.can.transport import BUS_ERRORS, open_bus
    from exoctrl.control.loop import RealTimeLoop, check_priority
    from exoctrl.control.phase import EventPhaseEstimator
    from exoctrl.control.types import Sensors
    from exoctrl.errors import InputError
    from exoctrl.sim.closed_loop import GARBAGE_IDS, RunResult, Trace
    from exoctrl.sim.drives import DriveArray, DriveConfig
    from exoctrl.sim.patient import PatientSim
    from exoctrl.sim.rehab import load_reference, refuse_sound_side

    scenario = _scenario(args)
    refuse_sound_side(scenario, "exoctrl patient")
    bad = [f.kind for f in scenario.faults if f.kind not in SUPPORTED_FAULTS]
    if bad:
        raise InputError(f"--inject {bad[0]}: not supported by exoctrl patient (use {', '.join(SUPPORTED_FAULTS)})")
    reference = load_reference(scenario.reference)
    messages = MessageSet(args.dbc) if args.dbc else default_message_set()
    if not messages.has("FootSwitch"):
        raise InputError(f"{messages.path}: DBC has no FootSwitch message")
    cfg_bus = bus_config(args, scenario)
    can_cfg = can_config({"bus": cfg_bus, **({"dbc": args.dbc} if args.dbc else {})})
    check_priority(args.realtime_priority, "--realtime-priority")
    pathology = None if scenario.pathology == "none" else f"{scenario.pathology}:{scenario.severity:g}"
    patient = PatientSim(
        scenario.subject,
        pathology,
        cadence=scenario.cadence_at(0.0),
        seed=scenario.seed,
        physics_dt=0.001,
        strength=scenario.strength,
        policy=scenario.policy,
        style=scenario.style,
    )
    bus = open_bus(cfg_bus)
    runqueue = _RunQueueClock()
    dt = 0.001
    try:
        drive_cfg = DriveConfig(safe_damping=can_cfg.safe_damping, damping_max=can_cfg.damping_max, idle_mode="zero")
        drives = DriveArray(bus, can_cfg, drive_cfg, messages)
        feet = FootSwitchSender(bus, messages, fd=can_cfg.fd)
        estimator = EventPhaseEstimator(tuple(reference.phase_boundaries))
        sensors = Sensors()
        n_rec = int(round(min(args.duration or 600.0, 600.0) / dt)) + 1
        tr = Trace.empty(n_rec)
        silences = [(f.at, f.duration) for f in scenario.faults if f.kind == "bus-silence"]
        drop = next((f.value for f in scenario.faults if f.kind == "drop"), 0.0)
        garbage_rate = sum(f.value for f in scenario.faults if f.kind == "garbage")
        rng = np.random.default_rng(scenario.seed + 2)
        state = patient.reset()
        nodes = drives.nodes
        last_faults = [0] * len(nodes)
        latencies: list[float] = []
        trips: list[dict] = []  # every watchdog trip: joint, perf_counter time (s, the machine's monotonic clock)
        lag = np.zeros(n_rec)
        stats = {"silenced": 0, "dropped": 0, "garbage_sent": 0}
        # Two loop ticks per physics step: the drives read the bus and run their watchdog every 0.5 ms (a drive's
        # firmware loop is faster than the host's), the patient steps MuJoCo by 1 ms on the even ticks. Tick
        # 2 i is wall-clock time i dt: late ticks are caught up, never skipped.
        loop = RealTimeLoop(dt / 2, catch_up=True, spin=args.spin, priority=args.realtime_priority)
        clock = time.perf_counter
        i_box = [0]
        half = [0]
        cadence = [scenario.cadence_at(0.0)]

        # Attribution of each trip's latency: how late its check started against the loop's schedule, the time
        # since the check before it, and how long this process waited for a CPU (run queue, from the kernel's
        # schedstat) between the drive's last valid command and the trip; the CPU time it used since the check
        # before (computing, not waiting, when it is close to the gap).
        last_valid = [None] * len(nodes)
        rq_at_valid = [0.0] * len(nodes)
        prev_check = [0.0, 0.0]  # wall and thread CPU time of the check before
        cpu_clock = time.thread_time

        def watchdogs(t: float, late: float) -> None:
            rq, cpu = runqueue(), cpu_clock()
            for j, d in enumerate(nodes):
                if d.last_valid != last_valid[j]:
                    last_valid[j], rq_at_valid[j] = d.last_valid, rq
                wd = d.faults & FAULT_WATCHDOG
                if wd and not last_faults[j] and d.last_valid is not None:
                    latencies.append(1e3 * (t - d.last_valid))
                    trips.append(
                        {
                            "joint": d.node.joint,
                            "t": t0 + t,
                            "latency_ms": round(latencies[-1], 3),
                            "late_ms": round(1e3 * late, 3),
                            "gap_ms": round(1e3 * (t - prev_check[0]), 3),
                            "gap_cpu_ms": round(1e3 * (cpu - prev_check[1]), 3),
                            "runqueue_ms": round(1e3 * (rq - rq_at_valid[j]), 3),
                        }
                    )
                last_faults[j] = wd
            prev_check[0], prev_check[1] = t, cpu

        bus_error: list[str] = []

        def tick(t_loop: float) -> None:
            try:
                step(t_loop)
            except BUS_ERRORS as exc:  # the bus went away: stop and report what ran
                bus_error.append(f"{type(exc).__name__}: {exc}")
                loop.stop("bus-error")

        def step(t_loop: float) -> None:
            nonlocal state
            half[0] += 1
            late = t_loop - (half[0] - 1) * dt / 2  # behind this tick's slot in the schedule
            if half[0] % 2 == 0:  # the drives' half step: commands in, watchdog
                t = clock() - t0
                drives.poll(t)
                for d in nodes:
                    d.check_watchdog(t)
                watchdogs(t, late)
                return
            i = i_box[0]
            t = clock() - t0
            want = scenario.cadence_at(t)
            if want != cadence[0]:
                patient.set_cadence(want)
                cadence[0] = want
            drives.poll(t)
            tau = drives.update(t, state.q, state.qd)
            watchdogs(t, late)
            if i < n_rec:
                sensors.t = t
                sensors.contact[:] = state.contact
                est = estimator.update(t, sensors)
                tr.time[i], tr.q[i], tr.qd[i], tr.contact[i] = i * dt, state.q, state.qd, state.contact
                tr.torque[i] = tau
                tr.phase_est[i], tr.phase_valid[i] = est.fraction, est.valid
                tr.phase_true[i], tr.drive_safe[i] = state.phase, drives.safe
                tr.foot_x[i] = state.foot_pos[:, 0]
                tr.constraint_true[i] = state.A
                tr.torque_demand[i] = drives.demand
                tr.n = i + 1
                lag[i] = t - i * dt  # behind the wall clock
            state = patient.step(tau)
            if any(s <= t < s + d for s, d in silences):
                stats["silenced"] += 1
            elif drop and rng.random() < drop:
                stats["dropped"] += 1
            else:
                drives.publish(t, state.q, state.qd)
            feet.send(bool(state.contact[0]), bool(state.contact[1]), t)
            if garbage_rate > 0:
                for msg in random_frames(rng, int(rng.poisson(garbage_rate * dt)), ids=GARBAGE_IDS, t0=t):
                    bus.send(msg)
                    stats["garbage_sent"] += 1
            i_box[0] = i + 1
            if args.stop_on_estop and any(d.faults & FAULT_ESTOP for d in nodes):
                loop.stop("estop")

        print(
            f"exoctrl patient: running {scenario.subject} at {cadence[0]:g} steps/min on {cfg_bus.get('interface')}"
            f":{cfg_bus.get('channel', '')}",
            file=sys.stderr,
            flush=True,
        )
        gc.collect()
        gc.freeze()  # the model, tables and trace are never scanned again: no long collector pauses
        wall0 = t0 = clock()
        loop_stats = loop.run(tick, duration=args.duration)
        wall = clock() - wall0
    finally:
        runqueue.close()
        _shutdown(bus)
    n = tr.n
    n_steps = i_box[0]
    status = drives.status()
    from exoctrl.can.host import JOINTS

    counters = {j: status[j]["counters"] for j in JOINTS}
    total = lambda key: int(sum(c[key] for c in counters.values()))  # noqa: E731
    summary = _outcomes(scenario, reference, tr.trimmed(), RunResult, status, wall, latencies, args)
    lag_ms = lag[:n] * 1e3
    result = {
        "ticks": n_steps,
        "commands_received": total("accepted"),
        "frames_rejected": total("rejected"),
        "frames_foreign": int(status["foreign"]),
        "watchdog_events": total("watchdog_events"),
        "watchdog_latency_ms": round(max(latencies), 3) if latencies else None,
        "watchdog_latencies_ms": [round(x, 3) for x in latencies],
        "watchdog_trips": trips,
        "estops": total("estops"),
        "lag_p99_ms": round(float(np.percentile(lag_ms, 99)), 4) if n else None,
        "lag_max_ms": round(float(lag_ms.max()), 4) if n else None,
        "overruns": loop_stats.overruns,
        "period_p50_ms": round(loop_stats.period_median_us / 1e3, 4),  # of the 0.5 ms drive ticks
        "period_p99_ms": round(loop_stats.period_p99_us / 1e3, 4),
        "stopped_by": loop_stats.stopped_by,
        "bus_error": bus_error[0] if bus_error else None,
        "drives": {
            j: {"safe": status[j]["safe"], "faults": status[j]["faults"], "counters": counters[j]} for j in JOINTS
        },
        "footswitch_frames": feet.sent,
        "injected": stats,
        "summary": summary,
    }
    if args.json:
        print(dumps_json(result, default=str))
    else:
        print(
            f"exoctrl patient: {result['ticks']} ticks ({result['stopped_by']}), {result['commands_received']} "
            f"commands accepted, {result['frames_rejected']} rejected, {result['watchdog_events']} watchdog events "
            f"(max latency {result['watchdog_latency_ms']} ms), lag p99 {result['lag_p99_ms']} ms; gps_normative "
            f"{summary.get('gps_normative')}, cadence {summary.get('cadence')}"
        )
    sys.stdout.flush()
    return 0


def _outcomes(scenario, reference, trace, RunResult, status, wall, latencies, args) -> dict:
    """Summarise the recorded walk with the outcome keys of ``exoctrl simulate`` (``sim.outcomes.summarise``).

    APD uses the patient's N_k calibrated from the walk itself (the host's calibration is not known here).
    """
    from exoctrl.errors import InputError
    from exoctrl.sim.closed_loop import calibrate_constraints
    from exoctrl.sim.outcomes import left_leg_rows, stride_table, summarise
    from exoctrl.sim.rehab import SETTLE

    result = RunResult(
        scenario=scenario,
        controller="hil",
        trace=trace,
        controller_stats={},
        host_status={"counters": {"rejected": 0}},
        drive_status=status,
        bus_faults={},
        watchdog={"max_latency_ms": max(latencies) if latencies else None, "silences": 0, "safe": 0},
        wall_seconds=wall,
    )
    own = None
    if args.gps_own:
        from exoctrl.sim.healthy import healthy_mean_curves

        own = healthy_mean_curves(scenario)
    cal = trace
    if args.outcomes_last:  # N_k from the walk before the summarised part (the unassisted walk, as simulate)
        import dataclasses

        cal = dataclasses.replace(trace, n=max(0, trace.n - int(round(args.outcomes_last / 0.001)))).trimmed()
    try:
        rows = calibrate_constraints(
            cal,
            tuple(reference.phase_boundaries),
            subject=scenario.subject,
            settle=min(SETTLE, 1.0),
            segment_length_error=scenario.segment_length_error,
        )
        strides = stride_table(result, reference, left_leg_rows(rows), own)
    except (InputError, ValueError, IndexError):
        strides = []
    settle = SETTLE if trace.n * 0.001 > SETTLE + 2 else 0.0
    if args.outcomes_last:
        settle = max(settle, trace.n * 0.001 - args.outcomes_last)
    try:
        return summarise(result, strides, settle=settle, own=own)
    except (ValueError, IndexError, ZeroDivisionError) as exc:
        return {"error": f"outcomes: {exc}"}


class _RunQueueClock:
    """Seconds this thread has spent runnable but waiting for a CPU (``/proc/thread-self/schedstat``, Linux).

    Always 0 where the kernel does not report it.
    """

    def __init__(self) -> None:
        import os

        try:
            self._fd: int | None = os.open("/proc/thread-self/schedstat", os.O_RDONLY)
        except OSError:
            self._fd = None
        self._pread = os.pread

    def __call__(self) -> float:
        if self._fd is None:
            return 0.0
        return int(self._pread(self._fd, 64, 0).split()[1]) * 1e-9

    def close(self) -> None:
        import os

        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def _shutdown(bus) -> None:
    """Close the bus; a server that already went away (python-can-remote) is not an error here."""
    from exoctrl.can.transport import BUS_ERRORS

    try:
        bus.shutdown()
    except BUS_ERRORS:
        pass
