"""The walking patient: Eq. 2 intention, contact with the moving belt, faults, bad input, reproducibility."""

from __future__ import annotations

import numpy as np
import pytest
from exoctrl.sim.metrics import cadence_from_strikes, heel_strikes, normalise_cycles, rom_check
from exoctrl.sim.patient import MID_STANCE, PHASE_BOUNDARIES, PatientSim
from exoctrl.sim.reference import normative_curves
from exoctrl.sim.world import FOOT_RADIUS

from exoctrl.control.phase import phase_index
from exoctrl.errors import FaultError, InputError
from exoctrl.joints import JOINTS, limit_arrays


def _walk(sim: PatientSim, seconds: float, exo=None):
    n = int(round(seconds / sim.dt))
    rec = {
        k: []
        for k in (
            "time",
            "q",
            "contact",
            "phase",
            "penetration",
            "support_saturated",
            "A",
            "b",
            "u_intended",
            "phase_k",
            "foot_pos",
            "belt_speed",
        )
    }
    for _ in range(n):
        s = sim.step(exo)
        for k in rec:
            rec[k].append(getattr(s, k))
    return {k: np.asarray(v) for k, v in rec.items()}


@pytest.fixture(scope="module")
def healthy_walk():
    sim = PatientSim("S4", cadence=106, seed=3)
    return sim, _walk(sim, 14.0)


def test_state_layout(healthy_walk):
    sim, w = healthy_walk
    assert w["q"].shape[1] == len(JOINTS)
    assert w["A"].shape[1:] == (2, 2) and w["b"].shape[1:] == (2,)
    assert set(np.unique(w["phase_k"])) == {0, 1, 2}


def test_intention_satisfies_task_constraint(healthy_walk):
    """Eq. 1: A_k u = b_k for each leg at every sample (u is built as A^+ b + N pi)."""
    _, w = healthy_walk
    for leg in (0, 1):
        lhs = np.einsum("ni,ni->n", w["A"][:, leg], w["u_intended"][:, 2 * leg : 2 * leg + 2])
        np.testing.assert_allclose(lhs, w["b"][:, leg], atol=1e-9)


def test_stance_task_is_belt_speed(healthy_walk):
    _, w = healthy_walk
    stance = w["phase_k"][:, 0] == 0
    np.testing.assert_allclose(w["b"][stance, 0], -w["belt_speed"][stance])


def test_walks_at_metronome_cadence_without_penetration(healthy_walk):
    _, w = healthy_walk
    t = w["time"]
    hs = heel_strikes(t, w["contact"][:, 0])
    hs = hs[t[hs] > 2.0]
    assert hs.size >= 9
    assert cadence_from_strikes(t, hs) == pytest.approx(106.0, rel=0.03)
    assert w["penetration"][t > 2.0].max() < 5e-3
    assert not w["support_saturated"][t > 2.0].any()
    # the foot on the belt really moves backwards with it during stance
    k0 = (w["phase_k"][:, 0] == 0) & w["contact"][:, 0] & (t > 2.0)
    vx = np.gradient(w["foot_pos"][:, 0, 0], t)
    assert np.median(vx[k0]) == pytest.approx(-w["belt_speed"][0], rel=0.15)


def test_hip_knee_rom_in_normative_band(healthy_walk, shared_data):
    """Healthy subject at a comfortable cadence (106 steps/min): ROM inside the +-2 SD band."""
    _, w = healthy_walk
    norm = normative_curves(shared_data / "normative" / "gaitutils_normal.gcd")
    t = w["time"]
    hs = heel_strikes(t, w["contact"][:, 0])
    hs = hs[t[hs] > 2.0]
    for col, name in ((0, "hip"), (1, "knee")):
        mean_cycle = np.rad2deg(normalise_cycles(t, w["q"][:, col], hs)).mean(axis=0)
        check = rom_check(mean_cycle, *norm[name])
        assert check.inside, check


def test_phase_boundaries():
    assert [phase_index(p, PHASE_BOUNDARIES) for p in (0.0, 0.49, 0.5, 0.72, 0.73, 0.99)] == [0, 0, 1, 1, 2, 2]


def test_same_seed_same_walk_other_seed_differs():
    a = _walk(PatientSim("S2", seed=5), 1.5)["q"]
    b = _walk(PatientSim("S2", seed=5), 1.5)["q"]
    c = _walk(PatientSim("S2", seed=6), 1.5)["q"]
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 1e-4


def test_reset_replays():
    sim = PatientSim("S1", seed=2)
    first = _walk(sim, 0.5)["q"]
    sim.reset()
    np.testing.assert_array_equal(_walk(sim, 0.5)["q"], first)


def test_exo_torque_changes_motion_and_is_clipped():
    free = PatientSim("S3", seed=1, noise=0.0)
    pushed = PatientSim("S3", seed=1, noise=0.0)
    huge = np.array([500.0, 0.0, 0.0, 0.0])
    for _ in range(300):
        a, b = free.step(), pushed.step(huge)
    assert b.q[0] - a.q[0] > np.deg2rad(0.5)  # hip pushed into flexion against the patient's muscles
    applied = pushed.data.actuator_force[pushed._exo_act] * pushed.model.actuator_gear[pushed._exo_act, 0]
    np.testing.assert_allclose(applied, [limit_arrays()["torque_max"][0], 0, 0, 0])


def test_set_cadence_mid_run():
    sim = PatientSim("S5", cadence=93, seed=0)
    w1 = _walk(sim, 8.0)
    sim.set_cadence(129)
    w2 = _walk(sim, 9.0)
    t = np.concatenate([w1["time"], w2["time"]])
    c = np.concatenate([w1["contact"][:, 0], w2["contact"][:, 0]])
    hs = heel_strikes(t, c)
    before = hs[(t[hs] > 2.0) & (t[hs] < 8.0)]
    after = hs[t[hs] > 11.0]
    assert cadence_from_strikes(t, before) == pytest.approx(93, rel=0.03)
    assert cadence_from_strikes(t, after) == pytest.approx(129, rel=0.03)
    assert w2["belt_speed"][-1] > w1["belt_speed"][-1]


@pytest.mark.parametrize("bad", [np.nan, 1e12])
def test_unstable_simulation_raises_fault_naming_time(bad):
    """NaN, or a huge velocity that MuJoCo flags (warning + reset): FaultError with the time, no hang."""
    sim = PatientSim("S1")
    sim.run(0.1)
    sim.data.qvel[sim._vadr[1]] = bad
    with pytest.raises(FaultError, match=r"t=0\.10"):
        sim.run(0.05)


@pytest.mark.parametrize(
    "kwargs, word",
    [
        (dict(cadence=39.0), "cadence"),
        (dict(cadence=201.0), "cadence"),
        (dict(cadence=float("nan")), "cadence"),
        (dict(pathology="limp"), "limp"),
        (dict(pathology="ankle-mass:2"), "severity"),
        (dict(subject="S0"), "S0"),
        (dict(physics_dt=0.5), "physics_dt"),
    ],
)
def test_bad_input_before_simulation(kwargs, word):
    with pytest.raises(InputError, match=word):
        PatientSim(**kwargs)
    sim = PatientSim("S1")
    with pytest.raises(InputError, match="cadence"):
        sim.set_cadence(250)
    with pytest.raises(InputError, match="4 values"):
        sim.step(np.zeros(3))


def _intention_with_clock(sim: PatientSim, shift: float) -> np.ndarray:
    """The intention u at the current planned state with the metronome moved by ``shift`` of a cycle
    (the patient's other internal states restored first)."""
    saved = (list(sim._orb), list(sim._kev), list(sim._off_since), list(sim._leg_freq), list(sim._task_start), sim._phi)
    sim._phi = (sim._phi + shift) % 1.0
    sim._update_intention()
    u = sim._u.copy()
    sim._orb, sim._kev, sim._off_since, sim._leg_freq, sim._task_start, sim._phi = saved
    sim._update_intention()
    return u


def test_limit_cycle_policy_has_no_clock_and_walks_at_the_cue():
    sim = PatientSim("S6", cadence=106, seed=2, policy="limit-cycle")
    w = _walk(sim, 12.0)
    # pi(x) and the tasks do not read the metronome: moving it leaves the intention unchanged ...
    assert np.allclose(_intention_with_clock(sim, 0.0), _intention_with_clock(sim, 0.3), atol=1e-12)
    # ... while the template follower's intention is indexed by it
    template = PatientSim("S6", cadence=106, seed=2)
    _walk(template, 2.0)
    assert not np.allclose(_intention_with_clock(template, 0.0), _intention_with_clock(template, 0.3))
    t = w["time"]
    hs_l = heel_strikes(t, w["contact"][:, 0])
    hs_r = heel_strikes(t, w["contact"][:, 1])
    hs_l, hs_r = hs_l[t[hs_l] > 3.0], hs_r[t[hs_r] > 3.0]
    assert cadence_from_strikes(t, hs_l) == pytest.approx(106.0, rel=0.02)
    # the legs alternate: each right heel strike falls in the middle half of a left stride
    for a, b in zip(hs_l[:-1], hs_l[1:]):
        r = hs_r[(hs_r > a) & (hs_r < b)]
        assert r.size == 1 and 0.35 < (t[r[0]] - t[a]) / (t[b] - t[a]) < 0.65
    # the phase k comes from the leg's own heel strikes: stance starts at the contact
    k = w["phase_k"][:, 0]
    for i in hs_l:
        assert k[i + 10] == 0 and k[i - 10] == 2


def _beat_locked_walk(sim: PatientSim, seconds: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Walk ``seconds``; return the time, the left foot's contact and the metronome phase of every step."""
    n = int(round(seconds / sim.dt))
    t, contact, beat = np.empty(n), np.empty(n, bool), np.empty(n)
    for i in range(n):
        s = sim.step()
        t[i], contact[i], beat[i] = s.time, s.contact[0], sim.metronome_phase
    return t, contact, beat


@pytest.mark.parametrize("cadence", [93.0, 140.0])
def test_limit_cycle_locks_to_a_cue_away_from_its_own_rhythm(cadence):
    # The orbit's own rhythm is near 106 steps/min; at 93 the stance (paced by the belt) is long, so the swing
    # must speed up: only the period correction gets there (before it, S6 walked 88.6 steps/min at a 93 cue).
    sim = PatientSim("S6", cadence=cadence, seed=1, policy="limit-cycle")
    sim.run(8.0)
    t, contact, beat = _beat_locked_walk(sim, 12.0)
    hs = heel_strikes(t, contact)
    assert cadence_from_strikes(t, hs) == pytest.approx(cadence, rel=0.01)
    # locked to the beat, not only at its rate: the left heel strikes land at one metronome phase, near 0
    unit = np.exp(2j * np.pi * beat[hs])
    assert abs(unit.mean()) > 0.95
    assert abs(np.angle(unit.mean()) / (2 * np.pi)) < 0.03


def test_limit_cycle_keeps_its_metronome_correction_over_a_new_stride():
    # A new metronome stride draws a new step length (jitter) and rebuilds the behaviour; it used to reset every
    # leg's stride frequency to the cue's, so the correction of the last heel strike lasted less than a stride.
    sim = PatientSim("S6", cadence=93.0, seed=1, policy="limit-cycle")
    sim.run(6.0)
    corrected = list(sim._leg_freq)
    assert corrected != [sim._freq, sim._freq]  # at a slow cue the legs run faster than the cue
    sim._update_behaviour()
    assert sim._leg_freq == pytest.approx(corrected, rel=1e-12)


@pytest.mark.parametrize(
    "orbit, k_after, orbit_after",
    [
        (0.80, 2, 0.80),  # mid swing: a toe catching the belt (a scuff); the swing goes on
        (0.95, 0, 0.0),  # terminal swing: an early heel strike; the orbit restarts at stance
        (0.05, 0, 0.05),  # the orbit already past its start: a late heel strike; stance from where it is
    ],
)
def test_limit_cycle_contact_after_a_swing_is_a_heel_strike_or_a_scuff(orbit, k_after, orbit_after):
    # An ankle mass made S1's toe catch the belt in swing; counted as heel strikes, such contacts stalled the
    # leg in stance (and an early touch-down left the orbit phase in terminal swing while the belt drove the
    # hip back), and the walk broke down.
    sim = PatientSim("S6", cadence=106.0, seed=1, policy="limit-cycle")
    sim.run(1.0)
    sim._kev[0], sim._orb[0] = 2, orbit
    sim._off_since[0] = sim.time - 0.4  # the left foot left the belt 0.4 s ago ...
    feet = sim._geom_xpos[sim._foot_geoms]
    feet[:2, 2] = FOOT_RADIUS  # ... and its heel and toe touch it now
    sim._geom_xpos[sim._foot_geoms] = feet
    sim._events()
    assert sim._kev[0] == k_after
    assert sim._orb[0] == pytest.approx(orbit_after)


@pytest.mark.parametrize("off_for", [None, 0.05])  # on the belt since a scuff; lifted for 50 ms after one
@pytest.mark.parametrize("orbit, k_after", [(0.80, 2), (0.95, 2), (0.02, 0)])
def test_limit_cycle_contact_after_a_scuff_past_the_swing_is_a_landing(off_for, orbit, k_after):
    # A toe that caught the belt in mid swing (a scuff) and stayed on it, or lifted only briefly, never gave a heel
    # strike: the leg stayed in terminal swing on the belt, its orbit phase stuck at 0.01 while the belt drove the
    # hip back (S1 at 93 and S6 at 140 steps/min with an ankle mass, style 0.8: no heel strike for seconds). Before
    # the orbit's end such a contact is a toe still dragging (a stiff knee): the swing goes on.
    sim = PatientSim("S6", cadence=106.0, seed=1, policy="limit-cycle")
    sim.run(1.0)
    sim._kev[0], sim._orb[0] = 2, orbit
    sim._off_since[0] = None if off_for is None else sim.time - off_for
    feet = sim._geom_xpos[sim._foot_geoms]
    feet[:2, 2] = FOOT_RADIUS
    sim._geom_xpos[sim._foot_geoms] = feet
    sim._events()
    assert sim._kev[0] == k_after


@pytest.mark.parametrize("orbit, k_after", [(0.2, 2), (MID_STANCE, 0)])
def test_limit_cycle_late_foot_lands_with_its_own_contact(orbit, k_after):
    # A late leg (its orbit already past the start, the foot still off the belt) was taken into stance at orbit
    # phase 0.15 without a heel strike: no metronome correction, and the loaded leg's walk drifted off the cue.
    # Until mid stance it waits for its contact, which is then a heel strike and corrects the stride frequency.
    sim = PatientSim("S6", cadence=106.0, seed=1, policy="limit-cycle")
    sim.run(1.0)
    sim._kev[0], sim._orb[0] = 2, orbit
    sim._off_since[0] = sim.time - 0.4
    feet = sim._geom_xpos[sim._foot_geoms]
    feet[:2, 2] = FOOT_RADIUS + 0.05  # the left foot 5 cm above the belt
    sim._geom_xpos[sim._foot_geoms] = feet
    sim._events()
    assert sim._kev[0] == k_after
    if k_after == 2:
        before = sim._freq_correction[0]
        feet[:2, 2] = FOOT_RADIUS  # it lands
        sim._geom_xpos[sim._foot_geoms] = feet
        sim._events()
        assert sim._kev[0] == 0 and sim._orb[0] == pytest.approx(orbit)
        assert sim._freq_correction[0] != before  # a heel strike: the metronome corrects the leg


def test_limit_cycle_walks_with_a_stiff_knee():
    # The stiff knee's toe drags on the belt in swing. With the swing tasks timed by the orbit phase alone, the
    # lagging leg held its own clearance and placement targets back and S6 made no heel strike in 15 s.
    sim = PatientSim("S6", "stiff-knee", cadence=106.0, seed=9, policy="limit-cycle")
    sim.run(3.0)
    w = _walk(sim, 15.0)
    t = w["time"]
    hs_l, hs_r = heel_strikes(t, w["contact"][:, 0]), heel_strikes(t, w["contact"][:, 1])
    assert cadence_from_strikes(t, hs_l) == pytest.approx(106.0, rel=0.02)
    for a, b in zip(hs_l[:-1], hs_l[1:]):  # one right heel strike in every left stride
        assert ((hs_r > a) & (hs_r < b)).sum() == 1


def test_the_cli_offers_the_patient_policies_the_simulator_has():
    import inspect

    from exoctrl.sim.patient import POLICIES

    from exoctrl.commands import PATIENT_POLICIES

    assert set(PATIENT_POLICIES) == set(POLICIES)
    assert PATIENT_POLICIES[0] == inspect.signature(PatientSim).parameters["policy"].default


def test_limit_cycle_policy_bad_name():
    with pytest.raises(InputError, match="policy"):
        PatientSim("S6", policy="metronome")


def test_heel_strike_gap_explains_the_late_touchdown(healthy_walk):
    """The healthy plan's posture at 0 % holds the leading heel above the belt (kinematics, a hand check of the
    geometry below); the walk's heel strikes come in the phase window where that gap closes, not at 0 %."""
    sim, w = healthy_walk
    before = sim.data.qpos.copy()
    gap0 = sim.heel_strike_gap(0.0)
    assert np.array_equal(sim.data.qpos, before)  # kinematics on its own MjData: the walk is untouched
    # the same posture by hand: both feet's geoms at the plan, heel vs the trailing foot's lowest sphere
    import mujoco

    d = mujoco.MjData(sim.model)
    left, right = sim._row(0.0, 0), sim._row(0.5, 1)
    d.qpos[sim._qadr] = (left[0], left[1], right[0], right[1])
    d.qpos[sim._ankle_q] = (left[4], right[4])
    mujoco.mj_kinematics(sim.model, d)
    z = {n: d.geom(n).xpos[2] for n in ("heel_l", "heel_r", "toe_r")}
    assert gap0 == pytest.approx(z["heel_l"] - min(z["heel_r"], z["toe_r"]), abs=1e-12)
    assert 0.005 < gap0 < 0.03  # 5-30 mm: the sagittal body with the normative angles cannot touch at 0 %
    closes = next(p / 1000 for p in range(300) if sim.heel_strike_gap(p / 1000) <= 0.0)
    t = w["time"]
    hs = heel_strikes(t, w["contact"][:, 0])
    hs = hs[t[hs] > 2.0]
    offsets = w["phase"][hs]
    # the dynamic touchdown is late by about as much (the pelvis also drops under gravity: a bit earlier)
    assert np.all(offsets > 0.02) and np.all(offsets <= closes + 0.01)


def test_record_walk_keeps_the_metronome_phase_of_a_limit_cycle_walker():
    # the heel strikes' phase offset (bench sim's hs_phase_offset) is against the beat: the recorded phase is the
    # metronome's, which advances by cadence / 120 per second, not the limit cycle's own orbit phase
    from exoctrl.sim.evaluate import record_walk

    walk = record_walk("S6", None, 106.0, 1.0, policy="limit-cycle")
    step = np.diff(walk.phase) % 1.0
    assert step == pytest.approx(np.full(step.size, 106.0 / 120.0 * 0.001), abs=1e-9)
