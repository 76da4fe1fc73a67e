"""Logging with python-can's writers and offline replay (`exoctrl replay`)."""

from __future__ import annotations

import json

import can
import numpy as np
import pytest
from exoctrl.sim.drives import DriveArray

from exoctrl.can import BusLog, JointBus, Mode, SyncDispatcher
from exoctrl.can.messages import default_message_set
from exoctrl.can.replay import replay_log
from exoctrl.cli import main

DT = 0.001
MS = default_message_set()


def record(buses, path, n_ticks=120):
    """A closed loop with bad frames injected; returns the online counters."""
    cfg, (hb, db, rogue) = buses(None, 3)
    host = JointBus(hb, cfg)
    rx = SyncDispatcher(hb, [host])
    drives = DriveArray(db, cfg)
    q, qd = np.zeros(4), np.zeros(4)
    with BusLog(cfg.bus, path) as log:
        for k in range(n_ticks):
            t = k * DT
            rx.poll(t)
            host.send_commands(Mode.VELOCITY, 0.5, 5.0, 0.0, t)
            if k == 30:  # a command with a broken checksum, and one with a wrong DLC
                good = MS.layouts["Command"].encode({"Mode": 2, "Counter": 3, "Velocity": 1.0}, 0x101)
                rogue.send(
                    can.Message(
                        arbitration_id=0x101, data=good[:7] + bytes((good[7] ^ 1,)), is_extended_id=False, timestamp=t
                    )
                )
                rogue.send(can.Message(arbitration_id=0x102, data=good[:5], is_extended_id=False, timestamp=t))
            if k == 40:  # unknown id and an error frame
                rogue.send(can.Message(arbitration_id=0x555, data=b"\x01\x02", is_extended_id=False, timestamp=t))
                rogue.send(can.Message(is_error_frame=True, timestamp=t))
            drives.poll(t)
            tau = drives.update(t, q, qd)
            qd = qd + DT * (tau - 0.5 * qd) / 0.05
            q = q + DT * qd
            drives.publish(t + DT, q, qd)
            log.poll(t)
        rx.poll(n_ticks * DT)  # the host also takes the last feedback frames
    return host, drives


def record_with_silence(buses, path, drive=None):
    from exoctrl.can.faults import FaultyBus

    cfg, (hb, db) = buses(None, 2)
    host = JointBus(FaultyBus(hb, silences=[(0.0495, 0.03)]), cfg)
    rx = SyncDispatcher(hb, [host])
    drives = DriveArray(db, cfg, drive)
    with BusLog(cfg.bus, path) as log:
        for k in range(100):
            t = k * DT
            rx.poll(t)
            host.send_commands(Mode.VELOCITY, 0.5, 5.0, 0.0, t)
            drives.poll(t)
            drives.update(t, np.zeros(4), np.zeros(4))
            drives.publish(t + DT, np.zeros(4), np.zeros(4))
            log.poll(t)
    return host, drives


@pytest.mark.parametrize("suffix", [".asc", ".blf"])
def test_replay_reproduces_the_online_checks(buses, tmp_path, suffix):
    path = tmp_path / f"session{suffix}"
    host, drives = record(buses, path)
    assert path.is_file() and not list(tmp_path.glob(".*partial*"))  # renamed into place on close
    s = replay_log(path)
    online_drive = {k: sum(d.counters[k] for d in drives.nodes) for k in ("accepted", "rejected", "corrupted")}
    assert s["drives"]["accepted"] == online_drive["accepted"]
    assert s["drives"]["corrupted"] == online_drive["corrupted"] == 2
    assert s["host"]["accepted"] == host.counters["accepted"]
    assert s["error_frames"] == 1 and s["unknown_id_frames"] == 1
    assert s["frames_per_id"]["0x101"]["name"] == "Command/hip_l"
    assert s["frames_per_id"]["0x101"]["count"] == 120 + 1  # the host's 120 and the broken one
    assert s["frames_per_id"]["0x184"]["count"] == 120
    assert s["frames"] == sum(e["count"] for e in s["frames_per_id"].values()) + s["error_frames"]


def test_replay_reports_watchdog_faults_and_callback(buses, tmp_path):
    path = tmp_path / "silence.asc"
    record_with_silence(buses, path)
    seen = []
    s = replay_log(path, on_frame=lambda frame, host: seen.append(frame.kind))
    assert len(seen) == s["frames"]
    assert {f["joint"] for f in s["faults"]} == {"hip_l", "knee_l", "hip_r", "knee_r"}
    assert all(f["fault"] == "watchdog" for f in s["faults"])
    # silence from tick 50: last command at tick 49 -> timeout at tick 59 -> the feedback published then
    # carries the fault (its timestamp is the next tick's time)
    assert all(f["t"] == pytest.approx(0.060) for f in s["faults"])
    audit = s["watchdog_audit"]
    assert audit["silences"] == 4 and audit["safe_within_1_tick"] == 4 and not audit["missed"]


def test_watchdog_audit_catches_a_drive_that_does_not_trip(buses, tmp_path):
    """The log of drives configured with a 50 ms watchdog, audited against the required 10 ms."""
    from exoctrl.sim.drives import DriveConfig

    path = tmp_path / "lazy.asc"
    record_with_silence(buses, path, DriveConfig(watchdog_timeout=0.05))
    audit = replay_log(path)["watchdog_audit"]
    assert audit["safe_within_1_tick"] == 0 and len(audit["missed"]) == 4
    assert {m["joint"] for m in audit["missed"]} == {"hip_l", "knee_l", "hip_r", "knee_r"}
    assert all(m["last_command_t"] == pytest.approx(0.049) for m in audit["missed"])
    assert replay_log(path, watchdog_timeout=0.05)["watchdog_audit"]["silences"] == 0  # 30 ms < 50 ms


def test_replay_cli(buses, tmp_path, capsys):
    path = tmp_path / "cli.asc"
    record(buses, path, n_ticks=20)
    assert main(["replay", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["frames"] > 0 and "frames_per_id" in out
    assert main(["replay", str(path)]) == 0
    assert "Command/hip_l" in capsys.readouterr().out
    assert main(["replay", str(tmp_path / "missing.asc")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "missing.asc" in err
    bad = tmp_path / "notalog.txt"
    bad.write_text("hello")
    assert main(["replay", str(bad)]) == 2
    assert "notalog.txt" in capsys.readouterr().err
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[can]\nfeedback_timeot = 1\n")
    assert main(["replay", str(path), "--config", str(cfg)]) == 2
    assert "feedback_timeot" in capsys.readouterr().err
    assert main(["replay", str(path), "--watchdog-timeout", "-1"]) == 2
    assert "--watchdog-timeout" in capsys.readouterr().err
    cfg.write_text('[can.nodes.knee_l]\nprotocol = "canopen"\n')
    assert main(["replay", str(path), "--config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "can.nodes.knee_l.protocol" in err and "'canopen'" in err
