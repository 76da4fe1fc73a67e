"""The closed loop through the real python-can virtual bus, real MuJoCo and the real controller."""

import numpy as np
import pytest
from exoctrl.sim.closed_loop import ClosedLoop, calibrate_constraints
from exoctrl.sim.outcomes import left_leg_rows, limit_hits, stride_table, summarise
from exoctrl.sim.rehab import load_reference
from exoctrl.sim.scenario import scenario_from_dict

from exoctrl.control.types import FAULT_NONFINITE
from exoctrl.joints import limit_arrays

BOUNDARIES = (0.0, 0.5, 0.73)


def walk(duration, controller="none", faults=(), seed=0, constraints=None, reference=None, **gains):
    s = scenario_from_dict(
        {
            "duration": duration,
            "seed": seed,
            "faults": list(faults),
            "patient": {"subject": "S2", "pathology": "ankle-mass"},
            "controller": {"kind": controller, **gains},
        }
    )
    return ClosedLoop(s, reference=reference, constraints=constraints).run()


@pytest.fixture(scope="module")
def unassisted():
    return walk(8.0)


@pytest.fixture(scope="module")
def reference():
    return load_reference("default")


def test_transparent_drives_barely_load_the_patient(unassisted):
    # zero correction: velocity set-point = measured velocity, so the drives' torque is only the one-tick lag
    tr = unassisted.trace
    assert np.sqrt(np.mean(tr.torque**2)) < 0.1
    assert unassisted.host_status["counters"]["rejected"] == 0
    assert unassisted.host_status["counters"]["accepted"] >= 4 * (tr.n - 2)


def test_kinematic_calibration_matches_the_true_task_constraint(unassisted):
    tr = unassisted.trace
    rows = calibrate_constraints(tr, BOUNDARIES, subject="S2").rows_
    for leg, shift in ((0, 0.0), (1, 0.5)):
        k = np.searchsorted(BOUNDARIES, (tr.phase_true + shift) % 1.0, side="right") - 1
        for phase in range(3):
            a = tr.constraint_true[(k == phase) & (tr.time > 2.0), leg]
            a = a / np.linalg.norm(a, axis=1, keepdims=True)
            a *= np.where(a[:, :1] < 0, -1.0, 1.0)
            mean = a.mean(axis=0) / np.linalg.norm(a.mean(axis=0))
            angle = np.degrees(np.arccos(min(1.0, abs(mean @ rows[leg, phase]))))
            assert angle < 12.0, (leg, phase, angle)


@pytest.mark.parametrize("shipped", ["default", "per-phase"])  # Eq. 7 pooled, and one pi_k per phase
def test_nullspace_assistance_keeps_the_task_and_the_limits(unassisted, shipped):
    reference = load_reference(shipped)
    assert reference.per_phase == (shipped == "per-phase")
    rows = calibrate_constraints(unassisted.trace, BOUNDARIES, subject="S2")
    run = walk(8.0, "nullspace", constraints=rows, reference=reference, gain=[3.0], deadband_scale=0.3)
    stats = run.controller_stats
    assert stats["qp_solved"] > 1000 and stats["qp_max_eq_residual"] <= 1e-9
    assert np.any(run.trace.delta_u != 0.0)
    hits = limit_hits(run.trace, 10.0)
    assert hits["velocity"] == 0 and hits["range"] == 0
    lim = limit_arrays()
    assert np.all(np.abs(run.trace.torque) <= lim["torque_max"] + 1e-9)
    # the QP keeps the correction's own torque inside the limit; the drives' law (one tick later, on the
    # new velocity) may ask for a little more and is clamped there: those ticks are counted as torque hits
    assert np.all(np.abs(10.0 * run.trace.delta_u) <= lim["torque_max"] + 1e-9)
    over = np.any(np.abs(run.trace.torque_demand) > lim["torque_max"] + 1e-9, axis=1)
    assert hits["torque"] == int(over.sum())
    # the correction lies in each leg's nullspace: its component along the left leg's constraint row (the
    # leg chain's task row at that tick's joint angles) is ~0; the controller saw the angles through the CAN
    # encoding, so the row it used differs from the one at the true angles by < 0.06 deg
    k = np.searchsorted(BOUNDARIES, run.trace.phase_est, side="right") - 1
    d = run.trace.delta_u[:, :2]
    along = np.einsum("ni,ni->n", rows.chains[0].task_rows(run.trace.q[:, :2], k), d)
    assert np.max(np.abs(along) / np.maximum(np.linalg.norm(d, axis=1), 1e-12)) < 1e-3
    base = summarise(unassisted, stride_table(unassisted, reference, left_leg_rows(rows)))
    assisted = summarise(run, stride_table(run, reference, left_leg_rows(rows)))
    assert assisted["apd"] < base["apd"]
    assert abs(assisted["cadence"] - base["cadence"]) / base["cadence"] < 0.02


def test_phase_changes_the_rate_limit_cannot_follow_widen_it_instead_of_failing():
    """S6's stiff knee at gain 3 (10 s, seed 9): with the rate bound hard, phase changes leave the QP no correction
    within the rate limit of the last one (QP failures); by default the same ticks are solved with the rate bound
    widened, and none fails. The jump stays far below the correction's size (0.2 rad/s a tick is the limit)."""
    reference = load_reference("default")

    def scenario(relax):
        return scenario_from_dict(
            {
                "duration": 10.0,
                "seed": 9,
                "patient": {"subject": "S6", "pathology": "stiff-knee"},
                "controller": {"kind": "nullspace", "gain": [3.0], "rate_relaxation": relax},
            }
        )

    baseline = ClosedLoop(scenario(True), reference=reference, controller="none").run()
    rows = calibrate_constraints(baseline.trace, tuple(reference.phase_boundaries), subject="S6", settle=3.0)
    hard = ClosedLoop(scenario(False), reference=reference, constraints=rows).run().controller_stats
    widened = ClosedLoop(scenario(True), reference=reference, constraints=rows).run().controller_stats
    assert hard["qp_failures"] >= 3 and hard["qp_rate_relaxed"] == 0
    assert widened["qp_failures"] == 0 and widened["qp_rate_relaxed"] >= 3
    assert 0.2 < widened["qp_max_rate_jump"] < 1.0 and widened["limit_guard"] == 0


def test_same_seed_same_run():
    a, b = walk(1.5, seed=3), walk(1.5, seed=3)
    assert np.array_equal(a.trace.q, b.trace.q) and np.array_equal(a.trace.torque, b.trace.torque)


def test_bus_silence_puts_every_drive_in_its_safe_state_within_one_tick():
    run = walk(2.0, faults=["bus-silence@1.0:0.05"])
    wd = run.watchdog
    assert wd["silences"] == 1 and wd["safe"] == 1
    assert 0.0 <= wd["max_latency_ms"] <= 1.0 + 1e-9
    assert run.trace.n == 2000  # the run went on
    # once the bus is back the supervisor clears the latched watchdog fault and the drives leave the safe state
    assert run.watchdog_recoveries == 1
    assert not np.any(run.trace.drive_safe[run.trace.time > 1.2])


def test_sensor_nan_gives_a_flagged_safe_command_and_recovers():
    run = walk(2.0, faults=["sensor-nan@1.0:0.02"])
    tr = run.trace
    bad = (tr.time >= 1.0) & (tr.time < 1.02)
    assert np.all(tr.faults[bad] & FAULT_NONFINITE)
    assert np.all(tr.velocity_cmd[bad] == 0.0)
    assert not np.any(tr.faults[tr.time > 1.1] & FAULT_NONFINITE)
    assert run.controller_stats["nonfinite"] == int(bad.sum())


def test_garbage_frames_are_rejected_and_counted():
    run = walk(1.0, faults=["garbage:2000"])
    drives = run.drive_status
    rejected = run.host_status["counters"]["rejected"] + run.host_status["counters"]["unknown_id"] + drives["foreign"]
    assert rejected > 500
    assert limit_hits(run.trace, 10.0) == {"velocity": 0, "torque": 0, "range": 0}


def test_sessions_follow_the_adaptation_model(reference):
    from exoctrl.sim.rehab import run_sessions

    s = scenario_from_dict(
        {
            "duration": 6.0,
            "patient": {"subject": "S2", "pathology": "stiff-knee"},
            "controller": {"kind": "nullspace", "gain": [3.0], "deadband_scale": 0.3},
        }
    )
    result = run_sessions(s, reference, 2, learning_rate=0.5, forgetting=0.1)
    first, second = result["sessions"]
    assert first["gps_own_assisted"] < first["gps_own_unassisted"]
    r = (first["gps_own_unassisted"] - first["gps_own_assisted"]) / first["gps_own_unassisted"]
    assert first["gps_own_reduction"] == pytest.approx(r)
    assert second["severity"] == pytest.approx(1.0 * (1 - 0.5 * r) + 0.1 * (1.0 - 1.0))
    assert second["severity"] < first["severity"] == 1.0


def test_sessions_refuse_a_strapped_mass(reference):
    from exoctrl.sim.rehab import run_sessions

    from exoctrl.errors import InputError

    s = scenario_from_dict({"patient": {"pathology": "ankle-mass"}})
    with pytest.raises(InputError, match="does not adapt"):
        run_sessions(s, reference, 2)


def test_ctrl_c_keeps_and_writes_what_ran(tmp_path, reference):
    import json

    from exoctrl.sim.rehab import run_rehab

    def progress(name, done, total):
        if name == "nullspace" and done >= 2000:
            raise KeyboardInterrupt

    s = scenario_from_dict(
        {"duration": 6.0, "patient": {"subject": "S2", "pathology": "ankle-mass"}, "controller": {"kind": "nullspace"}}
    )
    report = run_rehab(s, reference, out_dir=tmp_path, progress=progress)
    assert report["interrupted"]
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["interrupted"] and metrics["summary"]["duration"] < 2.1
    assert (tmp_path / "can.asc").stat().st_size > 0 and not list(tmp_path.glob(".*partial*"))


def test_an_exception_mid_run_closes_every_bus_and_keeps_a_readable_log(tmp_path):
    import can

    s = scenario_from_dict({"duration": 3.0, "patient": {"subject": "S2"}, "controller": {"kind": "none"}})
    log = tmp_path / "run.asc"
    loop = ClosedLoop(s, can_log=log)
    step, calls = loop.patient.step, []

    def failing_step(tau):
        calls.append(1)
        if len(calls) == 500:
            raise RuntimeError("simulated patient fault")
        return step(tau)

    loop.patient.step = failing_step
    with pytest.raises(RuntimeError, match="simulated patient fault"):
        loop.run()
    assert loop._host_raw._is_shutdown and loop._drive_raw._is_shutdown
    frames = list(can.LogReader(str(log)))
    assert len(frames) > 500 * 4  # at least the command frames of the 500 ticks that ran
    assert not list(tmp_path.glob(".*partial*"))
    loop.close()  # a second close is harmless


def test_a_log_that_cannot_be_opened_leaves_no_bus_open(tmp_path, monkeypatch):
    """The buses open before the log: when the log fails, the constructor closes them before it raises."""
    import exoctrl.sim.closed_loop as closed_loop

    from exoctrl.errors import InputError

    opened = []

    def recording_open_bus(config):
        opened.append(bus := open_bus(config))
        return bus

    open_bus = closed_loop.open_bus
    monkeypatch.setattr(closed_loop, "open_bus", recording_open_bus)
    s = scenario_from_dict({"duration": 6.0, "patient": {"subject": "S2"}, "controller": {"kind": "none"}})
    with pytest.raises(InputError, match="asc or .blf"):
        ClosedLoop(s, can_log=tmp_path / "run.txt")
    assert len(opened) == 2 and all(bus._is_shutdown for bus in opened)


def test_a_real_sigint_stops_at_a_tick_boundary_and_sigterm_is_left_alone(tmp_path):
    """The run goes through ``RealTimeLoop`` (offline): SIGINT stops it after the tick it lands in, the log keeps
    every frame up to there, and SIGTERM keeps its handler (a pool's terminate must still end a worker)."""
    import os
    import signal

    import can

    s = scenario_from_dict({"duration": 3.0, "patient": {"subject": "S2"}, "controller": {"kind": "none"}})
    loop = ClosedLoop(s, can_log=tmp_path / "can.asc")
    sigterm_before, seen = signal.getsignal(signal.SIGTERM), []

    def on_tick(i, n):
        seen.append(signal.getsignal(signal.SIGTERM))
        if i == 699:
            os.kill(os.getpid(), signal.SIGINT)

    run = loop.run(on_tick=on_tick)
    assert run.interrupted and run.trace.n == 700 and len(seen) == 700
    assert all(h is sigterm_before for h in seen)
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored after the run
    frames = list(can.LogReader(str(tmp_path / "can.asc")))
    commands = [m for m in frames if 0x101 <= m.arbitration_id <= 0x104]
    feedback = [m for m in frames if 0x181 <= m.arbitration_id <= 0x184]
    assert len(commands) == 4 * 700 and len(feedback) == 4 * 701  # the whole of the last tick, its feedback too


def test_an_ignored_sigint_stays_ignored():
    """A process that ignores SIGINT (a background job) walks on through one, as before the loop took signals."""
    import os
    import signal

    s = scenario_from_dict({"duration": 0.4, "patient": {"subject": "S2"}, "controller": {"kind": "none"}})
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        run = ClosedLoop(s).run(on_tick=lambda i, n: os.kill(os.getpid(), signal.SIGINT) if i == 100 else None)
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, previous)
    assert not run.interrupted and run.trace.n == 400
