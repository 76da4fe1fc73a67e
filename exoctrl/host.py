"""The controller as it runs on the exoskeleton's computer: one real-time process on a python-can bus.

:class:`DeviceHost` wraps a :class:`~exoctrl.can.host.JointBus` (drive feedback, clamped commands, heartbeat,
E-stop) and a :class:`~exoctrl.can.footswitch.FootSwitches` listener on one bus and runs a controller in a
:class:`~exoctrl.control.loop.RealTimeLoop` in wall-clock time::

    host = DeviceHost(bus, can_cfg, messages)
    host.wait_for_drives(10.0)                 # InputError naming the drives without a heartbeat
    summary = host.run(controller, duration=60.0, calibration=(20.0, make_controller))

Every tick (``period``, 1 ms): drain the bus (the receive time is the tick's clock), read feedback and foot
contact, step the controller, send the four commands (+ the host heartbeat every 100 ms), log. Safety, in
this order of precedence:

- an E-stop frame on the bus from anyone else: stop the run (``stopped_by`` "estop");
- the bus raises (adapter gone, bridge closed): stop (``bus-error``); the drives' watchdogs take over;
- feedback of any joint older than ``stale_stop`` (the drives or the patient process gone): stop
  (``stale-feedback``); before that, from ``feedback_timeout`` (10 ms) on, ``JointBus`` already sends every
  drive the safe command (damping);
- a drive's watchdog tripped (FaultWatchdog in its feedback) while feedback is fresh again for
  ``recovery_delay``: the host clears it (ClearFault) and counts a recovery; E-stop faults are never cleared;
- foot contact older than ``feedback_timeout``: the controller gets no contact (its phase estimate loses
  lock: zero correction), counted as ``footswitch_stale`` ticks.

At the end (SIGINT, SIGTERM, ``duration`` or one of the stops above): ``safe_ticks`` ticks of the safe command
(damping, set-point 0), then the E-stop frame; the caller closes the bus. Nothing here imports ``sim``.
"""

from __future__ import annotations

import gc
import os
import threading
import time
from collections.abc import Callable
from typing import Any, TextIO

import can
import numpy as np

from exoctrl.can.config import CanConfig
from exoctrl.can.footswitch import FootSwitches
from exoctrl.can.host import FAULT_ESTOP, FAULT_WATCHDOG, JointBus, Mode
from exoctrl.can.messages import MessageSet
from exoctrl.can.protocols import PROTOCOLS
from exoctrl.can.transport import BUS_ERRORS
from exoctrl.control import types as ctl
from exoctrl.control.loop import RealTimeLoop
from exoctrl.errors import InputError
from exoctrl.joints import JOINTS

#: Samples a calibration walk records per tick: time, q, qd, foot contact, the phase estimate and the controller faults.
CalibrationData = dict[str, np.ndarray]
MakeController = Callable[[CalibrationData], Any]


class DeviceHost:
    """See the module docstring. ``clock``: monotonic seconds (``time.perf_counter``)."""

    def __init__(
        self,
        bus: can.BusABC,
        config: CanConfig,
        messages: MessageSet,
        *,
        period: float = 0.001,
        spin: float = 0.0,
        priority: int = 0,
        stale_stop: float = 0.5,
        recovery_delay: float = 0.02,
        safe_ticks: int = 20,
        log: Any = None,
        status: TextIO | None = None,
        status_every: float = 1.0,
    ) -> None:
        self.bus, self.config, self.messages = bus, config, messages
        self.host = JointBus(bus, config, messages=messages)
        self.feet = FootSwitches(messages, timeout=config.feedback_timeout)
        self.period, self.spin = float(period), float(spin)
        self.stale_stop, self.recovery_delay = float(stale_stop), float(recovery_delay)
        self.safe_ticks = int(safe_ticks)
        self.log, self.status, self.status_every = log, status, float(status_every)
        self.clock = time.perf_counter
        self._fs_id = self.feet.frame_id
        self.loop = RealTimeLoop(self.period, spin=self.spin, priority=priority)
        self.command_frames = 0  # command frames handed to the bus (4 per tick)
        self.heartbeats_from: set[int] = set()  # node numbers of every Heartbeat seen (wrong ids included)

    # ------------------------------------------------------------------ reception
    def drain(self, t: float) -> int:
        """Hand every waiting frame to the host or the foot switches, received at ``t``."""
        host, feet, fs_id = self.host, self.feet, self._fs_id
        host.set_time(t)
        feet.set_time(t)
        recv = self.bus.recv
        n = 0
        while (msg := recv(timeout=0)) is not None:
            n += 1
            if msg.arbitration_id == fs_id and not msg.is_extended_id:
                feet.on_message_received(msg)
            else:
                host.on_message_received(msg)
        return n

    def wait_for_drives(self, timeout: float = 10.0) -> float:
        """Listen (sending nothing) until every configured drive's heartbeat has arrived.

        Parameters
        ----------
        timeout : float, default 10.0
            How long to wait, s.

        Returns
        -------
        float
            The seconds it took.

        Raises
        ------
        InputError
            Naming the drives missing after ``timeout`` s (and any heartbeat heard from a node id that is not
            configured: a drive answering with the wrong node id).
        """
        expected = {
            n.node_id: n.joint
            for n in self.config.nodes
            if PROTOCOLS[n.protocol].ids(self.messages, n, self.config.ak_master_id).heartbeat is not None
        }
        hb_base = self.messages.frame_id("Heartbeat", 0)
        seen: set[int] = set()
        t0 = self.clock()
        deadline = t0 + timeout
        while True:
            msg = self.bus.recv(timeout=0.05)
            now = self.clock()
            if msg is not None and not msg.is_error_frame and not msg.is_extended_id:
                node = msg.arbitration_id - hb_base
                if 0 < node <= 15:
                    self.heartbeats_from.add(node)
                    if node in expected:
                        seen.add(node)
            if expected.keys() <= seen:
                return now - t0
            if now >= deadline:
                missing = [f"{j} (node {n})" for n, j in sorted(expected.items()) if n not in seen]
                strange = sorted(self.heartbeats_from - set(expected))
                extra = f"; heard heartbeats from unconfigured node ids {strange}" if strange else ""
                raise InputError(f"can: no heartbeat in {timeout:g} s from {', '.join(missing)}{extra}")

    # ------------------------------------------------------------------ the run
    def run(
        self, controller: Any, *, duration: float | None = None, calibration: tuple[float, MakeController] | None = None
    ) -> dict[str, Any]:
        """Run the host loop of ``exoctrl run`` until SIGINT / SIGTERM / ``duration`` / a safety stop.

        Each tick of the wall-clock :class:`~exoctrl.control.loop.RealTimeLoop` drains the bus, steps the
        controller on the drives' feedback and foot contact and sends the four commands (module docstring:
        the tick and the safety stops). At the end :meth:`stop_safely` sends the safe command and the E-stop,
        even after a bus error; the caller closes the bus.

        Parameters
        ----------
        controller : object
            Has ``step(sensors) -> command`` and ``stats()`` (e.g.
            :class:`~exoctrl.control.controller.Controller`); with ``calibration``, also
            ``estimator.estimate.valid``.
        duration : float, optional
            Seconds to run; until a signal or a stop when None.
        calibration : (float, callable), optional
            ``(seconds, make)``: ``controller`` runs the first ``seconds`` (an unassisted walk: pass a
            transparent controller), recording time, q (rad), qd (rad/s), foot contact, the phase estimate, its
            validity and the faults; then ``make(data)`` builds the assisting controller in a thread while the walk
            goes on unassisted, and the loop switches to it when it is ready. ``make`` raising stops the run
            (``stopped_by`` "calibration-failed", ``calibration_error``).

        Returns
        -------
        dict
            The summary ``exoctrl run --json`` prints: tick and period statistics (ms), faults, watchdog
            events and recoveries, ``stopped_by``, the log's path, frame counters, and the CAN and
            controller statistics.
        """
        host, feet, loop, clock = self.host, self.feet, self.loop, self.clock
        n_joints = len(JOINTS)
        sensors = ctl.Sensors()
        cal_s, make = calibration if calibration is not None else (0.0, None)
        n_cal = int(round(cal_s / self.period)) if make is not None else 0
        rec = (
            {
                "time": np.zeros(n_cal),
                "q": np.zeros((n_cal, n_joints)),
                "qd": np.zeros((n_cal, n_joints)),
                "contact": np.zeros((n_cal, 2), bool),
                "phase_est": np.zeros(n_cal),
                "phase_valid": np.zeros(n_cal, bool),
                "faults": np.zeros(n_cal, np.int64),
            }
            if n_cal
            else None
        )
        state: dict[str, Any] = {
            "controller": controller,
            "phase": "calibrating" if n_cal else "assisting",
            "i_cal": 0,
            "thread": None,
            "result": None,
            "error": None,
            "bus_error": None,
        }
        counts = {"ticks": 0, "footswitch_stale": 0, "watchdog_recoveries": 0, "host_watchdog_events": 0}
        last_wd = [0] * n_joints
        fb_buf = host.feedback(0.0)  # filled in place each tick
        healthy = [0.0]  # time since feedback fresh with a watchdog fault pending (s)
        timeout = self.config.feedback_timeout
        stale_stop = self.stale_stop
        status_next = [0.0]
        t_start = clock()
        log = self.log

        def build() -> None:
            if self.loop.priority:  # a thread inherits SCHED_FIFO from the loop: the calibration must not compete
                os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
            try:
                state["result"] = make(rec)
            except Exception as exc:  # reported as the stop reason, the loop stops safely
                state["error"] = exc

        def tick(t_loop: float) -> bool | None:
            try:
                return step(t_loop)
            except BUS_ERRORS as exc:  # the bus went away (adapter unplugged, bridge gone)
                state["bus_error"] = f"{type(exc).__name__}: {exc}"
                loop.stop("bus-error")
                return None

        def step(_: float) -> bool | None:
            t = clock()
            counts["ticks"] += 1
            self.drain(t)
            fb = host.feedback(t, fb_buf)
            faults = fb.faults.tolist()
            # drive watchdog events seen by the host, and recovery once feedback is fresh again
            wd_pending = False
            for j in range(n_joints):
                bit = faults[j] & FAULT_WATCHDOG
                if bit and not last_wd[j]:
                    counts["host_watchdog_events"] += 1
                last_wd[j] = bit
                wd_pending |= bool(bit)
            ages = fb.age.tolist()
            fresh = max(ages) <= timeout
            if wd_pending and fresh and not any(f & FAULT_ESTOP for f in faults):
                healthy[0] += self.period
                if healthy[0] >= self.recovery_delay:
                    host.clear_faults(t)
                    counts["watchdog_recoveries"] += 1
                    healthy[0] = 0.0
            else:
                healthy[0] = 0.0
            left, right, age_c = feet.contact(t)
            if age_c > timeout:
                counts["footswitch_stale"] += 1
                left = right = False
            sensors.t = t - t_start
            sensors.q[:] = fb.position
            sensors.qd[:] = fb.velocity
            sensors.contact[0], sensors.contact[1] = left, right
            ctrl = state["controller"]
            cmd = ctrl.step(sensors)
            host.send_commands(cmd.mode, cmd.velocity, cmd.damping, cmd.torque_ff, t)
            self.command_frames += n_joints
            if log is not None:
                log.poll(t)
            # calibration walk: record, then build the assisting controller in a thread
            if state["phase"] == "calibrating":
                i = state["i_cal"]
                if i < n_cal:
                    rec["time"][i] = sensors.t
                    rec["q"][i], rec["qd"][i], rec["contact"][i] = sensors.q, sensors.qd, sensors.contact
                    rec["phase_est"][i] = cmd.phase
                    rec["phase_valid"][i] = ctrl.estimator.estimate.valid
                    rec["faults"][i] = cmd.faults
                    state["i_cal"] = i + 1
                elif state["thread"] is None:
                    state["thread"] = threading.Thread(target=build, name="exoctrl-calibration", daemon=True)
                    state["thread"].start()
                elif not state["thread"].is_alive():
                    if state["error"] is not None:
                        loop.stop("calibration-failed")
                    else:
                        state["controller"] = state["result"]
                        state["phase"] = "assisting"
            # safety stops
            if host.counters["estops_seen"]:
                loop.stop("estop")
            elif sensors.t > stale_stop and max(ages) > stale_stop:
                loop.stop("stale-feedback")
            if self.status is not None and sensors.t >= status_next[0]:
                status_next[0] += self.status_every
                self._status_line(state["phase"], cmd, fb, counts)
            return None

        gc.collect()
        gc.freeze()  # everything allocated so far never scanned again: no long collector pauses in the loop
        try:
            stats = loop.run(tick, duration=duration)
        finally:
            gc.unfreeze()
        t_end = clock()
        try:
            self.stop_safely()
        except BUS_ERRORS as exc:  # nothing more can be sent: the drives' watchdogs take over
            state["bus_error"] = state["bus_error"] or f"{type(exc).__name__}: {exc}"
        if self.status is not None:
            self.status.write("\n")
            self.status.flush()
        host_status = host.status()
        ctrl_stats = state["controller"].stats()
        faults = {k: int(ctrl_stats.get(k, 0)) for k in ctl.FAULT_NAMES.values()}
        c = host.counters
        faults.update(
            {
                "frames_rejected": int(c["rejected"]) + int(feet.counters["rejected"]),
                "host_safe_events": int(c["host_safe_events"]),
                "send_errors": int(c["send_errors"]),
                "footswitch_stale_ticks": counts["footswitch_stale"],
            }
        )
        ms = lambda us: round(us / 1000.0, 4)  # noqa: E731
        return {
            "ticks": stats.ticks,
            "overruns": stats.overruns,
            "skipped": stats.skipped,
            "period_p50_ms": ms(stats.period_median_us),
            "period_p99_ms": ms(stats.period_p99_us),
            "period_max_ms": ms(stats.period_max_us),
            "tick_p50_ms": ms(stats.tick_median_us),
            "tick_p99_ms": ms(stats.tick_p99_us),
            "faults": faults,
            "watchdog_events": counts["host_watchdog_events"],
            "watchdog_recoveries": counts["watchdog_recoveries"],
            "stopped_by": stats.stopped_by,
            "log": str(log.path) if log is not None else None,
            "duration_s": round(t_end - t_start, 3),
            "phase": state["phase"],
            "calibration_error": str(state["error"]) if state["error"] is not None else None,
            "bus_error": state["bus_error"],
            "frames_sent": int(c["frames_tx"]),
            "command_frames_sent": self.command_frames - int(c["send_errors"]),
            "feedback_accepted": int(c["accepted"]),
            "footswitch": dict(feet.counters),
            "can": host_status,
            "controller": ctrl_stats,
        }

    def stop_safely(self) -> None:
        """Send ``safe_ticks`` ticks of the safe command (damping) to every drive, then the E-stop frame.

        With a log, wait (1 s at most) until the E-stop frame is in it.
        """
        host, clock = self.host, self.clock
        safe_d = self.config.safe_damping
        for _ in range(self.safe_ticks):
            t = clock()
            self.drain(t)
            host.send_commands(Mode.DAMPING, 0.0, safe_d, 0.0, t)
            self.command_frames += len(JOINTS)
            if self.log is not None:
                self.log.poll(t)
            time.sleep(self.period)
        t = clock()
        log = self.log
        before = log.frames if log is not None else 0
        host.estop(t)
        if log is not None:
            # the log's own bus gets the E-stop back through the bus (a bridge relays it late on a loaded
            # machine): record until it is in the log, 1 s at most
            estop_id, deadline = self.messages.frame_id("EStop"), clock() + 1.0
            while True:
                time.sleep(0.01)
                log.poll(clock())
                if log.recorded_since(before, estop_id) or clock() > deadline:
                    break

    def _status_line(self, phase: str, cmd: Any, fb: Any, counts: dict) -> None:
        st = self.loop.stats
        n_faults = int(self.host.counters["rejected"]) + counts["footswitch_stale"]
        worst = [s for s in fb.status if s != "ok"]
        line = (
            f"exoctrl run: {phase:<11} ticks {counts['ticks']:>7}  "
            f"overruns {st.overruns:>5}  phase {cmd.phase:5.2f}  faults {n_faults:>4}  watchdog "
            f"{counts['host_watchdog_events']:>2}  drives {'ok' if not worst else ','.join(sorted(set(worst)))}"
        )
        end = "\r" if getattr(self.status, "isatty", lambda: False)() else "\n"
        self.status.write(line + end)
        self.status.flush()


def parse_bus(spec: str, fd: bool = True) -> dict[str, Any]:
    """Parse ``INTERFACE[:CHANNEL]`` into python-can keyword arguments.

    The channel is everything after the first colon; CAN FD with bit-rate switch by default (1 / 5 Mbit/s) as
    in the design.
    """
    interface, sep, channel = spec.partition(":")
    if not interface:
        raise InputError(f"--bus {spec!r}: expected INTERFACE[:CHANNEL], e.g. socketcan:can0")
    config: dict[str, Any] = {"interface": interface}
    if sep and channel:
        config["channel"] = channel
    if fd:
        config.update({"fd": True, "bitrate": 1_000_000, "data_bitrate": 5_000_000})
    return config


def known_interface(config: dict[str, Any]) -> None:
    """Raise :class:`InputError` for an interface name python-can does not know (before anything is opened)."""
    name = config.get("interface")
    if name not in can.interfaces.VALID_INTERFACES:
        raise InputError(
            f"can.bus: unknown python-can interface {name!r} (known: "
            f"{', '.join(sorted(can.interfaces.VALID_INTERFACES))})"
        )
