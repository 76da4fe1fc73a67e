"""MJCF builder: a subject's lower body in the hip-knee exoskeleton on a moving treadmill belt.

One function makes the XML (``build_xml``), one compiles it (``build_model``). The same XML loads in
Pinocchio (``pin.buildModelFromMJCF``), which is how ``exoctrl.dynamics`` gets its twin; every body has an
explicit ``<inertial>`` so both engines read identical inertias.

Layout (x forward, z up, left leg at +y):

* ``pelvis`` is the first tree of ``worldbody`` and ``belt`` the second: Pinocchio's MJCF parser reads
  only the first tree, so its model is exactly the patient + exo (MuJoCo ``qpos[:7]``), without the belt.
* ``belt``: a long box on a slide joint along x, driven by a stiff velocity servo at ``-belt_speed``;
  the feet touch only the belt (heel and toe spheres, friction 1).
* ``pelvis``: horizontal position and pitch fixed, like a Lokomat / LOPES pelvis frame; a vertical slide
  ``pelvis_z`` carries the body-weight support (BWS): a spring with a preload, force limited to
  ``[0, bws_max]`` (the ``bws`` actuator) and a joint range so the patient can never fall.
  The thighs hang from a pelvis tilted forward by ``PELVIC_TILT`` (the normative mean, ~10 deg), so that
  hip angles relative to the pelvis match the normative curves.
* per side: ``hip_*`` / ``knee_*`` / ``ankle_*`` hinges (flexion / dorsiflexion positive); the exoskeleton's
  thigh and shank links are joint-less child bodies of the thigh and shank.
* actuators, in this order: exo motors ``exo_<joint>`` in ``exoctrl.joints.JOINTS`` order (gear
  ``EXO_GEAR``, control = motor torque, limits from ``DEFAULT_LIMITS``), the patient's muscles
  ``mus_<joint>`` for the four JOINTS then ``ankle_l``, ``ankle_r`` (PD servos with torque limits),
  ``belt``, ``bws``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from exoctrl.errors import InputError
from exoctrl.joints import DEFAULT_LIMITS, JOINTS
from sim.anthropometry import G, Subject, get_subject
from sim.reference import healthy_curves
from sim.pathology import (ANKLE_MASS, SHANK_MASS, SPASTIC_DAMPING, WEAKNESS_DROP, Pathology,
                           parse_pathology, severity_of)

PELVIC_TILT = math.radians(10.0)
EXO_GEAR = 9.0  # AK80-9 class drive
EXO_ROTOR_INERTIA = 1.0e-4  # kg m^2 at the motor; armature = rotor inertia * gear^2
EXO_THIGH_MASS = 2.0  # kg, thigh frame + knee drive
EXO_SHANK_MASS = 0.8  # kg, shank frame + cuff
BELT_HALF_LENGTH = 25.0  # m; the belt position wraps (sim.patient) so it never runs out
BELT_MASS = 500.0
BELT_SERVO = 2.0e5  # N s/m: belt speed is held whatever the feet do
PELVIS_RANGE = (-0.25, 0.12)  # m about the nominal height: the patient can never fall
BWS_FRACTION = 0.3  # of body weight at the nominal pelvis height
BWS_STIFFNESS = 3000.0  # N/m
BWS_DAMPING = 50.0  # N s/m
BWS_MAX_FRACTION = 0.9
FOOT_RADIUS = 0.02  # contact spheres
SIDES = {"l": 1.0, "r": -1.0}
HUMAN_JOINTS = ("hip", "knee", "ankle")
HUMAN_RANGE_DEG = {"hip": (-30.0, 120.0), "knee": (-5.0, 120.0), "ankle": (-40.0, 30.0)}
# Patient muscle servo per joint for the reference person (70 kg, leg 0.86 m = 0.491 x 1.75 m): stiffness
# N m/rad, damping N m s/rad, torque limit N m.
REFERENCE_MASS = 70.0
REFERENCE_LEG = 0.86
MUSCLE = {"hip": (900.0, 30.0, 160.0), "knee": (700.0, 18.0, 140.0), "ankle": (400.0, 8.0, 140.0)}
SOLREF = "0.005 1"
EXAMPLE_DIR = Path(__file__).resolve().parents[1] / "robots" / "hipknee_exo"


@dataclass(frozen=True)
class MuscleGains:
    kp: float
    kv: float
    torque_max: float


def muscle_gains(subject: Subject, pathology: Pathology | None, side: str, joint: str) -> MuscleGains:
    """Muscle servo of one joint. Scaled from the 70 kg / 0.86 m-leg reference by dynamic similarity
    (Hof 1996, "Scaling gait data to body size"): torques and stiffness with m g l, damping with
    m l sqrt(g l). ``weakness`` weakens the left leg."""
    kp, kv, tmax = MUSCLE[joint]
    length = subject.leg_length / REFERENCE_LEG
    torque = subject.mass / REFERENCE_MASS * length
    damping = torque * math.sqrt(length)
    if side == "l":
        weak = 1.0 - WEAKNESS_DROP * severity_of(pathology, "weakness")
        torque, damping = torque * weak, damping * weak
    return MuscleGains(kp * torque, kv * damping, tmax * torque)


def exo_armature() -> float:
    return EXO_ROTOR_INERTIA * EXO_GEAR**2


def nominal_pelvis_height(subject: Subject) -> float:
    """Hip height above the belt in mid-stance (15-40 % of the cycle) of the healthy curves, foot flat."""
    curves = healthy_curves()
    phi = np.linspace(0.15, 0.40, 26)
    thigh = curves["hip"](phi) - PELVIC_TILT  # thigh angle from vertical, forward positive
    shank = thigh - curves["knee"](phi)
    legs = subject.thigh_length * np.cos(thigh) + subject.shank_length * np.cos(shank)
    return float(subject.ankle_height + legs.mean())


# Exo-only model: human segments keep their frames but no mass (Pinocchio wants an inertial per body).
_NO_MASS = '<inertial pos="0 0 0" mass="0" diaginertia="0 0 0"/>'


def _f(x: float) -> str:
    return f"{x:.9g}"


def _inertial(pos_z: float, mass: float, iyy: float, pos_y: float = 0.0) -> str:
    # Sagittal rotation is what matters; the other axes get a rod-like value so the body is physical.
    return (f'<inertial pos="0 {_f(pos_y)} {_f(pos_z)}" mass="{_f(mass)}" '
            f'diaginertia="{_f(iyy)} {_f(iyy)} {_f(max(iyy * 0.1, 1e-5))}"/>')


def _leg(subject: Subject, pathology: Pathology | None, side: str, human: bool) -> str:
    sign = SIDES[side]
    thigh, shank, foot = (subject.segment(s) for s in ("thigh", "shank", "foot"))
    arm = exo_armature()
    lo_h, hi_h = (DEFAULT_LIMITS[f"hip_{side}"].position_min, DEFAULT_LIMITS[f"hip_{side}"].position_max)
    lo_k, hi_k = (DEFAULT_LIMITS[f"knee_{side}"].position_min, DEFAULT_LIMITS[f"knee_{side}"].position_max)
    lo_a, hi_a = (math.radians(v) for v in HUMAN_RANGE_DEG["ankle"])
    knee_damping = 0.5 + (SPASTIC_DAMPING * severity_of(pathology, "spasticity") if side == "l" else 0.0)
    exo_y = sign * 0.09
    loads = ""
    if side == "l" and human:
        for name, mass, z in (("ankle", ANKLE_MASS * severity_of(pathology, "ankle-mass"), 0.95 * shank.length),
                              ("shank", SHANK_MASS * severity_of(pathology, "shank-mass"), 0.5 * shank.length)):
            if mass > 0:
                r = 0.05
                loads += (f'<body name="load_{name}_l" pos="0 0 {_f(-z)}">'
                          f'{_inertial(0.0, mass, 0.4 * mass * r * r)}'
                          f'<geom type="sphere" size="{r}" rgba="0.8 0.2 0.1 1" contype="0" conaffinity="0"/>'
                          f'</body>')
    heel_x = -0.2 * foot.length
    toe_x = 0.55 * foot.length  # metatarsal heads (push-off contact), heel at -0.2 foot lengths
    sole_z = -subject.ankle_height + FOOT_RADIUS
    tilt_q = f"{_f(math.cos(PELVIC_TILT / 2))} 0 {_f(math.sin(PELVIC_TILT / 2))} 0"
    foot = f"""          <body name="foot_{side}" pos="0 0 {_f(-shank.length)}">
            <joint name="ankle_{side}" type="hinge" axis="0 -1 0" range="{_f(lo_a)} {_f(hi_a)}" limited="true"
                   damping="0.5"/>
            <inertial pos="{_f(heel_x + foot.com)} 0 {_f(-0.5 * subject.ankle_height)}" mass="{_f(foot.mass)}"
                      diaginertia="{_f(0.2 * foot.inertia)} {_f(foot.inertia)} {_f(foot.inertia)}"/>
            <geom name="heel_{side}" type="sphere" pos="{_f(heel_x)} 0 {_f(sole_z)}" size="{FOOT_RADIUS}"
                  contype="0" conaffinity="1" friction="1 0.005 0.0001" solref="{SOLREF}" rgba="0.3 0.3 0.3 1"/>
            <geom name="toe_{side}" type="sphere" pos="{_f(toe_x)} 0 {_f(sole_z)}" size="{FOOT_RADIUS}"
                  contype="0" conaffinity="1" friction="1 0.005 0.0001" solref="{SOLREF}" rgba="0.3 0.3 0.3 1"/>
            <geom type="capsule" fromto="{_f(heel_x)} 0 {_f(sole_z)} {_f(toe_x)} 0 {_f(sole_z)}"
                  size="{FOOT_RADIUS}" rgba="0.4 0.4 0.45 1" contype="0" conaffinity="0"/>
          </body>""" if human else f'<body name="foot_{side}" pos="0 0 {_f(-shank.length)}">{_NO_MASS}</body>'
    return f"""
      <body name="thigh_{side}" pos="0 {_f(sign * subject.hip_width / 2)} 0" quat="{tilt_q}">
        <joint name="hip_{side}" type="hinge" axis="0 -1 0" range="{_f(lo_h)} {_f(hi_h)}" limited="true"
               armature="{_f(arm)}" damping="0.5"/>
        {_inertial(-thigh.com, thigh.mass, thigh.inertia) if human else _NO_MASS}
        <geom type="capsule" fromto="0 0 0 0 0 {_f(-thigh.length)}" size="{_f(0.06 * subject.height / 1.75)}"
              rgba="0.85 0.7 0.6 1" contype="0" conaffinity="0"/>
        <body name="exo_thigh_{side}">
          {_inertial(-0.6 * thigh.length, EXO_THIGH_MASS, EXO_THIGH_MASS * thigh.length**2 / 12, exo_y)}
          <geom type="box" pos="0 {_f(exo_y)} {_f(-0.5 * thigh.length)}" size="0.015 0.01 {_f(0.45 * thigh.length)}"
                rgba="0.2 0.3 0.8 1" contype="0" conaffinity="0"/>
        </body>
        <body name="shank_{side}" pos="0 0 {_f(-thigh.length)}">
          <joint name="knee_{side}" type="hinge" axis="0 1 0" range="{_f(lo_k)} {_f(hi_k)}" limited="true"
                 armature="{_f(arm)}" damping="{_f(knee_damping)}"/>
          {_inertial(-shank.com, shank.mass, shank.inertia) if human else _NO_MASS}
          <geom type="capsule" fromto="0 0 0 0 0 {_f(-shank.length)}" size="{_f(0.045 * subject.height / 1.75)}"
                rgba="0.85 0.7 0.6 1" contype="0" conaffinity="0"/>
          <body name="exo_shank_{side}">
            {_inertial(-0.35 * shank.length, EXO_SHANK_MASS, EXO_SHANK_MASS * shank.length**2 / 12, exo_y)}
            <geom type="box" pos="0 {_f(exo_y)} {_f(-0.35 * shank.length)}" size="0.015 0.01 {_f(0.3 * shank.length)}"
                  rgba="0.2 0.3 0.8 1" contype="0" conaffinity="0"/>
          </body>
          {loads}
          {foot}
        </body>
      </body>"""


def build_xml(subject: Subject | str, pathology: Pathology | str | None = None, part: str = "body") -> str:
    """The MJCF text of ``subject`` (name S1..S7 or a Subject) wearing the exo, with ``pathology``.

    ``part="body"``: the simulation world (patient, exo, belt, actuators). ``part="exo"``: the exoskeleton's
    links alone on a fixed pelvis (joints ``JOINTS`` only, no human mass), for transparency compensation.
    """
    if part not in ("body", "exo"):
        raise InputError(f"unknown model part {part!r}; use 'body' or 'exo'")
    subject = get_subject(subject)
    pathology = parse_pathology(pathology)
    human = part == "body"
    z0 = nominal_pelvis_height(subject)
    weight = subject.mass * G
    actuators = [
        f'    <motor name="exo_{j}" joint="{j}" gear="{_f(EXO_GEAR)}" ctrllimited="true" '
        f'ctrlrange="{_f(-DEFAULT_LIMITS[j].torque_max / EXO_GEAR)} {_f(DEFAULT_LIMITS[j].torque_max / EXO_GEAR)}"/>'
        for j in JOINTS]
    pelvis = f'<body name="pelvis" pos="0 0 {_f(z0)}">' + ("" if human else _NO_MASS)
    belt = ""
    if human:
        # muscles in the patient's plan order (JOINTS, then the ankles) so the simulation writes one slice
        for joint, side in [tuple(j.split("_")) for j in JOINTS] + [("ankle", "l"), ("ankle", "r")]:
            g = muscle_gains(subject, pathology, side, joint)
            actuators.append(
                f'    <position name="mus_{joint}_{side}" joint="{joint}_{side}" kp="{_f(g.kp)}" kv="{_f(g.kv)}" '
                f'forcelimited="true" forcerange="{_f(-g.torque_max)} {_f(g.torque_max)}"/>')
        actuators.append(f'    <velocity name="belt" joint="belt" kv="{_f(BELT_SERVO)}"/>')
        actuators.append(
            f'    <general name="bws" joint="pelvis_z" ctrllimited="true" ctrlrange="0 1" '
            f'gainprm="{_f(BWS_FRACTION * weight)}" biastype="affine" '
            f'biasprm="0 {_f(-BWS_STIFFNESS)} {_f(-BWS_DAMPING)}" forcelimited="true" '
            f'forcerange="0 {_f(BWS_MAX_FRACTION * weight)}"/>')
        pelvis += f"""
      <joint name="pelvis_z" type="slide" axis="0 0 1" range="{_f(PELVIS_RANGE[0])} {_f(PELVIS_RANGE[1])}"/>
      {_inertial(0.0, subject.trunk_mass, 0.05 * subject.trunk_mass)}"""
        belt = f"""
    <body name="belt" pos="0 0 -0.02">
      <joint name="belt" type="slide" axis="1 0 0"/>
      <inertial pos="0 0 0" mass="{_f(BELT_MASS)}" diaginertia="1e5 1e5 1e5"/>
      <geom name="belt" type="box" size="{_f(BELT_HALF_LENGTH)} 0.45 0.02" material="belt"
            contype="1" conaffinity="0" friction="1 0.005 0.0001" solref="{SOLREF}"/>
    </body>"""
    label = f"{subject.name} {part}" + (f" {pathology.name}:{pathology.severity:g}" if pathology else "")
    legs = _leg(subject, pathology, "l", human) + _leg(subject, pathology, "r", human)
    return f"""<mujoco model="hipknee_exo {label}">
  <!-- Generated by sim.world.build_xml: subject {subject.name}, height {subject.height:.3f} m, mass {subject.mass:.1f} kg,
       thigh {subject.thigh_length:.3f} m, shank {subject.shank_length:.3f} m (Winter 2009 Table 4.1). -->
  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>
  <option timestep="0.001" integrator="implicitfast" gravity="0 0 {_f(-G)}" cone="elliptic"/>
  <visual><global offwidth="640" offheight="480"/></visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.25 0.25 0.25" rgb2="0.35 0.35 0.35" width="64" height="64"/>
    <material name="belt" texture="grid" texrepeat="100 2"/>
  </asset>
  <worldbody>
    <light pos="0 -2 3" dir="0 0.6 -0.8" directional="true"/>
    <camera name="side" pos="0.1 -1.7 {_f(0.55 * z0)}" xyaxes="1 0 0 0 0 1" fovy="45"/>
    {pelvis}
      <geom type="box" size="0.09 {_f(subject.hip_width / 2 + 0.03)} 0.08" pos="0 0 0.06" rgba="0.6 0.6 0.7 1"
            contype="0" conaffinity="0"/>{legs}
    </body>{belt}
  </worldbody>
  <actuator>
{chr(10).join(actuators)}
  </actuator>
</mujoco>
"""


def subject_dynamics(subject: Subject | str, part: str = "body", pathology: Pathology | str | None = None):
    """``exoctrl.dynamics.Dynamics`` (Pinocchio) of ``build_xml(subject, pathology, part)``."""
    from exoctrl.dynamics import Dynamics

    return Dynamics(build_xml(subject, pathology, part=part))


def build_model(subject: Subject | str, pathology: Pathology | str | None = None):
    """Compiled ``mujoco.MjModel`` of ``build_xml(subject, pathology)``."""
    import mujoco

    return mujoco.MjModel.from_xml_string(build_xml(subject, pathology))


def write_examples(folder=None) -> list[str]:
    """Write the static examples in ``robots/hipknee_exo``: S1's world, S1's exo-only model and the
    subject table (``python -m sim.world``)."""
    from exoctrl.fileio import atomic_write
    from sim.anthropometry import SUBJECTS

    folder = Path(folder) if folder else EXAMPLE_DIR
    rows = ["subject,height_m,mass_kg,thigh_m,shank_m,foot_m,ankle_height_m,hip_width_m,"
            "thigh_kg,shank_kg,foot_kg,trunk_kg,pelvis_height_m"]
    for s in SUBJECTS.values():
        rows.append(",".join([s.name] + [f"{v:.4f}" for v in (
            s.height, s.mass, s.thigh_length, s.shank_length, s.foot_length, s.ankle_height, s.hip_width,
            s.segment("thigh").mass, s.segment("shank").mass, s.segment("foot").mass, s.trunk_mass,
            nominal_pelvis_height(s))]))
    written = []
    for name, text in (("hipknee_exo.xml", build_xml("S1")), ("hipknee_exo_only.xml", build_xml("S1", part="exo")),
                       ("anthropometry.csv", "\n".join(rows) + "\n")):
        written.append(str(atomic_write(folder / name, text)))
    return written


if __name__ == "__main__":
    print("\n".join(write_examples()))
