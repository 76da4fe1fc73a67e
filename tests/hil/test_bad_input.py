"""Bad input to ``exoctrl run`` / ``exoctrl patient``: one line naming it, exit 2, no command frame sent."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time

import can
import pytest

pytest.importorskip("can_remote")

from exoctrl.can.hil import Processes, free_port, remote_url  # noqa: E402
from exoctrl.can.messages import default_dbc_path  # noqa: E402

COMMAND_IDS = {0x000, 0x101, 0x102, 0x103, 0x104}


def _exoctrl(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "exoctrl.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        stdin=subprocess.DEVNULL,
    )


def _one_line(proc: subprocess.CompletedProcess, *needles: str) -> None:
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]


def test_unknown_interface():
    _one_line(_exoctrl("run", "--bus", "nosuchcan:0", "--controller", "template"), "nosuchcan")
    _one_line(_exoctrl("patient", "--bus", "nosuchcan:0", "--duration", "1"), "nosuchcan")


def test_realtime_priority_out_of_range(tmp_path):
    bus = f"exoctrl-unix:{tmp_path / 'bus'}"
    _one_line(
        _exoctrl("run", "--bus", bus, "--controller", "template", "--realtime-priority", "100"),
        "--realtime-priority",
        "100",
    )
    _one_line(
        _exoctrl("patient", "--bus", bus, "--duration", "1", "--realtime-priority", "-1"), "--realtime-priority", "-1"
    )


def test_channel_that_cannot_be_opened():
    port = free_port()  # nothing listens there
    _one_line(_exoctrl("run", "--bus", f"remote:{remote_url(port)}", "--controller", "template"), "remote", str(port))


def test_dbc_without_footswitch(tmp_path):
    text = default_dbc_path().read_text()
    start = text.index("BO_ 496 FootSwitch")
    end = text.index("BO_ 1537", start)
    dbc = tmp_path / "old.dbc"
    dbc.write_text(text[:start] + text[end:])
    _one_line(
        _exoctrl("run", "--bus", "virtual:x", "--controller", "template", "--dbc", str(dbc)), "FootSwitch", "old.dbc"
    )


def test_calibration_for_another_subject(tmp_path):
    cal = tmp_path / "cal.json"
    cal.write_text(json.dumps({"format": "exoctrl-calibration-1", "subject": "S3", "rows": [[[1, 0]] * 3] * 2}))
    _one_line(
        _exoctrl(
            "run", "--bus", "virtual:x", "--patient", "S6", "--controller", "nullspace", "--calibration-file", str(cal)
        ),
        "cal.json",
        "S3",
    )


def test_missing_drives_and_wrong_node_id_send_no_command(tmp_path):
    procs = Processes(tmp_path)
    port = free_port()
    listener = None
    try:
        procs.server(port)
        url = remote_url(port)
        listener = can.Bus(interface="remote", channel=url, fd=True)
        stop = threading.Event()

        def wrong_drive() -> None:  # a drive that answers as node 5 instead of 1..4
            while not stop.is_set():
                listener.send(can.Message(arbitration_id=0x705, data=b"\x01\x00", is_extended_id=False))
                time.sleep(0.05)

        sender = threading.Thread(target=wrong_drive, daemon=True)
        sender.start()
        try:
            proc = _exoctrl("run", "--bus", f"remote:{url}", "--controller", "template", "--wait", "1.5")
        finally:
            stop.set()
            sender.join(5)
        _one_line(proc, "hip_l (node 1)", "knee_r (node 4)", "[5]")
        ids = set()
        while (msg := listener.recv(timeout=0.2)) is not None:
            ids.add(msg.arbitration_id)
        assert not ids & COMMAND_IDS, sorted(hex(i) for i in ids)
    finally:
        if listener is not None:
            listener.shutdown()
        procs.close()
