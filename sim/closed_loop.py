"""Closed-loop assist-as-needed rehab in simulation, with the CAN bus in the loop.

One simulated clock drives everything, one controller tick per physics step (``physics_dt``, 1 ms by default)::

    host_rx.poll(t) -> feedback -> sensors (+ injected sensor faults) -> Controller.step -> commands
    -> JointBus.send_commands (over python-can, through the injected bus faults)
    -> DriveArray.poll / update -> joint torques -> PatientSim.step (MuJoCo) -> DriveArray.publish feedback

The controller sees only what a real device sees: joint angles and velocities from the drives' CAN
feedback and the foot switches (``PatientState.contact``). The drives see only CAN frames. Nothing uses
the simulation's ground truth except the recording, which keeps it for evaluation (true phase, A_k).

For the nullspace controller the patient's per-phase constraints N_k come from a calibration walk
(Algorithm 2 steps 3-4 on the unassisted run's measured angles, velocities and *estimated* phase:
``PhaseConstraints.from_calibration``).
"""

from __future__ import annotations

import math
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from exoctrl.sim.drives import DriveArray, DriveConfig
from exoctrl.sim.patient import PatientSim
from exoctrl.sim.reference import healthy_curves
from exoctrl.sim.scenario import Scenario

from exoctrl.can.config import can_config
from exoctrl.can.faults import FaultyBus, random_frames
from exoctrl.can.host import FAULT_WATCHDOG, JointBus
from exoctrl.can.messages import velocity_tolerance
from exoctrl.can.transport import BusLog, SyncDispatcher, open_bus
from exoctrl.control import types as ctl
from exoctrl.control.config import AssistConfig
from exoctrl.control.constraints import ConstraintModel, LegChainConstraints, PhaseConstraints
from exoctrl.control.controller import Controller, nullspace_controller
from exoctrl.control.corrections import PathTracking, TemplateTracking, Transparent
from exoctrl.control.loop import RealTimeLoop
from exoctrl.control.phase import EventPhaseEstimator, PhaseEstimator
from exoctrl.errors import InputError
from exoctrl.joints import JOINTS

# After a watchdog trip the drives stay in their safe state until the host clears the latched fault. The
# supervisor here does that once feedback from every drive has been fresh for this long again; an E-stop is
# never cleared automatically.
WATCHDOG_RECOVERY_DELAY = 0.02  # s
# Garbage frames use every 11-bit id but the E-stop's (0x000): any frame there stops every drive by design.
GARBAGE_IDS = np.arange(1, 0x800)


@dataclass
class Trace:
    """Everything one run recorded, one row per tick (arrays in ``JOINTS`` order)."""

    time: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    contact: np.ndarray
    torque: np.ndarray
    delta_u: np.ndarray
    velocity_cmd: np.ndarray
    faults: np.ndarray
    phase_est: np.ndarray
    phase_true: np.ndarray
    phase_valid: np.ndarray
    drive_safe: np.ndarray
    foot_x: np.ndarray  # (n, 2) ankle x relative to the hip, left and right (m)
    constraint_true: np.ndarray  # (n, 2, 2) the patient's task constraint rows A (left, right): ground truth
    torque_demand: np.ndarray  # (n, 4) each drive's torque law before its torque limit clamped it (N m)
    damping_cmd: np.ndarray  # (n, 4) commanded damping (the controller lowers it at its torque limit)
    n: int = 0

    @classmethod
    def empty(cls, n: int) -> Trace:
        """Allocate a zeroed trace for ``n`` ticks (``n`` rows recorded: 0)."""
        z = lambda *shape, dtype=float: np.zeros((n, *shape), dtype=dtype)  # noqa: E731
        return cls(
            time=z(),
            q=z(4),
            qd=z(4),
            contact=z(2, dtype=bool),
            torque=z(4),
            delta_u=z(4),
            velocity_cmd=z(4),
            faults=z(dtype=np.int64),
            phase_est=z(),
            phase_true=z(),
            phase_valid=z(dtype=bool),
            drive_safe=z(4, dtype=bool),
            foot_x=z(2),
            constraint_true=z(2, 2),
            torque_demand=z(4),
            damping_cmd=z(4),
        )

    def trimmed(self) -> Trace:
        """Return the recorded rows only (a run stopped early keeps what it has)."""
        return Trace(**{k: (v[: self.n] if isinstance(v, np.ndarray) else v) for k, v in self.__dict__.items()})


@dataclass
class RunResult:
    """What one closed-loop run returns: the trace, the controller's, host's and drives' statistics, timing."""

    scenario: Scenario
    controller: str
    trace: Trace
    controller_stats: dict[str, Any]
    host_status: dict[str, Any]
    drive_status: dict[str, Any]
    bus_faults: dict[str, int]
    watchdog: dict[str, Any]
    wall_seconds: float
    interrupted: bool = False
    log_path: Path | None = None
    watchdog_recoveries: int = 0

    @property
    def realtime_factor(self) -> float:
        """Simulated seconds per wall-clock second (0 for an empty run)."""
        return float(self.trace.time[-1] / self.wall_seconds) if self.trace.n and self.wall_seconds > 0 else 0.0


def healthy_template(n_points: int = 100) -> np.ndarray:
    """Return the mean healthy (hip, knee) over one cycle from left heel strike, rad.

    These are the normative curves of ``sim.reference``, the template of the classical baselines.
    """
    curves = healthy_curves()
    phi = np.arange(n_points) / n_points
    return np.column_stack([curves["hip"](phi), curves["knee"](phi)])


def build_controller(
    kind: str,
    config: AssistConfig,
    *,
    reference: Any = None,
    constraints: ConstraintModel | None = None,
    cadence: float = 106.0,
    estimator: PhaseEstimator | None = None,
) -> Controller:
    """Build the controller of a scenario.

    ``nullspace`` (needs ``reference`` and ``constraints``), ``template``
    (impedance to the healthy template in time, at ``cadence``), ``path`` (Lokomat-style path control) or
    ``none`` (transparent). Phase from foot contact on the reference's phase boundaries unless
    ``estimator`` is given.
    """
    boundaries = tuple(reference.phase_boundaries) if reference is not None else (0.0, 0.5, 0.73)
    estimator = estimator or EventPhaseEstimator(boundaries)
    if kind == "nullspace":
        if reference is None or constraints is None:
            raise InputError("controller nullspace: needs a reference policy and the patient's constraints")
        return nullspace_controller(reference, constraints, config, estimator=estimator)
    corrections = {
        "template": lambda: TemplateTracking(healthy_template(), period=120.0 / cadence),
        "path": lambda: PathTracking(healthy_template()),
        "none": Transparent,
    }
    if kind not in corrections:
        raise InputError(f"controller: unknown kind {kind!r} (nullspace, template, path, none)")
    return Controller(corrections[kind](), estimator, config)


class _SensorFaults:
    """Injected sensor faults on the controller's input: NaN readings or a frozen (stuck) sensor."""

    def __init__(self, scenario: Scenario) -> None:
        self.nan = [f for f in scenario.faults if f.kind == "sensor-nan"]
        self.stuck = [f for f in scenario.faults if f.kind == "stuck-sensor"]
        self.active = bool(self.nan or self.stuck)  # without them the loop does not call apply
        self._held: tuple[np.ndarray, np.ndarray] | None = None

    def apply(self, t: float, q: np.ndarray, qd: np.ndarray) -> None:
        if any(f.active(t) for f in self.stuck):
            if self._held is None:
                self._held = (q.copy(), qd.copy())
            q[:], qd[:] = self._held
        else:
            self._held = None
        if any(f.active(t) for f in self.nan):
            q[0] = qd[0] = math.nan


class ClosedLoop:
    """One closed-loop run of a scenario with one controller (see the module docstring).

    ``controller``: overrides ``scenario.controller``; ``constraints``: the patient's N_k rows for the
    nullspace controller; ``can_log``: a ``.asc``/``.blf`` path for every frame on the bus.
    """

    def __init__(
        self,
        scenario: Scenario,
        *,
        reference: Any = None,
        controller: str | None = None,
        constraints: ConstraintModel | None = None,
        can_log: str | Path | None = None,
    ) -> None:
        self.scenario = s = scenario
        self.kind = controller or s.controller
        pathology = None if s.pathology == "none" else f"{s.pathology}:{s.severity:g}"
        self.patient = PatientSim(
            s.subject,
            pathology,
            cadence=s.cadence_at(0.0),
            seed=s.seed,
            physics_dt=s.physics_dt,
            strength=s.strength,
            policy=s.policy,
            style=s.style,
        )
        bus_config = dict(s.bus)
        if bus_config.get("interface") in ("exoctrl-sim", "virtual"):
            bus_config.setdefault("preserve_timestamps", True)  # frames keep the simulated send time
        self.can = can_config({"bus": bus_config})
        drop = next((f.value for f in s.faults if f.kind == "drop"), 0.0)
        late = next((f.value for f in s.faults if f.kind == "late"), 0.0) / 1000.0
        silences = [(f.at, f.duration) for f in s.faults if f.kind == "bus-silence"]
        self._host_raw = self._drive_raw = self._garbage_bus = self.log = None  # what close() may find open
        try:
            self._host_raw = open_bus(bus_config)
            self._drive_raw = open_bus(bus_config)
            self.host_tx = FaultyBus(self._host_raw, seed=s.seed, drop=drop, delay=late, silences=silences)
            self.drive_tx = FaultyBus(self._drive_raw, seed=s.seed + 1, drop=drop, delay=late, silences=silences)
            # Without a configured bus fault the injectors would only forward each frame (and release nothing): the
            # host and the drives then send on their buses directly, a few us a tick less; the frames are the same.
            self.injects_bus_faults = bool(drop or late or silences)
            self.host = JointBus(self.host_tx if self.injects_bus_faults else self._host_raw, self.can)
            self.host_rx = SyncDispatcher(self._host_raw, [self.host])
            drive = DriveConfig(safe_damping=self.can.safe_damping, damping_max=self.can.damping_max)
            self.drives = DriveArray(self.drive_tx if self.injects_bus_faults else self._drive_raw, self.can, drive)
            self.garbage_rate = sum(f.value for f in s.faults if f.kind == "garbage")
            self._garbage_bus = open_bus(bus_config) if self.garbage_rate > 0 else None
            # the rogue node reads nothing, but its receive queue must not grow with every frame of the run
            self._garbage_rx = SyncDispatcher(self._garbage_bus, []) if self._garbage_bus is not None else None
            self._rng = np.random.default_rng(s.seed + 2)
            gains = dict(s.gains)
            gains.setdefault("dt", s.physics_dt)
            # the drives apply the command against their own velocity, the controller's is the CAN feedback's: the
            # torque bound leaves room for the two steps' rounding (AssistConfig.velocity_tolerance)
            gains.setdefault("velocity_tolerance", velocity_tolerance(self.host.messages))
            self.config = AssistConfig.from_mapping(gains)
            self.controller = build_controller(
                self.kind, self.config, reference=reference, constraints=constraints, cadence=s.cadence_at(0.0)
            )
            self.log = BusLog(bus_config, can_log) if can_log else None
        except BaseException:  # a bus, the controller or the log that fails to open: close what did
            self.close()
            raise
        self.sensor_faults = _SensorFaults(s)
        self.watchdog_timeout = drive.watchdog_timeout
        self.silences = silences

    def close(self) -> None:
        """Shut the buses down and finish the CAN log; harmless when called again."""
        try:
            for bus in (self._host_raw, self._drive_raw, self._garbage_bus):
                if bus is not None:
                    bus.shutdown()
        finally:
            if self.log is not None:
                self.log.close()

    def __enter__(self) -> ClosedLoop:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def run(self, *, on_tick: Callable[[int, int], None] | None = None) -> RunResult:
        """Run the closed loop for the scenario's duration, one tick per ``physics_dt``.

        The ticks go through ``RealTimeLoop`` offline, on its simulated clock. Each tick: the host receives
        the drives' feedback (and clears a tripped watchdog once feedback is fresh again), the controller
        steps on it, the host sends the four commands through the fault injector, the drives receive them
        and apply their torque law, MuJoCo steps the patient by ``physics_dt``, the drives publish their
        feedback, the CAN log records, the trace gets one row.

        Parameters
        ----------
        on_tick : callable, optional
            ``on_tick(i, n_ticks)`` after every tick (e.g. progress).

        Returns
        -------
        RunResult
            The trace trimmed to the ticks that ran and the run's statistics; the buses and the log are
            closed.

        Notes
        -----
        Ctrl-C (SIGINT, or a ``KeyboardInterrupt`` from ``on_tick``) stops early and still returns (and logs)
        what ran (``interrupted``); any other exception closes the buses and the log, then propagates.
        """
        s, patient, controller, host, drives = self.scenario, self.patient, self.controller, self.host, self.drives
        dt = s.physics_dt
        n_ticks = int(round(s.duration / dt))
        tr = Trace.empty(n_ticks)
        sensors = ctl.Sensors()
        state = patient.reset()
        host.start(0.0)
        drives.publish(0.0, state.q, state.qd)
        cadence = s.cadence_at(0.0)
        timeout = self.can.feedback_timeout
        recover_after = int(round(WATCHDOG_RECOVERY_DELAY / dt))
        healthy, recoveries = 0, 0
        fb = host.feedback(0.0)  # filled in place each tick
        # Everything the tick calls, bound once (a benchmark may have wrapped some of them in timers before the
        # run), and the trace's columns: attribute look-ups cost as much as some of the calls at 1 kHz.
        schedule = bool(s.schedule)
        host_poll, feedback, send_commands = self.host_rx.poll, host.feedback, host.send_commands
        releases = (self.host_tx.release, self.drive_tx.release) if self.injects_bus_faults else ()
        drives_poll, drives_update, publish = drives.poll, drives.update, drives.publish
        controller_step, patient_step = controller.step, patient.step
        sensor_faults = self.sensor_faults.apply if self.sensor_faults.active else None
        garbage = self._garbage_bus.send if self._garbage_bus is not None else None
        log_poll = self.log.poll if self.log is not None else None
        s_q, s_qd, s_contact = sensors.q, sensors.qd, sensors.contact
        estimator = controller.estimator
        columns = (tr.q, tr.qd, tr.contact, tr.torque, tr.delta_u, tr.velocity_cmd, tr.foot_x, tr.constraint_true)
        t_q, t_qd, t_contact, t_torque, t_delta_u, t_velocity, t_foot_x, t_constraint = columns
        t_time, t_faults, t_phase, t_valid, t_true, t_safe = (
            tr.time,
            tr.faults,
            tr.phase_est,
            tr.phase_valid,
            tr.phase_true,
            tr.drive_safe,
        )
        t_demand, t_damping = tr.torque_demand, tr.damping_cmd

        def tick(t: float) -> None:
            nonlocal state, cadence, healthy, recoveries
            i = tr.n
            if schedule:
                want = s.cadence_at(t)
                if want != cadence:
                    patient.set_cadence(want)
                    cadence = want
            host_poll(t)
            feedback(t, fb)
            # a drive's watchdog tripped, and every joint's feedback is fresh again (four values: plain Python; a
            # fresh joint with a latched fault has status "fault", so the usual tick stops at the first test)
            if (
                "fault" in fb.status
                and any(f & FAULT_WATCHDOG for f in fb.faults.tolist())
                and all(a <= timeout for a in fb.age.tolist())
            ):
                healthy += 1
                if healthy >= recover_after:
                    host.clear_faults(t)
                    recoveries += 1
                    healthy = 0
            else:
                healthy = 0
            sensors.t = t
            s_q[:] = fb.position
            s_qd[:] = fb.velocity
            if sensor_faults is not None:
                sensor_faults(t, s_q, s_qd)
            s_contact[:] = state.contact
            cmd = controller_step(sensors)
            send_commands(cmd.mode, cmd.velocity, cmd.damping, cmd.torque_ff, t)
            for release in releases:
                release(t)
            if garbage is not None:
                for msg in random_frames(
                    self._rng, int(self._rng.poisson(self.garbage_rate * dt)), ids=GARBAGE_IDS, t0=t
                ):
                    garbage(msg)
                self._garbage_rx.poll(t)
            drives_poll(t)
            tau = drives_update(t, state.q, state.qd)
            t_time[i], t_q[i], t_qd[i], t_contact[i] = t, state.q, state.qd, state.contact
            t_torque[i], t_delta_u[i], t_velocity[i] = tau, cmd.delta_u, cmd.velocity
            t_faults[i], t_phase[i] = cmd.faults, cmd.phase
            t_valid[i] = estimator.estimate.valid
            t_true[i], t_safe[i] = state.phase, drives.safe
            t_foot_x[i] = state.foot_pos[:, 0]
            t_constraint[i] = state.A
            t_demand[i], t_damping[i] = drives.demand, cmd.damping
            tr.n = i + 1
            state = patient_step(tau)
            publish(t + dt, state.q, state.qd)
            if log_poll is not None:
                log_poll(t)
            if on_tick is not None:
                on_tick(i, n_ticks)

        # SIGINT stops the run after the current tick only where it would have raised KeyboardInterrupt anyway
        # (Python's default handler): an ignored or a custom handler is left as it is; SIGTERM is never taken, so
        # a pool's terminate still ends a worker that runs a walk (``sim.tune_backends``)
        takes_sigint = signal.getsignal(signal.SIGINT) is signal.default_int_handler
        loop = RealTimeLoop(dt, offline=True, signals=(signal.SIGINT,) if takes_sigint else ())
        wall0 = time.perf_counter()
        try:  # on every exit path no bus is left open and the log is complete up to the last tick that ran
            try:
                interrupted = loop.run(tick, n_ticks=n_ticks).stopped_by == "SIGINT"
            except KeyboardInterrupt:
                interrupted = True
            wall = time.perf_counter() - wall0
            trace = tr.trimmed()
            return RunResult(
                scenario=s,
                controller=self.kind,
                trace=trace,
                controller_stats=controller.stats(),
                host_status=host.status(),
                drive_status=drives.status(),
                bus_faults=dict(self.host_tx.counters),
                watchdog=watchdog_report(trace, self.silences, self.watchdog_timeout, dt),
                wall_seconds=wall,
                interrupted=interrupted,
                log_path=self.log.path if self.log else None,
                watchdog_recoveries=recoveries,
            )
        finally:
            self.close()


def watchdog_report(trace: Trace, silences: list[tuple[float, float]], timeout: float, dt: float) -> dict[str, Any]:
    """Report, per injected bus silence, whether every drive reached its safe state and how late.

    The lateness is counted from the watchdog deadline (the last command before the silence + ``timeout``),
    in ms and ticks.
    """
    events = []
    for start, duration in silences:
        before = np.flatnonzero(trace.time < start)
        if before.size == 0:
            continue
        deadline = trace.time[before[-1]] + timeout  # last command frame went out at the tick before
        window = (trace.time >= start) & (trace.time < start + duration)
        safe_at = []
        for j in range(len(JOINTS)):
            hit = np.flatnonzero(window & trace.drive_safe[:, j])
            safe_at.append(float(trace.time[hit[0]]) if hit.size else math.nan)
        latest = max(safe_at)
        latency = latest - deadline if math.isfinite(latest) else math.nan
        events.append(
            {
                "start": start,
                "duration": duration,
                "deadline": deadline,
                "safe": bool(all(math.isfinite(x) for x in safe_at)),
                "latency_ms": latency * 1e3 if math.isfinite(latency) else None,
                "latency_ticks": round(latency / dt) if math.isfinite(latency) else None,
                "expected": duration > timeout,
            }
        )
    expected = [e for e in events if e["expected"]]
    latencies = [e["latency_ms"] for e in expected if e["latency_ms"] is not None]
    return {
        "events": events,
        "silences": len(expected),
        "safe": sum(e["safe"] for e in expected),
        "max_latency_ms": max(latencies) if latencies else None,
        "timeout_ms": timeout * 1e3,
    }


def calibrate_constraints(
    trace: Trace,
    boundaries: tuple[float, ...],
    *,
    method: str = "kinematic",
    subject: str = "S1",
    settle: float = 2.0,
    subsample: int = 10,
    random_state: int = 0,
    segment_length_error: float | None = None,
) -> PhaseConstraints | LegChainConstraints:
    """Calibrate the patient's constraint row a_k per leg and phase from an unassisted walk in the device.

    It uses only what the controller measured (joint angles, velocities, its own phase estimate).

    ``method="kinematic"`` (default): the task of each phase is known (stance: ankle moves with the belt;
    pre/initial swing: clearance; terminal swing: placement), so a_k(x) is the unit row of the ankle
    Jacobian at the leg's current state, from the device's own planar leg model with the subject's
    *nominal* anthropometry (``sim.anthropometry.nominal_leg_chain``: measured leg length, Winter's segment
    ratios, a ``segment_length_error``, default 5 %; ``LegChainConstraints``, whose ``rows_`` are the phase
    means over the walk), never the simulator's model of the subject. The walk only checks that every phase
    was seen.
    ``method="simulator-model"``: the same with the simulator's own Pinocchio model of the subject (exact
    segment lengths): what a device cannot have; kept to measure the cost of the nominal model.
    ``method="algorithm2"``: the seed paper's way, Eq. 5 then Eq. 8 on the walk (Algorithm 2 steps 3-4);
    it needs a walk whose task policy b varies (a cadence sweep) and is reported against ground truth in
    the README. ``subsample``: ticks per sample (1 kHz -> 100 Hz, like the gait recordings).
    """
    keep = (trace.time >= settle) & trace.phase_valid & ((trace.faults & ctl.SAFE_STATE_FAULTS) == 0)
    idx = np.flatnonzero(keep)[::subsample]
    if idx.size < 200:
        raise InputError(f"calibration walk too short: {idx.size} usable samples after {settle} s (need 200)")
    if method == "algorithm2":
        return PhaseConstraints.from_calibration(
            trace.q[idx], trace.qd[idx], trace.phase_est[idx], boundaries, random_state=random_state
        )
    if method == "kinematic":
        from exoctrl.sim.anthropometry import DEFAULT_SEGMENT_ERROR, nominal_leg_chain

        error = DEFAULT_SEGMENT_ERROR if segment_length_error is None else segment_length_error
        return LegChainConstraints.from_walk(
            nominal_leg_chain(subject, error), trace.q[idx], trace.phase_est[idx], boundaries
        )
    if method != "simulator-model":
        raise InputError(f"calibration method {method!r}: use 'kinematic', 'algorithm2' or 'simulator-model'")
    from exoctrl.sim.world import subject_dynamics

    return PhaseConstraints.from_foot_jacobian(
        subject_dynamics(subject), trace.q[idx], trace.phase_est[idx], boundaries
    )
