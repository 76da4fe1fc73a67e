"""The FootSwitch frame: sender and host listener through a real python-can bus; bad frames rejected and
counted, stale contact reported; the DBC's FootSwitch entry and a DBC without it."""

from __future__ import annotations

import itertools

import can
import pytest

from exoctrl.can.footswitch import FootSwitches, FootSwitchSender
from exoctrl.can.messages import MessageSet, default_dbc_path, default_message_set
from exoctrl.errors import InputError

_channels = itertools.count()


@pytest.fixture
def buses():
    ch = f"fs-{next(_channels)}"
    a, b = (can.Bus(interface="exoctrl-sim", channel=ch, preserve_timestamps=True) for _ in range(2))
    yield a, b
    a.shutdown()
    b.shutdown()


def _deliver(rx_bus, feet, t):
    feet.set_time(t)
    while (m := rx_bus.recv(0)) is not None:
        feet.on_message_received(m)


def test_contact_flows_and_goes_stale(buses):
    tx, rx = buses
    sender, feet = FootSwitchSender(tx), FootSwitches(timeout=0.010)
    pattern = [(True, False), (True, True), (False, True), (False, False)] * 3
    for k, (left, right) in enumerate(pattern):
        sender.send(left, right, k * 0.001)
        _deliver(rx, feet, k * 0.001)
        if k > 0:  # the first frame only resynchronises the counter
            assert feet.contact(k * 0.001)[:2] == (left, right)
    assert feet.counters["accepted"] == len(pattern) - 1 and feet.counters["resync"] == 1
    assert not feet.stale(0.011) and feet.stale(0.030)
    assert feet.contact(0.030)[2] == pytest.approx(0.030 - 0.011)


def test_bad_frames_are_rejected_and_counted(buses):
    tx, rx = buses
    sender, feet = FootSwitchSender(tx), FootSwitches()
    fid = default_message_set().frame_id("FootSwitch")
    for k in range(3):
        sender.send(True, False, k * 0.001)
        _deliver(rx, feet, k * 0.001)
    good = feet.counters["accepted"]
    tx.send(can.Message(arbitration_id=fid, data=b"\x13\x00", is_extended_id=False, timestamp=0.004))  # CRC wrong
    tx.send(can.Message(arbitration_id=fid, data=b"\x01", is_extended_id=False, timestamp=0.004))  # DLC wrong
    _deliver(rx, feet, 0.004)
    assert feet.counters["corrupted"] == 2
    # a repeated frame: the same counter again
    data = default_message_set().layouts["FootSwitch"].encode_seq((0, 1, 3), fid)  # counter 3 = the last one sent
    tx.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False, timestamp=0.005))
    _deliver(rx, feet, 0.005)
    assert feet.counters["duplicated"] == 1
    assert feet.counters["rejected"] == 3 and feet.counters["accepted"] == good
    assert feet.contact(0.005)[:2] == (True, False)  # never used


def test_dbc_entry_and_a_dbc_without_it(tmp_path):
    ms = default_message_set()
    assert ms.has("FootSwitch") and ms.frame_id("FootSwitch") == 0x1F0
    assert ms.classify(0x1F0) == ("FootSwitch", 0)
    text = default_dbc_path().read_text()
    start = text.index("BO_ 496 FootSwitch")
    old = tmp_path / "old.dbc"
    old.write_text(text[:start] + text[text.index("BO_ 1537", start) :])
    older = MessageSet(old)  # still loads: the frame is optional in a DBC
    assert not older.has("FootSwitch")
    with pytest.raises(InputError, match="FootSwitch"):
        FootSwitches(older)
