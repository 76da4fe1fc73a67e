"""Closed loop through the CAN bus with a real MuJoCo model: host -> virtual bus -> drives -> MuJoCo -> drives ->
bus -> host, on one simulated clock at 1 kHz."""

from __future__ import annotations

import math

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from exoctrl.sim.drives import DriveArray  # noqa: E402

from exoctrl.can import JointBus, Mode, SyncDispatcher, can_config, open_bus  # noqa: E402
from exoctrl.can.faults import random_frames  # noqa: E402
from exoctrl.joints import JOINTS  # noqa: E402

DT = 0.001
MASS, LC, G = 1.0, 0.2, 9.81  # link mass, hinge-to-centre-of-mass distance, gravity


def pendulums_mjcf() -> str:
    """Four hanging pendulums, one per exo joint (hinge about y), capsule links 0.4 m, 1 kg, COM at 0.2 m."""
    bodies = "".join(
        f'<body name="{j}_link" pos="{0.5 * i} 0 1"><joint name="{j}" type="hinge" axis="0 1 0" '
        f'range="-1.5 2.5" limited="true" armature="0.01"/>'
        f'<geom type="capsule" fromto="0 0 0 0 0 -0.4" size="0.02" mass="{MASS}"/></body>'
        for i, j in enumerate(JOINTS)
    )
    motors = "".join(f'<motor joint="{j}" gear="1" ctrllimited="true" ctrlrange="-40 40"/>' for j in JOINTS)
    return (
        f'<mujoco><compiler angle="radian"/><option timestep="{DT}" gravity="0 0 -{G}" integrator="implicitfast"/>'
        f"<worldbody>{bodies}</worldbody><actuator>{motors}</actuator></mujoco>"
    )


AMPLITUDE = np.array([0.6, 0.8, 1.0, 1.2])  # rad/s
FREQ = 0.5  # Hz


def run(seed: int, seconds: float = 2.0, garbage_per_s: float = 100.0) -> dict:
    """The runner order documented in sim.drives; random garbage frames and the start pose from the seed."""
    rng = np.random.default_rng(seed)
    cfg = can_config(
        {
            "bus": {
                "interface": "virtual",
                "channel": f"exoctrl-mujoco-{seed}-{rng.integers(1 << 30)}",
                "preserve_timestamps": True,
            }
        }
    )
    host_bus, drive_bus, rogue = (open_bus(cfg.bus) for _ in range(3))
    try:
        model = mujoco.MjModel.from_xml_string(pendulums_mjcf())
        data = mujoco.MjData(model)
        data.qpos[:] = 0.3 + rng.uniform(-0.05, 0.05, 4)
        mujoco.mj_forward(model, data)
        host = JointBus(host_bus, cfg)
        host_rx = SyncDispatcher(host_bus, [host])
        drives = DriveArray(drive_bus, cfg)
        n = int(round(seconds / DT))
        n_garbage = rng.poisson(garbage_per_s * DT, n)
        trace = {k: np.zeros((n, 4)) for k in ("q", "qd", "v_cmd", "tau", "fb_q")}
        drives.publish(0.0, data.qpos, data.qvel)
        for k in range(n):
            t = k * DT
            for m in random_frames(rng, int(n_garbage[k]), t0=t):
                rogue.send(m)
            host_rx.poll(t)
            fb = host.feedback(t)
            v_cmd = AMPLITUDE * math.sin(2 * math.pi * FREQ * t)
            tau_ff = MASS * G * LC * np.sin(fb.position)  # gravity compensation from the fed-back angle
            host.send_commands(Mode.VELOCITY, v_cmd, 8.0, tau_ff, t)
            drives.poll(t)
            tau = drives.update(t, data.qpos, data.qvel)
            data.ctrl[:] = tau
            mujoco.mj_step(model, data)
            drives.publish(t + DT, data.qpos, data.qvel)
            trace["q"][k], trace["qd"][k], trace["v_cmd"][k] = data.qpos, data.qvel, v_cmd
            trace["tau"][k], trace["fb_q"][k] = tau, fb.position
        trace["host"] = host.counters
        trace["drives"] = [d.counters for d in drives.nodes]
        trace["drives_foreign"] = drives.foreign
        return trace
    finally:
        for b in (host_bus, drive_bus, rogue):
            b.shutdown()


@pytest.fixture(scope="module")
def runs():
    return run(7), run(7), run(8)


def test_joints_track_the_commanded_velocity_through_the_bus(runs):
    tr = runs[0]
    settle = 200  # ticks
    err = tr["qd"][settle:] - tr["v_cmd"][settle:]
    rms = np.sqrt(np.mean(err**2, axis=0))
    # velocity loop D = 8 on I ~ 0.06 kg m^2: time constant ~ 8 ms, plus 1 ms torque lag and one tick on the bus
    assert np.all(rms < 0.03), rms  # measured 0.009..0.018 rad/s (error ~ amplitude x lag)
    assert np.all(np.abs(err).max(axis=0) < 0.05)
    # the fed-back position is MuJoCo's, one tick old, to the frame's 1e-4 rad resolution
    assert np.allclose(tr["fb_q"][1:], tr["q"][:-1], atol=6e-5)
    assert np.all(np.abs(tr["tau"]) <= 40.0)
    # garbage was really on the bus, and rejected or ignored
    assert tr["host"]["unknown_id"] > 50 and tr["drives_foreign"] > 50
    assert tr["host"]["host_safe_events"] == 0 and all(c["watchdog_events"] == 0 for c in tr["drives"])


def test_same_seed_same_trace(runs):
    a, b, c = runs
    for key in ("q", "qd", "tau", "fb_q"):
        assert np.array_equal(a[key], b[key]), key
    assert a["host"] == b["host"] and a["drives"] == b["drives"]
    assert not np.array_equal(a["q"], c["q"])  # another seed: another start pose and garbage
