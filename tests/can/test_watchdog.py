"""Drive-side watchdog: random host silences, safe state within one tick of the timeout, every time."""

from __future__ import annotations

import pytest
from exoctrl.sim.drives import DriveConfig

from exoctrl.bench.can import watchdog_experiment


@pytest.mark.parametrize(
    "seed, drive",
    [
        (1, DriveConfig()),  # 10 ms, pure damping
        (2, DriveConfig(safe_mode="zero", watchdog_timeout=0.005)),  # 5 ms, zero torque
        (3, DriveConfig(watchdog_timeout=0.020, torque_lag=0.002)),
    ],
)
def test_every_silence_ends_in_the_safe_state_within_one_tick(seed, drive):
    r = watchdog_experiment(40, seed=seed, drive=drive)
    assert r["silences_injected"] == 40
    assert r["silence_ticks_delivered"] == 0  # the injector really silenced the host
    assert r["silences_safe"] == 40 and r["watchdog_latency_ticks"] <= 1
    assert r["premature_trips"] == 0
    assert r["safe_law_violations"] == 0  # while safe, the drive applies exactly the safe law
    # tick by tick: safe exactly from the timeout until the host has cleared the fault after the silence
    assert r["unexpected_safe_ticks"] == 0 and r["unexpected_unsafe_ticks"] == 0


def test_a_silence_shorter_than_the_timeout_does_not_trip():
    from exoctrl.sim.drives import DriveArray

    from exoctrl.can.config import CanConfig
    from exoctrl.can.faults import FaultyBus
    from exoctrl.can.host import JointBus, Mode
    from exoctrl.can.transport import SyncDispatcher, open_bus

    cfg = CanConfig(bus={"interface": "virtual", "channel": "exoctrl-test-short-silence"})
    hb, db = open_bus(cfg.bus), open_bus(cfg.bus)
    try:
        host = JointBus(FaultyBus(hb, silences=[(0.0195, 0.009)]), cfg)  # ticks 20..28 silent: 9 ms
        rx = SyncDispatcher(hb, [host])
        drives = DriveArray(db, cfg)
        for k in range(60):
            t = k * 0.001
            rx.poll(t)
            host.send_commands(Mode.VELOCITY, 0.5, 5.0, 0.0, t)
            drives.poll(t)
            drives.update(t, [0.0] * 4, [0.0] * 4)
            drives.publish(t + 0.001)
            if k > 0:
                assert not drives.safe.any(), k
        # commands at ticks 19 and 29: at every drive update fewer than 10 ms had passed without one
        assert all(d.counters["watchdog_events"] == 0 for d in drives.nodes)
    finally:
        hb.shutdown()
        db.shutdown()


def test_the_log_of_the_experiment_passes_the_offline_watchdog_audit(tmp_path):
    """The same silences re-checked from the CAN log alone (``exoctrl replay``'s audit)."""
    from exoctrl.can.replay import replay_log

    path = tmp_path / "silences.blf"
    online = watchdog_experiment(15, seed=4, log_path=path)
    audit = replay_log(path)["watchdog_audit"]
    assert online["silences_safe"] == 15
    assert audit["silences"] == 15 * 4 and audit["safe_within_1_tick"] == 15 * 4 and not audit["missed"]
    assert audit["latency_ticks_histogram"] == {"0": 60}
