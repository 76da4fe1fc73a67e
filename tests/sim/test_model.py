"""The MJCF world and its Pinocchio twin: same kinematics and dynamics, anthropometry, bad input."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import pytest
from exoctrl.sim.anthropometry import SUBJECTS, WINTER, get_subject, make_subject
from exoctrl.sim.world import (
    EXAMPLE_DIR,
    EXO_GEAR,
    EXO_SHANK_MASS,
    EXO_THIGH_MASS,
    FOOT_RADIUS,
    PELVIC_TILT,
    PELVIS_RANGE,
    ROBOT_FILE,
    build_model,
    build_xml,
    home_qpos,
    load_scene,
    robot_xml,
    scene_xml,
)

from exoctrl.dynamics import Dynamics
from exoctrl.errors import InputError
from exoctrl.joints import DEFAULT_LIMITS, JOINTS


@pytest.fixture(scope="module", params=[("S1", None), ("S7", "ankle-mass")])
def twin(request):
    xml = build_xml(*request.param)
    return mujoco.MjModel.from_xml_string(xml), Dynamics(xml)


def test_pinocchio_matches_mujoco_at_random_states(twin):
    m, dyn = twin
    d = mujoco.MjData(m)
    nq = dyn.model.nq
    assert dyn.joint_names == tuple(m.joint(i).name for i in range(nq))  # same order, belt excluded
    rng = np.random.default_rng(1)
    full = np.zeros((m.nv, m.nv))
    for _ in range(20):
        d.qpos[:] = rng.uniform(-0.8, 0.8, m.nq)
        d.qvel[:] = rng.normal(0.0, 2.0, m.nv)
        mujoco.mj_forward(m, d)
        q, v = d.qpos[:nq].copy(), d.qvel[:nq].copy()
        mujoco.mj_fullM(m, d, full)
        np.testing.assert_allclose(dyn.mass_matrix(q), full[:nq, :nq], atol=1e-8)
        assert np.all(full[nq:, :nq] == 0)  # the belt is its own tree
        np.testing.assert_allclose(dyn.inverse_dynamics(q, v, np.zeros(nq)), d.qfrc_bias[:nq], atol=1e-8)
        pos, jac = dyn.feet(q)
        for i, side in enumerate("lr"):
            expected = d.body(f"foot_{side}").xpos - d.body(f"thigh_{side}").xpos
            np.testing.assert_allclose(pos[i], expected[[0, 2]], atol=1e-8)
            jp = np.zeros((3, m.nv))
            mujoco.mj_jac(m, d, jp, None, d.body(f"foot_{side}").xpos, m.body(f"foot_{side}").id)
            cols = [m.joint(f"hip_{side}").dofadr[0], m.joint(f"knee_{side}").dofadr[0]]
            np.testing.assert_allclose(jac[i], jp[np.ix_([0, 2], cols)], atol=1e-8)


def test_exo_model_gravity_matches_hand_computation():
    s = get_subject("S3")
    dyn = Dynamics(build_xml(s, part="exo"))
    assert dyn.joint_names == JOINTS
    q = np.array([0.4, 0.9, -0.2, 0.1])
    g = 9.81
    expected = []
    for hip, knee in (q[:2], q[2:]):
        thigh = hip - PELVIC_TILT
        shank = thigh - knee
        shank_x = 0.35 * s.shank_length * math.sin(shank)  # exo shank COM ahead of the knee
        expected += [
            EXO_THIGH_MASS * g * 0.6 * s.thigh_length * math.sin(thigh)
            + EXO_SHANK_MASS * g * (s.thigh_length * math.sin(thigh) + shank_x),
            -EXO_SHANK_MASS * g * shank_x,
        ]
    np.testing.assert_allclose(dyn.gravity(q), expected, atol=1e-10)
    # inertia includes the drives' reflected rotor inertia on the diagonal
    m_q = dyn.mass_matrix(q)
    np.testing.assert_allclose(m_q, m_q.T)
    assert m_q[1, 1] == pytest.approx(
        EXO_SHANK_MASS * (s.shank_length**2 / 12 + (0.35 * s.shank_length) ** 2) + 1e-4 * EXO_GEAR**2, rel=1e-9
    )


def test_actuators_follow_joint_order_and_limits():
    m = build_model("S2")
    names = [m.actuator(i).name for i in range(m.nu)]
    assert names[:4] == [f"exo_{j}" for j in JOINTS]
    for i, j in enumerate(JOINTS):
        assert m.actuator_gear[i, 0] == EXO_GEAR
        assert m.actuator_ctrlrange[i, 1] * EXO_GEAR == pytest.approx(DEFAULT_LIMITS[j].torque_max)
        assert m.dof_armature[m.joint(j).dofadr[0]] > 0


def test_winter_table_masses_and_subjects():
    s = make_subject("x", 0.42, 0.43, height=1.75, mass=70.0)
    assert s.segment("thigh").mass == pytest.approx(7.0)
    assert s.segment("shank").com == pytest.approx(0.433 * 0.43)
    total = s.trunk_mass + 2 * sum(s.segment(n).mass for n in WINTER)
    assert total == pytest.approx(70.0)
    m = build_model(s)
    # model mass = body + exo links + belt
    assert float(m.body_mass.sum()) == pytest.approx(70.0 + 2 * (EXO_THIGH_MASS + EXO_SHANK_MASS) + 500.0)
    assert SUBJECTS["S1"].thigh_length == pytest.approx(0.377) and SUBJECTS["S7"].shank_length == pytest.approx(0.448)


def test_ankle_mass_adds_3_5_kg_on_left_shank():
    base = build_model("S4")
    heavy = build_model("S4", "ankle-mass")
    assert heavy.body_mass.sum() - base.body_mass.sum() == pytest.approx(3.5)
    assert heavy.body("load_ankle_l").parentid == heavy.body("shank_l").id


@pytest.mark.parametrize(
    "kwargs, word",
    [
        (dict(thigh_length=0.0, shank_length=0.4), "thigh_length"),
        (dict(thigh_length=0.45, shank_length=-0.4), "shank_length"),
        (dict(thigh_length=0.8, shank_length=0.4), "thigh_length"),
        (dict(thigh_length=0.4, shank_length=0.15), "shank_length"),
    ],
)
def test_impossible_anthropometry(kwargs, word):
    with pytest.raises(InputError, match=word):
        make_subject("bad", **kwargs)


def test_unknown_names():
    with pytest.raises(InputError, match="S9"):
        build_xml("S9")
    with pytest.raises(InputError, match="limp"):
        build_xml("S1", "limp")
    with pytest.raises(InputError, match="severity"):
        build_xml("S1", "weakness:3")


def test_static_example_is_current():
    """robots/hipknee_exo/*.xml are what the builder makes (regenerate: python -m exoctrl.sim.world)."""
    for name, text in (
        (ROBOT_FILE, robot_xml("S1")),
        ("hipknee_exo_only.xml", robot_xml("S1", part="exo")),
        ("scene.xml", scene_xml("S1")),
    ):
        assert (EXAMPLE_DIR / name).read_text() == text, name


def _arrays(m: mujoco.MjModel) -> dict[str, np.ndarray]:
    arrays = {k: getattr(m, k) for k in dir(m) if not k.startswith(("_", "name"))}
    return {k: v for k, v in arrays.items() if isinstance(v, np.ndarray)}


def test_scene_file_is_the_simulation_world():
    """MuJoCo's include of the static files compiles to the model the simulator builds from one text."""
    files, world = _arrays(load_scene(EXAMPLE_DIR / "scene.xml")), _arrays(build_model("S1"))
    assert files.keys() == world.keys()
    assert [k for k in files if not np.array_equal(files[k], world[k])] == []
    assert Dynamics(EXAMPLE_DIR / ROBOT_FILE).joint_names == Dynamics(build_xml("S1")).joint_names


def test_model_files_in_menagerie_form():
    scene_only = {"option", "visual", "asset", "light", "camera"}
    for name in (ROBOT_FILE, "hipknee_exo_only.xml"):
        text = (EXAMPLE_DIR / name).read_text()
        assert scene_only.isdisjoint(el.tag for el in ET.fromstring(text).iter()), name
        assert "limited=" not in text  # autolimits: a range implies the limit
    scene = ET.fromstring(scene_xml("S1"))
    assert [el.get("file") for el in scene.iter("include")] == [ROBOT_FILE]
    for text in (robot_xml("S1"), robot_xml("S1", part="exo"), scene_xml("S1"), build_xml("S7", "ankle-mass")):
        lines = text.splitlines()
        assert all(line == line.rstrip() and (len(line) - len(line.lstrip())) % 2 == 0 for line in lines)


@pytest.mark.parametrize("subject", ["S1", "S7"])
def test_home_keyframe_stands_on_the_belt(subject):
    m = build_model(subject)
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
    mujoco.mj_forward(m, d)
    assert PELVIS_RANGE[0] < d.qpos[0] < PELVIS_RANGE[1]
    feet = [d.geom(f"{end}_{side}").xpos[2] for end in ("heel", "toe") for side in "lr"]
    np.testing.assert_allclose(feet, FOOT_RADIUS, atol=1e-8)  # sphere bottoms on the belt top (z = 0)
    exo = mujoco.MjModel.from_xml_string(robot_xml(subject, part="exo"))
    assert [exo.joint(i).name for i in range(exo.njnt)] == list(JOINTS)
    np.testing.assert_allclose(exo.key("home").qpos, home_qpos(subject)[[1, 2, 4, 5]], rtol=1e-8)


def test_scene_without_the_robot(tmp_path):
    empty = tmp_path / "empty.xml"
    empty.write_text('<mujoco><worldbody><geom type="plane" size="1 1 0.1"/></worldbody></mujoco>')
    with pytest.raises(InputError, match=r"empty\.xml has no hipknee_exo robot .*hip_l.*include hipknee_exo\.xml"):
        load_scene(empty)
    lost = tmp_path / "lost.xml"
    lost.write_text(scene_xml("S1"))  # its include is not beside it
    with pytest.raises(InputError, match=r"lost\.xml: .*hipknee_exo\.xml") as err:
        load_scene(lost)
    assert "\n" not in str(err.value)
