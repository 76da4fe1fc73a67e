"""Outcomes the controller does not optimise, against walks whose answer is known by construction."""

import math

import numpy as np
import pytest
from exoctrl.sim.closed_loop import Trace
from exoctrl.sim.outcomes import changes, foot_events, gait_outcomes, limit_hits, mean_curves, normative_mean

from exoctrl.control.types import FAULT_LIMIT_GUARD
from exoctrl.joints import limit_arrays

DT = 0.001
STRIDE = 1.2  # s
STANCE = 0.62  # fraction of the stride in contact


def synthetic_walk(
    duration=12.0, knee_offset_deg=0.0, right_step=0.6, left_step=0.6, scuffs=(), right_swing=None, bounces=()
):
    """Both legs walk the normative curves exactly (right half a cycle later); contact in the first
    ``STANCE`` of each leg's cycle; ankles placed so each step length is known."""
    n = int(round(duration / DT))
    tr = Trace.empty(n)
    tr.n = n
    tr.time[:] = np.arange(n) * DT
    norm = normative_mean()
    grid = np.linspace(0.0, 1.0, norm.shape[0])
    for leg, shift in ((0, 0.0), (1, 0.5)):
        phi = (tr.time / STRIDE + shift) % 1.0
        for j in (0, 1):
            tr.q[:, 2 * leg + j] = np.interp(phi, grid, norm[:, 2 * leg + j])
        stance = STANCE if leg == 0 or right_swing is None else 1.0 - right_swing / STRIDE
        tr.contact[:, leg] = (phi < stance) & (tr.time >= shift * STRIDE)
    tr.q[:, 1] += math.radians(knee_offset_deg)
    # ankle x relative to the hip: at a leg's heel strike its foot is ahead by its step length
    phi_l = (tr.time / STRIDE) % 1.0
    tr.foot_x[:, 0] = np.where(phi_l < 0.5, 0.5 * left_step, -0.5 * right_step)
    tr.foot_x[:, 1] = np.where(phi_l < 0.5, -0.5 * left_step, 0.5 * right_step)
    for t in scuffs:  # the left foot touches the belt for 10 ms in swing
        i = int(round(t / DT))
        tr.contact[i : i + 10, 0] = True
    for t in bounces:  # the left foot lifts off the belt for 18 ms in early stance
        i = int(round(t / DT))
        tr.contact[i : i + 18, 0] = False
    return tr


def test_gps_own_is_the_offset_a_walk_has_against_its_own_healthy_curves():
    healthy = mean_curves(synthetic_walk(), settle=3.0)
    assert np.allclose(healthy, normative_mean(), atol=2e-3)  # sampling only
    out = gait_outcomes(synthetic_walk(knee_offset_deg=4.0), settle=3.0, own=healthy)
    # one variable of four off by 4 deg everywhere: GVS 4 deg, GPS sqrt(16 / 4) = 2 deg
    assert out["gvs_own"]["knee_l"] == pytest.approx(4.0, abs=0.05)
    assert max(out["gvs_own"][j] for j in ("hip_l", "hip_r", "knee_r")) < 0.1
    assert out["gps_own"] == pytest.approx(2.0, abs=0.05)
    assert out["gps_normative"] == pytest.approx(2.0, abs=0.05)
    assert gait_outcomes(synthetic_walk(), settle=3.0)["gps_own"] is None  # no own reference, no score


def test_touchdowns_step_length_and_swing_time_symmetry():
    # scuffs 0.1 s after toe-off (0.744 s into the 1.2 s stride): 3 after the settling time, 1 before the
    # first heel strike (outside any cycle: not counted)
    # and heel strikes that bounce (18 ms off the belt at 10 % of the stride): not touch-downs
    tr = synthetic_walk(
        left_step=0.66, right_step=0.54, scuffs=[0.85, 3.25, 4.45, 8.05], right_swing=0.50, bounces=[1.32, 3.72, 6.12]
    )
    out = gait_outcomes(tr, settle=3.0)
    assert out["swing_touchdowns"] == 3
    ev = foot_events(tr, 0)
    assert tr.time[ev["touchdowns"]].tolist() == pytest.approx([3.25, 4.45, 8.05])
    assert np.allclose(tr.time[ev["toe_offs"][1:]] % STRIDE, STANCE * STRIDE, atol=2e-3)  # the stance's end
    assert out["step_length_left"] == pytest.approx(0.66) and out["step_length_right"] == pytest.approx(0.54)
    assert out["step_length_symmetry"] == pytest.approx(100 * 0.12 / 0.6)
    assert out["swing_time_left"] == pytest.approx(STRIDE * (1 - STANCE), abs=2e-3)  # scuffs do not split swing
    clean = synthetic_walk(left_step=0.66, right_step=0.54, right_swing=0.50)
    out = gait_outcomes(clean, settle=3.0)
    assert out["swing_touchdowns"] == 0
    assert out["swing_time_left"] == pytest.approx(STRIDE * (1 - STANCE), abs=2e-3)
    assert out["swing_time_right"] == pytest.approx(0.50, abs=2e-3)
    assert out["swing_time_symmetry"] == pytest.approx(100 * (0.456 - 0.5) / 0.478, abs=0.5)


def test_limit_hits_count_what_was_asked_for_before_any_clamp():
    tr = synthetic_walk(duration=1.0)
    tmax = limit_arrays()["torque_max"]
    tr.torque_demand[100:110, 1] = tmax[1] + 5.0  # the drive's law asked for more: 10 ticks
    tr.torque[100:110, 1] = tmax[1]  # what it applied, clamped
    tr.delta_u[200:203, 2] = (tmax[2] + 1.0) / 10.0  # the correction itself beyond the limit at D = 10: 3 ticks
    tr.faults[300:304] = FAULT_LIMIT_GUARD  # the guard clipped the set-point: 4 ticks
    hits = limit_hits(tr, damping=10.0)
    assert hits == {"velocity": 4, "torque": 13, "range": 0}
    assert limit_hits(tr, damping=1.0)["torque"] == 10  # at D = 1 the correction's torque is within the limit


def test_torque_by_joint_saturation_and_changes():
    from exoctrl.sim.outcomes import _saturation, _torque_by_joint

    tr = synthetic_walk(duration=3.6)  # three whole strides
    tmax = limit_arrays()["torque_max"]
    tr.torque[:, 1] = 6.0 * np.sin(2 * np.pi * tr.time / STRIDE)  # RMS 6 / sqrt 2
    tr.torque[:360, 3] = tmax[3]  # saturated 10 % of the ticks
    rms = _torque_by_joint(tr.torque)
    assert rms["knee_l"] == pytest.approx(6.0 / math.sqrt(2), rel=1e-3) and rms["hip_l"] == 0.0
    assert _saturation(tr.torque) == pytest.approx(0.1)
    ch = changes(
        {"gps_own": 2.0, "swing_touchdowns": 5, "apd": 1.0}, {"gps_own": 4.0, "swing_touchdowns": 3, "apd": 2.0}
    )
    assert ch["gps_own"] == pytest.approx(-50.0) and ch["swing_touchdowns"] == 2 and ch["apd"] == -50.0
