"""The simulation default ``exoctrl-sim`` changes nothing but speed: the same scenario and seed over
python-can's ``virtual`` interface and over ``exoctrl-sim`` give the same trace tick for tick, the same
counters and the same CAN log, frame for frame."""

from __future__ import annotations

import can
import numpy as np
from exoctrl.sim.closed_loop import ClosedLoop
from exoctrl.sim.scenario import scenario_from_dict


def _run(tmp_path, interface):
    s = scenario_from_dict(
        {
            "duration": 5.0,
            "seed": 4,
            "patient": {"subject": "S3", "pathology": "stiff-knee"},
            "controller": {"kind": "path"},
            "faults": ["drop:0.02", "garbage:300", "late:2"],
            "bus": {"interface": interface, "channel": f"equivalence-{interface}", "fd": True},
        }
    )
    path = tmp_path / f"{interface}.blf"
    return ClosedLoop(s, can_log=path).run(), path


def test_exoctrl_sim_and_virtual_give_the_same_run(tmp_path):
    a, log_a = _run(tmp_path, "virtual")
    b, log_b = _run(tmp_path, "exoctrl-sim")
    assert a.trace.n == b.trace.n == 5000
    for name, value in a.trace.__dict__.items():
        if isinstance(value, np.ndarray):
            np.testing.assert_array_equal(value, getattr(b.trace, name), err_msg=name)
    assert a.host_status["counters"] == b.host_status["counters"]
    assert a.drive_status == b.drive_status
    assert a.bus_faults == b.bus_faults and a.bus_faults["dropped"] > 0
    assert a.host_status["counters"]["rejected"] > 0  # the garbage frames reached the host and were rejected
    frames_a, frames_b = list(can.LogReader(str(log_a))), list(can.LogReader(str(log_b)))
    assert len(frames_a) == len(frames_b) > 40000
    for x, y in zip(frames_a, frames_b):
        assert x.equals(y, timestamp_delta=0, check_channel=False)
