"""``exoctrl run`` + ``exoctrl patient`` as two processes on python-can-remote's server, all on 127.0.0.1.

Each test starts its own server on a free loopback port, runs the pair for a few seconds and kills every
child in a ``finally``. Behaviour only (commands applied, watchdogs tripped, E-stop seen, a calibration walk's
sound-side reference learnt and saved), never timings.
"""

from __future__ import annotations

import json
import signal
import sys
import time

import can
import pytest

pytest.importorskip("can_remote")

from exoctrl.can.hil import Processes, free_port, remote_url  # noqa: E402

PATIENT_S = 10  # the patient's own duration: it stops by itself


def _last_json(text: str) -> dict:
    lines = [ln for ln in text.splitlines() if ln.startswith("{")]
    assert lines, text[-2000:]
    return json.loads(lines[-1])


def _start_patient(procs, url, *extra, duration=PATIENT_S):
    procs.exoctrl(
        "patient",
        ["patient", "--bus", f"remote:{url}", "--patient", "S6", "--duration", str(duration), "--json", *extra],
    )
    assert procs.wait_for("patient", "exoctrl patient: running", 60), procs.text("patient", "err")


@pytest.fixture
def pair(tmp_path):
    procs = Processes(tmp_path)
    port = free_port()
    try:
        procs.server(port)
        url = remote_url(port)
        _start_patient(procs, url)
        yield procs, url
    finally:
        procs.close()


def _host_args(url, *extra, controller="template", duration=30):
    host = ["run", "--bus", f"remote:{url}", "--patient", "S6", "--controller", controller]
    return [*host, "--duration", str(duration), "--json", *extra]


def _start_host(procs, url, *extra):
    procs.exoctrl("host", _host_args(url, *extra))
    assert procs.wait_for("host", "exoctrl run: assisting", 60), procs.text("host", "err")


def _garbage(url: str, seconds: float) -> list[str]:
    code = (
        "import can, time, numpy as np\n"
        "from exoctrl.can.faults import random_frames\n"
        f"bus = can.Bus(interface='remote', channel={url!r}, fd=True)\n"
        "rng = np.random.default_rng(5)\n"
        "ids = [0x101, 0x102, 0x103, 0x104, 0x181, 0x182, 0x183, 0x184, 0x1F0]\n"
        f"end = time.monotonic() + {seconds}\n"
        "while time.monotonic() < end:\n"
        "    for m in random_frames(rng, 5, ids=ids):\n"
        "        bus.send(m)\n"
        "    time.sleep(0.01)\n"
        "bus.shutdown()\n"
    )
    return [sys.executable, "-c", code]


def test_commands_flow_garbage_is_rejected_and_sigint_stops_with_estop(pair, tmp_path):
    procs, url = pair
    log = tmp_path / "host.blf"
    _start_host(procs, url, "--log", str(log))
    procs.start("garbage", _garbage(url, 1.0))
    assert procs.wait("garbage", 30) == 0, procs.text("garbage", "err")
    time.sleep(1.0)
    procs.signal("host", signal.SIGINT)
    assert procs.wait("host", 30) == 0, procs.text("host", "err")[-2000:]
    host = _last_json(procs.text("host"))
    assert host["stopped_by"] == "SIGINT"
    assert host["ticks"] > 1000 and host["command_frames_sent"] > 4000
    assert host["can"]["estopped"] is True
    assert host["faults"]["frames_rejected"] > 0  # garbage on feedback / foot-switch ids
    assert host["log"] == str(log)
    frames = list(can.LogReader(str(log)))
    estop = [i for i, m in enumerate(frames) if m.arbitration_id == 0x000 and not m.is_error_frame]
    assert estop, "no E-stop frame in the log"
    before = [m for m in frames[: estop[0]] if m.arbitration_id == 0x101][-5:]
    assert before and all(m.data[0] & 0x7 == 1 for m in before)  # the safe command (Damping) came first
    for key in (
        "ticks",
        "overruns",
        "period_p50_ms",
        "period_p99_ms",
        "period_max_ms",
        "faults",
        "watchdog_events",
        "stopped_by",
        "log",
    ):
        assert key in host
    assert procs.wait("patient", 60) == 0, procs.text("patient", "err")[-2000:]
    patient = _last_json(procs.text("patient"))
    assert patient["commands_received"] > 4000  # every drive applied commands
    for joint, d in patient["drives"].items():
        assert d["counters"]["accepted"] > 1000, joint
        assert d["counters"]["estops"] >= 1, joint  # the E-stop frame reached every drive
        assert d["safe"], joint
    assert patient["frames_rejected"] > 0  # garbage on command ids: checksum / counter
    for key in (
        "ticks",
        "commands_received",
        "frames_rejected",
        "watchdog_events",
        "watchdog_latency_ms",
        "lag_p99_ms",
        "summary",
    ):
        assert key in patient
    assert "gps_normative" in patient["summary"]


def test_host_sigkill_trips_every_drive_watchdog(pair):
    procs, url = pair
    _start_host(procs, url)
    time.sleep(1.0)
    procs.signal("host", signal.SIGKILL)
    procs.wait("host", 10)
    assert procs.wait("patient", 60) == 0, procs.text("patient", "err")[-2000:]
    patient = _last_json(procs.text("patient"))
    for joint, d in patient["drives"].items():
        assert d["counters"]["watchdog_events"] >= 1, joint
        assert d["counters"]["estops"] == 0, joint  # nobody sent an E-stop: the watchdog did it
        assert d["safe"], joint
    assert patient["watchdog_events"] >= 4
    assert patient["watchdog_latency_ms"] is not None


def test_patient_killed_host_flags_stale_feedback_and_stops(pair):
    procs, url = pair
    _start_host(procs, url)
    time.sleep(1.0)
    procs.signal("patient", signal.SIGKILL)
    assert procs.wait("host", 30) == 1
    host = _last_json(procs.text("host"))
    assert host["stopped_by"] == "stale-feedback"
    assert host["faults"]["host_safe_events"] >= 1  # safe commands went out before the stop
    assert host["can"]["estopped"] is True


def test_bridge_killed_both_stop_with_bus_error_and_report(pair):
    procs, url = pair
    _start_host(procs, url)
    time.sleep(0.5)
    procs.signal("server", signal.SIGKILL)
    assert procs.wait("host", 30) == 1
    host = _last_json(procs.text("host"))
    assert host["stopped_by"] == "bus-error" and host["bus_error"]
    assert procs.wait("patient", 30) == 0
    patient = _last_json(procs.text("patient"))
    assert patient["stopped_by"] == "bus-error" and patient["commands_received"] > 0


# The host walks 8 s unassisted and, in a separate process while the walk goes on, completes the reference from it:
# the sound-side reference learnt from the right leg, or the shipped reference with the right leg's deadband (the
# default band); it saves that beside the calibration and assists with it; the saved pair loads again.
CALIBRATION_S = 8


@pytest.mark.parametrize(
    "path, key", [("sound-side", "sound_side_reference"), ("default", "band_reference")], ids=["sound-side", "band"]
)
def test_run_completes_saves_and_reloads_the_reference_of_its_calibration_walk(tmp_path, path, key):
    import numpy as np
    from exoctrl.sim.rehab import load_reference, reference_digest
    from exoctrl.sim.scenario import scenario_from_dict

    from exoctrl.commands.run import load_calibration
    from exoctrl.errors import InputError

    cal = tmp_path / "cal.json"
    procs = Processes(tmp_path)
    port = free_port()
    try:
        procs.server(port)
        url = remote_url(port)
        _start_patient(procs, url, "--pathology", "stiff-knee", duration=40)
        learn = ["--reference", path, "--calibration", str(CALIBRATION_S), "--save-calibration", str(cal)]
        procs.exoctrl("host", _host_args(url, *learn, controller="nullspace", duration=CALIBRATION_S + 14))
        assert procs.wait("host", 120) == 0, procs.text("host", "err")[-3000:]
        host = _last_json(procs.text("host"))
        assert "exoctrl run: assisting" in procs.text("host", "err")
    finally:
        procs.close()
    assert host["stopped_by"] == "duration" and host["calibration_file"] == str(cal)
    saved = json.loads(cal.read_text())
    assert (tmp_path / saved[key]["file"]).is_file()

    scenario = scenario_from_dict({"patient": {"subject": "S6"}, "reference": {"path": path}})
    base = load_reference(path)
    rows, learnt = load_calibration(str(cal), scenario, base, reference_digest(path))
    assert "right leg" in learnt.metadata["band"]
    assert (learnt.metadata.get("sound_side") == "right") == (path == "sound-side")
    assert learnt.nullspace_band.shape == base.nullspace_band.shape
    assert not (learnt.nullspace_band == base.nullspace_band).all()  # its own band, not the population's
    if path == "default":  # the shipped policy itself, only its band replaced
        x = np.array([[0.3, 0.2], [0.1, 0.6], [-0.1, 0.1]])  # hip, knee (rad)
        np.testing.assert_array_equal(learnt.predict(x), base.predict(x))
        # with the band the reference file learnt, the calibration's reference is not needed and not loaded
        learnt_band = scenario_from_dict({"patient": {"subject": "S6"}, "reference": {"band": "learnt"}})
        assert load_calibration(str(cal), learnt_band, base, reference_digest(path))[1] is None
    # a reference file that is not the one the calibration saved is refused
    ref = tmp_path / saved[key]["file"]
    ref.write_bytes(ref.read_bytes() + b"\0")
    with pytest.raises(InputError, match=f"{key}: .* is not the file this calibration saved"):
        load_calibration(str(cal), scenario, base, reference_digest(path))
    ref.unlink()
    with pytest.raises(InputError, match=f"{key}: the reference completed in the walk is missing"):
        load_calibration(str(cal), scenario, base, reference_digest(path))
