"""Bad input on the bus: random frames, reserved patterns, bursts, reordering, duplicates, a stuck sender.

Invariants checked after every batch: nothing raises; every drive's applied command and output torque
are inside the joint's limits; every received frame is accounted for exactly once in the counters."""

from __future__ import annotations

import math
import struct

import can
import numpy as np
import pytest
from exoctrl.sim.drives import DriveArray, DriveConfig
from hypothesis import given, settings
from hypothesis import strategies as st

from exoctrl.can import JointBus, Mode, SyncDispatcher
from exoctrl.can.faults import random_frames
from exoctrl.can.messages import default_message_set, frame_checksum
from exoctrl.joints import DEFAULT_LIMITS

DT = 0.001
MS = default_message_set()
OUR_IDS = [MS.frame_id(k, n) for k in ("Command", "Parameter", "Feedback", "Heartbeat") for n in range(1, 5)]


def assert_within_limits(drives: DriveArray, tau: np.ndarray) -> None:
    for d, t in zip(drives.nodes, tau):
        lim = DEFAULT_LIMITS[d.node.joint]
        kp, p, kd, vdes, tff = d.command
        assert abs(t) <= lim.torque_max and abs(d.tau_ref) <= lim.torque_max
        assert 0.0 <= d.torque_limit <= lim.torque_max
        assert kp == 0.0 and 0.0 <= kd <= d.config.damping_max
        assert abs(vdes) <= lim.velocity_max and abs(tff) <= lim.torque_max
        assert math.isfinite(t)


def assert_accounted(host: JointBus, drives: DriveArray) -> None:
    for d in drives.nodes:
        c = d.counters
        assert c["frames_rx"] == c["accepted"] + c["rejected"] + c["resync"] + c["special"] + c["estops"]
    c = host.counters
    assert c["frames_rx"] == c["accepted"] + c["rejected"] + c["resync"] + c["unknown_id"] + c["estops_seen"]


def valid_checksum_frames(rng: np.random.Generator, n: int) -> list[can.Message]:
    """Frames on our ids with random field values, reserved (NaN) patterns and a CORRECT checksum, and
    random counters: these pass the checksum, so the field checks and clamps are what stops them."""
    ids = rng.choice([i for i in OUR_IDS if i < 0x700], n)
    raw = rng.integers(0, 256, (n, 8), dtype=np.uint8)
    nan_slots = rng.random(n) < 0.2
    out = []
    for i in range(n):
        data = bytearray(raw[i].tobytes())
        kind = MS.classify(int(ids[i]))[0]
        if nan_slots[i]:
            if kind == "Parameter":  # NaN / inf float32 value
                data[2:6] = struct.pack("<f", [math.nan, math.inf, -math.inf][i % 3])
            else:  # the Invalid raw pattern of a 16-bit field
                data[1:3] = b"\x00\x80"
        data[7] = frame_checksum(int(ids[i]), bytes(data[:7]))
        out.append(can.Message(arbitration_id=int(ids[i]), data=bytes(data), is_extended_id=False))
    return out


def make(buses, drive=None):
    cfg, (rogue, hb, db) = buses(None, 3)
    host = JointBus(hb, cfg)
    drives = DriveArray(db, cfg, drive or DriveConfig(watchdog_timeout=0.05))
    return cfg, rogue, host, SyncDispatcher(hb, [host]), drives


def test_100k_random_frames_through_the_bus(buses):
    _, rogue, host, host_rx, drives = make(buses)
    rng = np.random.default_rng(42)
    n = 100_000
    frames = random_frames(rng, n // 2)  # uniform 11-bit ids, DLC 0..8
    frames += random_frames(rng, n // 4, ids=OUR_IDS)  # our ids, random bytes (checksum nearly always wrong)
    frames += valid_checksum_frames(rng, n // 4)
    order = rng.permutation(len(frames))
    per_tick = 100
    q = rng.uniform(-0.5, 2.0, (len(frames) // per_tick, 4))
    qd = rng.uniform(-12, 12, (len(frames) // per_tick, 4))
    estops = 0
    for k in range(len(frames) // per_tick):
        t = k * DT
        for i in order[k * per_tick : (k + 1) * per_tick]:
            m = frames[i]
            m.timestamp = t
            estops += m.arbitration_id == 0
            rogue.send(m)
        drives.poll(t)
        host_rx.poll(t)
        tau = drives.update(t, q[k], qd[k])
        assert_within_limits(drives, tau)
        drives.publish(t + DT)
    assert_accounted(host, drives)
    status = host.status()["counters"]
    dc = drives.status()
    total_drive_rejected = sum(dc[j]["counters"]["rejected"] for j in ("hip_l", "knee_l", "hip_r", "knee_r"))
    # the rejections are visible in the status output, by reason
    assert status["rejected"] > 0 and status["unknown_id"] > 0 and total_drive_rejected > 10_000
    assert sum(dc[j]["counters"]["corrupted"] for j in ("hip_l", "knee_l", "hip_r", "knee_r")) > 10_000
    assert sum(dc[j]["counters"]["clamped"] for j in ("hip_l", "knee_l", "hip_r", "knee_r")) > 0
    assert dc["foreign"] > 10_000
    assert estops > 0 and all(d.counters["estops"] == estops for d in drives.nodes)


@settings(max_examples=300, deadline=None)
@given(
    st.lists(
        st.tuples(st.sampled_from(OUR_IDS + [0x000, 0x555, 0x7FF]), st.binary(max_size=8), st.booleans()),
        min_size=1,
        max_size=40,
    ),
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(allow_nan=True, allow_infinity=True),
)
def test_hypothesis_frames_never_exceed_limits(frames, q, qd):
    _fuzz(frames, q, qd)


@pytest.mark.slow
@settings(max_examples=20_000, deadline=None)
@given(
    st.lists(
        st.tuples(st.sampled_from(OUR_IDS + [0x000, 0x555, 0x7FF]), st.binary(max_size=8), st.booleans()),
        min_size=1,
        max_size=40,
    ),
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(allow_nan=True, allow_infinity=True),
)
def test_hypothesis_frames_never_exceed_limits_full(frames, q, qd):
    _fuzz(frames, q, qd)


def _fuzz(frames, q, qd):
    """Frames handed straight to the listeners (the dispatch path without the bus); ``fix`` = give the
    frame a correct checksum so the field checks are reached."""
    host = JointBus(None)
    drives = DriveArray(None)
    for k, (fid, data, fix) in enumerate(frames):
        if fix and len(data) == 8:
            data = data[:7] + bytes((frame_checksum(fid, data[:7]),))
        msg = can.Message(arbitration_id=fid, data=data, is_extended_id=False, timestamp=k * DT)
        host.set_time(k * DT)
        drives.set_time(k * DT)
        host.on_message_received(msg)
        drives.on_message_received(msg)
        tau = drives.update(k * DT, [q] * 4, [qd] * 4)
        assert_within_limits(drives, tau)
    assert_accounted(host, drives)


def _valid_command(node: int, counter: int, v: float, clear: bool = False) -> can.Message:
    fid = MS.frame_id("Command", node)
    data = MS.layouts["Command"].encode(
        {"Mode": 2, "ClearFault": clear, "Counter": counter % 16, "Velocity": v, "Damping": 5.0}, fid
    )
    return can.Message(arbitration_id=fid, data=data, is_extended_id=False)


def test_burst_reorder_duplicate(buses):
    _, rogue, host, host_rx, drives = make(buses)
    d = drives.nodes[0]
    seq = [_valid_command(1, c, 0.1 * c) for c in range(1, 6)]
    for m in seq[:3]:  # 1 resync, 2 and 3 accepted
        rogue.send(m)
    rogue.send(seq[4])  # 5: jump, 4 counted as lost
    rogue.send(seq[3])  # 4 arrives after 5: late (reordered)
    rogue.send(seq[4])  # 5 again: duplicate
    drives.poll(0.0)
    c = d.counters
    assert (c["resync"], c["accepted"], c["lost"], c["late"], c["duplicated"]) == (1, 3, 1, 1, 1)
    assert d.command[3] == pytest.approx(0.5)  # the newest frame is the one applied
    # a burst of 5000 frames in one tick: all consumed, counted, and the last valid one applied
    burst = [_valid_command(1, c, 1.0 if c < 5005 else 2.0) for c in range(6, 5006)]
    for m in burst:
        rogue.send(m)
    drives.poll(DT)
    assert d.counters["accepted"] == 3 + 5000 and d.command[3] == pytest.approx(2.0)
    assert_within_limits(drives, drives.update(DT, np.zeros(4), np.zeros(4)))


@pytest.mark.parametrize("clear", [False, True])
def test_stuck_sender_never_keeps_a_drive_running(buses, clear):
    """The host stops; something keeps repeating its last command frame (even one with ClearFault=1)."""
    cfg, rogue, host, host_rx, drives = make(buses, DriveConfig())  # 10 ms watchdog
    q, qd = np.zeros(4), np.zeros(4)
    for k in range(5):
        t = k * DT
        host_rx.poll(t)
        host.send_commands(Mode.VELOCITY, 1.0, 5.0, 0.0, t)
        drives.poll(t)
        drives.update(t, q, qd)
        drives.publish(t + DT, q, qd)
    stuck = _valid_command(1, 5, 1.0, clear)
    running = []
    for k in range(5, 200):
        t = k * DT
        stuck.timestamp = t
        rogue.send(stuck)
        drives.poll(t)
        drives.update(t, q, qd)
        running.append(not drives.nodes[0].safe)
    # the stuck frame may count once (counter 5 follows the host's 4), then duplicates only: safe after
    # 10 ms and never applied again, even after the counter resynchronises
    first_safe = running.index(False)
    assert first_safe <= 11 and not any(running[first_safe:])
    c = drives.nodes[0].counters
    assert c["duplicated"] > 150 and c["watchdog_events"] == 1
