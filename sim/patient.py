"""The human in the loop: a patient who walks on the treadmill in the exoskeleton (MuJoCo physics).

The patient follows the seed paper's walking-phase model (Eq. 1-2). For each leg, with state
``x = (hip, knee)`` and phase k (boundaries 0 / 0.50 / 0.73 of that leg's cycle):

* task constraint ``A_k`` (1 x 2, from the ankle's Jacobian, ``exoctrl.dynamics``):
  k = 0 stance: ankle horizontal velocity; k = 1 pre-swing + initial swing: ankle vertical velocity (foot
  clearance); k = 2 mid + terminal swing: ankle horizontal velocity (foot placement);
* task policy ``b_k``: stance ``-v_belt`` (the foot moves with the belt); clearance: track the healthy
  ankle height ``z*(phi)``; placement: move to the step-length target ``x*(phi)`` (point attractor with a
  moving target, gain ``TASK_GAIN``). Cadence sets the phase rate, step length sets ``v_belt`` and the
  placement target;
* nullspace policy ``pi(x) = dx*/dt + K (x*(phi) - x)`` (Eq. 2's pi, here indexed by the metronome phase):
  an attractor to the healthy hip / knee curves ``x*`` fitted to the normative data (``sim.reference``);
  ``stiff-knee`` lowers ``x*`` of the left knee in swing;
* intention ``u = A_k^+ b_k + N_k pi(x)`` (Eq. 2), recomputed every ``control_dt`` and integrated into the
  patient's planned joint trajectory ``x_plan`` (an internal forward model of the movement);
* muscles track the plan with finite strength: per joint a PD servo ``kp (x_plan - q) + kv (u - qd)``
  with torque limits (MuJoCo actuators ``mus_*``). Loads (pathology masses) and exoskeleton torques
  therefore change the actual movement, while the plan stays the patient's own.

``policy="limit-cycle"`` (experimental, not the default): pi is an autonomous vector field of the leg
state, ``pi(x) = f (dx*/dphi + K~ (x* - x))`` at the orbit point nearest x (tangent flow along the healthy
orbit plus attraction to it; the nearest point is searched only ahead of the previous one, ``ORBIT_AHEAD``,
because the orbit passes close to itself at loading response and terminal swing; an early heel strike
restarts it at the orbit's start), scaled by the leg's stride frequency f; no clock. The phase k comes from
the leg's own events (heel strike -> 0, the other leg's heel strike or the own toe-off in late stance -> 1,
mid-swing orbit phase 0.73 -> 2; a contact in mid swing is a scuff, ``SCUFF_ORBIT``). The swing tasks'
timing is the leg's orbit phase, or its own clock from pre-swing when the orbit lags it (``TASK_CLOCK_SLACK``).
The metronome is a cue: at each heel strike the leg's stride frequency gets a phase and a period correction
from its asynchrony to the beat (``SYNC_CORRECTION``, ``PERIOD_CORRECTION``); the legs are coupled in
anti-phase through each other's orbit phase (``LEG_COUPLING``). Measured (S1-S7, 20 s after 3 s, README "Simulated
patient"): cadence within 1 % of a 93 / 106 / 140 steps/min cue, left-leg gps_normative 3.4-3.7 / 5.2-5.9 /
10.7-10.9 deg (template 4.6-4.9 / 6.2-6.9 / 9.5-10.2); but the knee ROM leaves the normative band at 140, a
3.5 kg ankle mass changes the knee ROM by only +1.5 / +0.6 / +2.1 % on average (template +2.4 / +2.9 / -0.6 %),
and the gait varies more between seeds than the template's.

What drives the gait (``policy="template"``): a metronome phase oscillator at the commanded cadence (as in
the paper's experiment, where heel strikes followed a metronome) indexes ``x*`` and the tasks; the stance
task is enforced physically by the belt friction. The ankles track the normative ankle curve through the same
attractor (no exo there), with ``SWING_DORSIFLEXION`` added in swing for toe clearance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from exoctrl.sim.anthropometry import Subject, get_subject
from exoctrl.sim.pathology import STIFF_KNEE_DROP, Pathology, parse_pathology, severity_of
from exoctrl.sim.reference import NORMATIVE_CADENCE, FourierCurve
from exoctrl.sim.style import check_style, personal_curves
from exoctrl.sim.world import EXO_GEAR, FOOT_RADIUS, PELVIS_RANGE, build_xml

from exoctrl.control.phase import phase_index
from exoctrl.dynamics import Dynamics
from exoctrl.errors import FaultError, InputError
from exoctrl.joints import JOINTS

PHASE_BOUNDARIES = (0.0, 0.50, 0.73)
# Cadences the simulated patients walk (measured, S1-S7 healthy, 12 s: one heel strike per stride and leg,
# measured cadence within 1 % at 40-160 steps/min; at 170 S5's right foot touched down extra, at 180 S7
# stopped striking, at 200 S1 did not walk at all).
CADENCE_RANGE = (40.0, 160.0)
DEFAULT_CADENCE = 106.0
NULLSPACE_GAIN = 10.0  # 1/s, K of pi
TASK_GAIN = 20.0  # 1/s, alpha of the point attractors in b_k
STEP_LENGTH_EXPONENT = 0.3  # step length ~ cadence^0.3 (faster cadence, longer steps)
STRIDE_JITTER = 0.02  # relative SD of step length from stride to stride
MOTOR_NOISE = 0.02  # rad/s SD of the noise added to pi (Ornstein-Uhlenbeck, 0.1 s)
MOTOR_NOISE_TAU = 0.1
LOAD_ADAPTATION = 0.8  # fraction of an added mass the patient's feedforward has learned
POLICIES = ("limit-cycle", "template")
# Limit-cycle policy: per control step the orbit phase of the plan is searched this far back / ahead (cycle
# fractions) of the previous one (continuity). At each own heel strike the metronome corrects the leg's stride
# frequency as the two-process model of sensorimotor synchronisation does (Mates 1994; Repp 2005): a phase
# correction, SYNC_CORRECTION x the asynchrony for the next stride (at most MAX_FREQ_CORRECTION), and a period
# correction that accumulates PERIOD_CORRECTION x the asynchrony (at most MAX_PERIOD_CORRECTION). The stance is
# paced by the belt, so a frequency change moves only the swing, ~40 % of the stride: these gains shift the next
# heel strike by ~0.4 and ~0.2 of the asynchrony, the size of the corrections measured in tapping (Repp 2005:
# phase correction about half the asynchrony per beat; period correction slower). Without the period correction
# a cue away from the orbit's own rhythm left a standing asynchrony (S6: 88.6 steps/min at a 93 cue).
ORBIT_BACK, ORBIT_AHEAD = 0.0, 0.04
SYNC_CORRECTION = 1.0
# The swing tasks (clearance, placement) follow the leg's orbit phase, or its own clock when the orbit phase
# lags that by more than TASK_CLOCK_SLACK: a clock that starts at pre-swing (at the orbit phase, at least 0.5)
# and runs at the leg's stride frequency, up to TASK_CLOCK_END. Timed by the orbit phase alone, a leg whose
# state lagged (a stiff knee's toe dragging on the belt) held its own targets back. A healthy leg stays within
# the slack (S6 at 106 steps/min: the clock never takes over); a clock that took over at once made the healthy
# gait differ between seeds by 1.5-4 deg.
TASK_CLOCK_END = 0.999
TASK_CLOCK_SLACK = 0.03
MAX_FREQ_CORRECTION = 0.15
PERIOD_CORRECTION = 0.5
MAX_PERIOD_CORRECTION = 0.3
MIN_SWING_EVENT = 0.2  # s off the belt before a contact is the leg's own heel strike
# ... unless the leg's orbit phase is in this range (mid swing to early terminal swing): a toe catching the belt
# (a scuff), after which the swing goes on. Heel strikes come at orbit phase 0.94-1.0 (early) or 0-0.15 (S1-S7).
SCUFF_ORBIT = (0.5, 0.9)
# Orbit phase of mid stance: pre-swing may start from here on, and a swing leg whose foot is still off the belt
# here is taken as landed (a missed touch-down). Before it, a late foot lands with its own contact, a heel strike
# that the metronome corrects: a fallback at 0.15 took the loaded leg of a late walker (ankle mass, style 0.8) into
# stance in the air, with no correction, and its walk drifted off the cue (`exoctrl bench walks`: 23 of 35 such
# walks held, now 27).
MID_STANCE = 0.3
LEG_COUPLING = 0.1  # limit cycle: anti-phase coupling of the legs' orbit phases (relative stride-frequency gain)
# Extra ankle dorsiflexion in swing (raised cosine over 62-100 %, peak at 81 %): the rigid one-segment foot
# has no toe joint and the sagittal model no hip hiking, so the normative ankle curve alone leaves ~14 mm of
# toe clearance, and an ankle weight made the toe catch on the belt.
SWING_DORSIFLEXION = math.radians(6.0)
CONTACT_TOLERANCE = 1.0e-3  # m: a foot sphere this close to the belt counts as touching
_TABLE_SIZE = 2000
_WARNINGS = (
    "mjWARN_BADQACC",
    "mjWARN_BADQVEL",
    "mjWARN_BADQPOS",
    "mjWARN_BADCTRL",
    "mjWARN_CONTACTFULL",
    "mjWARN_CNSTRFULL",
    "mjWARN_INERTIA",
)


_sum = np.add.reduce  # ndarray.sum without its Python wrapper (~0.4 us a call)
_isfinite = math.isfinite


def check_cadence(cadence: float) -> float:
    """Return ``cadence`` (steps/min) as a float; ``InputError`` unless it is a number in ``CADENCE_RANGE``."""
    if (
        not isinstance(cadence, (int, float))
        or not math.isfinite(cadence)
        or not CADENCE_RANGE[0] <= cadence <= CADENCE_RANGE[1]
    ):
        raise InputError(f"cadence {cadence!r} steps/min outside {CADENCE_RANGE[0]:g}-{CADENCE_RANGE[1]:g}")
    return float(cadence)


def _adapted(pathology: Pathology | None, adaptation: float) -> Pathology | None:
    """Return the pathology the internal model believes in: an added mass scaled by ``adaptation``.

    Other pathologies are not in the body model.
    """
    if pathology is None or pathology.name not in ("ankle-mass", "shank-mass") or adaptation == 0.0:
        return None
    return Pathology(pathology.name, pathology.severity * adaptation)


def _window(phi: np.ndarray, start: float, end: float) -> np.ndarray:
    """Evaluate a raised cosine of ``phi``: 0 outside [start, end], 1 in the middle."""
    w = np.zeros_like(phi)
    inside = (phi >= start) & (phi <= end)
    w[inside] = 0.5 * (1.0 - np.cos(2.0 * np.pi * (phi[inside] - start) / (end - start)))
    return w


@dataclass(slots=True)
class PatientState:
    """What one physics step leaves.

    Angles in rad, ``q``/``qd`` in ``JOINTS`` order; per-leg arrays are
    (left, right). ``A`` row i is leg i's task constraint (1 x 2 in its hip, knee), ``b`` its task policy;
    ``u_intended`` is the patient's intention (Eq. 2) in JOINTS order. A fresh object every step (not
    frozen only because frozen dataclasses are slow to build at 1 kHz); ``A``, ``b``, ``u_intended`` are
    shared between the steps of one control period, so do not modify them.
    """

    time: float
    q: np.ndarray
    qd: np.ndarray
    ankle: np.ndarray
    contact: np.ndarray
    foot_pos: np.ndarray
    phase: float
    phase_k: tuple[int, int]
    A: np.ndarray
    b: np.ndarray
    u_intended: np.ndarray
    support_force: float
    support_saturated: bool
    belt_speed: float
    cadence: float
    penetration: float
    # each leg's stride frequency (1/s) in its last intention: the cue's, or the limit cycle's own (corrected
    # by the metronome, coupled to the other leg) that scales its pi
    stride_frequency: tuple[float, float]


class PatientSim:
    """A simulated patient on the treadmill, walking at ``cadence`` steps/min.

    The subject is S1..S7 or a ``Subject``, with an optional pathology (``"ankle-mass"``,
    ``"ankle-mass:0.5"``, a ``Pathology``).

    ``reference`` replaces the healthy curves x* of pi (keys hip, knee, ankle; ``sim.reference``); ``style`` (0..2)
    gives the subject its own healthy hip and knee curves instead of the normative mean (``sim.style``).
    ``policy``: ``"template"`` (default; pi indexed by the metronome phase, see the module docstring) or
    ``"limit-cycle"`` (experimental, see below).
    ``step(exo_torque)`` advances ``physics_dt`` with the exoskeleton's joint torques (N m, JOINTS order,
    clipped to the drive limits) and returns a ``PatientState``.
    """

    def __init__(
        self,
        subject: Subject | str = "S1",
        pathology: Pathology | str | None = None,
        cadence: float = DEFAULT_CADENCE,
        seed: int = 0,
        physics_dt: float = 1e-3,
        control_dt: float = 5e-3,
        step_length: float | None = None,
        strength: float = 1.0,
        noise: float = 1.0,
        load_adaptation: float = LOAD_ADAPTATION,
        reference: dict[str, FourierCurve] | None = None,
        policy: str = "template",
        style: float = 0.0,
    ):
        import mujoco

        self._mj = mujoco
        self.subject = get_subject(subject)
        self.pathology = parse_pathology(pathology)
        self._cadence = check_cadence(cadence)
        for name, value, lo in (("physics_dt", physics_dt, 1e-5), ("control_dt", control_dt, physics_dt)):
            if not isinstance(value, (int, float)) or not math.isfinite(value) or not lo <= value <= 0.02:
                raise InputError(f"{name} {value!r} s outside {lo:g}-0.02 s")
        if not isinstance(strength, (int, float)) or not 0.05 <= strength <= 5.0:
            raise InputError(f"strength {strength!r} outside 0.05-5")
        if not isinstance(load_adaptation, (int, float)) or not 0.0 <= load_adaptation <= 1.0:
            raise InputError(f"load_adaptation {load_adaptation!r} outside 0-1")
        if step_length is not None and not (isinstance(step_length, (int, float)) and 0.1 <= step_length <= 1.2):
            raise InputError(f"step_length {step_length!r} m outside 0.1-1.2 m")
        if policy not in POLICIES:
            raise InputError(f"policy {policy!r}: use one of {', '.join(POLICIES)}")
        self.style = check_style(style)
        if reference is not None and self.style:
            raise InputError("give the patient a style or reference curves, not both")
        self.policy = policy
        self.seed = int(seed)
        self.noise = float(noise)
        self.xml = build_xml(self.subject, self.pathology)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.model.opt.timestep = physics_dt
        self.data = mujoco.MjData(self.model)
        # Views into MjData, cached: each attribute access builds a new wrapper (~1 us), too slow at 1 kHz.
        # mj_resetData keeps the buffers, so the views stay valid for the life of ``data``.
        d = self.data
        self._qpos, self._qvel, self._ctrl = d.qpos, d.qvel, d.ctrl
        self._geom_xpos, self._act_force = d.geom_xpos, d.actuator_force
        self._geom_xpos_flat, self._xpos_flat = d.geom_xpos.reshape(-1), d.xpos.reshape(-1)
        if not (np.shares_memory(self._geom_xpos_flat, d.geom_xpos) and np.shares_memory(self._xpos_flat, d.xpos)):
            raise RuntimeError("MjData arrays are expected to be contiguous (flat views of them)")
        self._warn_number = d.warning.number
        self.dt = physics_dt
        self._ctrl_every = max(1, int(round(control_dt / physics_dt)))
        self.dynamics = Dynamics(self.xml)
        # The patient's internal model knows its own body and the exo, and a fraction of an added load.
        self._internal = Dynamics(build_xml(self.subject, _adapted(self.pathology, load_adaptation)))
        names = self._internal.joint_names
        plan_joints = list(JOINTS) + ["ankle_l", "ankle_r"]
        self._plan_to_model = np.array([names.index(j) for j in plan_joints])
        self._id_q, self._id_v, self._id_a = (np.zeros(self._internal.model.nq) for _ in range(3))
        self._setup_indices(strength)
        self.reference = personal_curves(self.subject.name, self.style) if reference is None else reference
        missing = {"hip", "knee", "ankle"} - set(self.reference)
        if missing:
            raise InputError(f"reference curves missing {sorted(missing)}")
        self._build_tables()
        self._fixed_step_length = step_length
        self.reset()

    # -- construction ---------------------------------------------------------------------------
    def _setup_indices(self, strength: float) -> None:
        m, mj = self.model, self._mj
        jid = {m.joint(i).name: i for i in range(m.njnt)}
        self._qadr = np.array([m.jnt_qposadr[jid[j]] for j in JOINTS])
        self._vadr = np.array([m.jnt_dofadr[jid[j]] for j in JOINTS])
        self._ankle_q = np.array([m.jnt_qposadr[jid[f"ankle_{s}"]] for s in "lr"])
        self._pelvis_q = m.jnt_qposadr[jid["pelvis_z"]]
        self._belt_q = m.jnt_qposadr[jid["belt"]]
        act = {m.actuator(i).name: i for i in range(m.nu)}
        self._exo_act = np.array([act[f"exo_{j}"] for j in JOINTS])
        self._mus_act = np.array([act[f"mus_{j}"] for j in JOINTS])
        self._mus_ankle = np.array([act[f"mus_ankle_{s}"] for s in "lr"])
        self._belt_act = act["belt"]
        self._bws_act = act["bws"]
        mus_all = np.concatenate([self._mus_act, self._mus_ankle])
        # Strength scales stiffness, damping and torque limit of every muscle servo (position actuator:
        # gain kp, bias (0, -kp, -kv)).
        m.actuator_gainprm[mus_all, 0] *= strength
        m.actuator_biasprm[mus_all, 1:3] *= strength
        m.actuator_forcerange[mus_all] *= strength
        kp = m.actuator_gainprm[:, 0]
        kv = -m.actuator_biasprm[:, 2]
        # Muscle servos in plan order: hip_l, knee_l, hip_r, knee_r, ankle_l, ankle_r.
        if not np.array_equal(mus_all, np.arange(mus_all[0], mus_all[0] + 6)):
            raise RuntimeError("sim.world must list the muscles in plan order")
        self._ctrl_mus = self._ctrl[int(mus_all[0]) : int(mus_all[0]) + 6]
        if not np.array_equal(self._exo_act, np.arange(self._exo_act[0], self._exo_act[0] + 4)):
            raise RuntimeError("sim.world must list the exo motors in JOINTS order")
        self._ctrl_exo = self._ctrl[int(self._exo_act[0]) : int(self._exo_act[0]) + 4]
        self._lead = kv[mus_all] / kp[mus_all]
        self._kp = kp[mus_all].copy()
        self._exo_ctrl_max = m.actuator_ctrlrange[self._exo_act, 1].copy()
        self._exo_ctrl_min = -self._exo_ctrl_max
        # support saturation bounds as Python floats: the state is built from scalars every step
        lo, hi = m.actuator_forcerange[self._bws_act]
        self._bws_bounds = (float(lo + 1e-9), float(hi - 1e-9))
        self._pelvis_bounds = (PELVIS_RANGE[0] + 1e-4, PELVIS_RANGE[1] - 1e-4)
        self._foot_geoms = np.array(
            [mj.mj_name2id(m, mj.mjtObj.mjOBJ_GEOM, n) for n in ("heel_l", "toe_l", "heel_r", "toe_r")]
        )
        self._foot_z = 3 * self._foot_geoms + 2  # into geom_xpos flattened
        # ankle (x, z) of the left then the right foot, and of the thighs (hip centres), into xpos flattened
        xz = lambda bodies: (3 * np.array(bodies)[:, None] + [0, 2]).ravel()  # noqa: E731
        self._foot_xz = xz([m.body(f"foot_{s}").id for s in "lr"])
        self._thigh_xz = xz([m.body(f"thigh_{s}").id for s in "lr"])
        self._warn_ids = np.array([int(getattr(mj.mjtWarning, w)) for w in _WARNINGS])

    def _build_tables(self) -> None:
        """Tabulate per leg over the cycle: x* (hip, knee) and its phi-derivative, ankle reference, foot path.

        The foot path is the healthy ankle trajectory (x, z) relative to the hip with derivatives.
        """
        curves = self.reference
        phi = np.linspace(0.0, 1.0, _TABLE_SIZE + 1)
        hip, knee, ankle = curves["hip"](phi), curves["knee"](phi), curves["ankle"](phi)
        dhip, dknee, dankle = (curves[n].derivative(phi) for n in ("hip", "knee", "ankle"))
        lift = SWING_DORSIFLEXION * _window(phi, 0.62, 1.0)
        ankle = ankle + lift
        dankle = dankle + np.gradient(lift, phi)
        feet = np.array([self.dynamics.feet(np.array([h, k, h, k]))[0][0] for h, k in zip(hip, knee)])
        dfeet = np.gradient(feet, phi, axis=0)
        self.step_length_natural = float(feet[0, 0] - feet[_TABLE_SIZE // 2, 0])
        self._hs_x = float(feet[0, 0])
        tables = []
        for side in "lr":
            drop = STIFF_KNEE_DROP * severity_of(self.pathology, "stiff-knee") if side == "l" else 0.0
            w = _window(phi, 0.55, 1.0)  # peaks at the swing knee flexion peak
            knee_s = knee * (1.0 - drop * w)
            dknee_s = np.gradient(knee_s, phi)
            # columns: hip*, knee*, dhip*, dknee*, ankle*, dankle*, x_task, z_task, dx_task, dz_task,
            # ddhip*, ddknee*, ddankle* (derivatives per cycle fraction)
            dd = np.gradient(np.column_stack([dhip, dknee_s, dankle]), phi, axis=0)
            tables.append(
                np.column_stack(
                    [hip, knee_s, dhip, dknee_s, ankle, dankle, feet[:, 0], feet[:, 1], dfeet[:, 0], dfeet[:, 1], dd]
                )
            )
        self._tables = tables

    # -- public API -----------------------------------------------------------------------------
    @property
    def cadence(self) -> float:
        """The metronome's cadence, steps/min."""
        return self._cadence

    @property
    def time(self) -> float:
        """Simulated time, s."""
        return float(self.data.time)

    @property
    def metronome_phase(self) -> float:
        """The metronome's phase of the left leg, 0..1 from its beat (the right leg's is half a cycle on)."""
        return self._phi

    @property
    def belt_speed(self) -> float:
        """Treadmill belt speed, m/s."""
        return self._belt_speed

    @property
    def step_length(self) -> float:
        """Commanded mean step length (m): set by cadence (or fixed by the caller); belt = it x cadence."""
        return self._step_length

    def set_cadence(self, cadence: float) -> None:
        """Change the metronome; the phase stays continuous, belt speed and step length follow."""
        self._cadence = check_cadence(cadence)
        self._update_behaviour()

    def heel_strike_gap(self, phase: float = 0.0) -> float:
        """Height (m) of the left heel above the belt with both legs posed at the plan of left phase ``phase``.

        Kinematics only (a fresh ``MjData``; the walk is not touched): hips, knees and ankles at the healthy
        plan (left at ``phase``, right half a cycle on) and the trailing (right) foot's lowest point on the
        belt. Positive: the sagittal body cannot touch down in that posture, so its heel strike comes later in
        the cycle than the normative curves' 0 % (README "Findings": the curves' lead).
        """
        mj, m = self._mj, self.model
        d = mj.MjData(m)
        left, right = self._row(phase % 1.0, 0), self._row((phase + 0.5) % 1.0, 1)
        d.qpos[self._qadr] = (left[0], left[1], right[0], right[1])
        d.qpos[self._ankle_q] = (left[4], right[4])
        mj.mj_kinematics(m, d)
        heel_l, _toe_l, heel_r, toe_r = d.geom_xpos[self._foot_geoms, 2].tolist()
        return heel_l - min(heel_r, toe_r)

    def reset(self) -> PatientState:
        """Back to left heel strike at t = 0 with the same seed."""
        mj, m, d = self._mj, self.model, self.data
        mj.mj_resetData(m, d)
        self._rng = np.random.default_rng(self.seed)
        self._phi = 0.0
        self._orb = [0.0, 0.5]  # limit cycle: each leg's orbit phase (of its planned state)
        self._kev = [0, 1]  # limit cycle: each leg's phase k from its own events
        self._off_since = [None, 0.0]  # time each foot left the belt (None: on it)
        self._freq_correction = [0.0, 0.0]  # limit cycle: each leg's phase + period correction (relative)
        self._period_correction = [0.0, 0.0]
        self._task_start = [(0.0, 0.0), (0.0, 0.5)]  # limit cycle: (time, phase) each leg's swing-task clock began
        self._jitter = 1.0
        self._noise_state = np.zeros(4)
        self._update_behaviour()
        rows = [self._row(0.0, 0), self._row(0.5, 1)]
        # The plan holds hips and knees (JOINTS order) then the two ankles.
        self._plan = np.array([rows[0][0], rows[0][1], rows[1][0], rows[1][1], rows[0][4], rows[1][4]])
        d.qpos[self._qadr] = self._plan[:4]
        d.qpos[self._ankle_q] = self._plan[4:]
        mj.mj_kinematics(m, d)
        lowest = d.geom_xpos[self._foot_geoms, 2].min() - FOOT_RADIUS
        d.qpos[self._pelvis_q] = float(np.clip(-lowest, *PELVIS_RANGE))
        d.ctrl[self._bws_act] = 1.0
        d.ctrl[self._belt_act] = -self._belt_speed
        d.qvel[m.jnt_dofadr[m.joint("belt").id]] = -self._belt_speed
        mj.mj_forward(m, d)
        self._steps = 0
        self._ff = np.zeros(6)
        self._last_time = 0.0
        self._exo_torque = np.zeros(4)
        self._update_intention()
        return self._state()

    def step(self, exo_torque: np.ndarray | None = None) -> PatientState:
        """One physics step with the exo's joint torques (N m, JOINTS order; None = zero torque)."""
        self._advance(exo_torque)
        return self._state()

    def run(self, duration: float, exo_torque: np.ndarray | None = None) -> PatientState:
        """Step ``duration`` s with a constant exo torque (default zero); returns the last state."""
        for _ in range(max(1, int(round(duration / self.dt)))):
            self._advance(exo_torque)
        return self._state()

    # -- internals ------------------------------------------------------------------------------
    def _update_behaviour(self) -> None:
        if self._fixed_step_length is not None:
            base = self._fixed_step_length
        else:
            base = self.step_length_natural * (self._cadence / NORMATIVE_CADENCE) ** STEP_LENGTH_EXPONENT
        # The treadmill keeps its speed; stride-to-stride variability moves only the foot placement.
        self._step_length = base
        self._freq = self._cadence / 120.0  # strides per second
        # limit cycle: per leg, corrected by the metronome (the corrections are relative: they outlive a new
        # stride's step-length jitter and a cadence change)
        self._leg_freq = [self._freq * (1.0 + c) for c in self._freq_correction]
        self._belt_speed = base * self._cadence / 60.0
        self._placement_offset = 0.5 * (base * self._jitter - self.step_length_natural)
        self.data.ctrl[self._belt_act] = -self._belt_speed

    def _row(self, phi: float, leg: int) -> np.ndarray:
        pos = phi * _TABLE_SIZE
        i = min(int(pos), _TABLE_SIZE - 1)
        frac = pos - i
        table = self._tables[leg]
        return table[i] * (1.0 - frac) + table[i + 1] * frac

    def _project(self, leg: int, x: tuple[float, float], prev: float) -> float:
        """Find the orbit phase of the leg state ``x``: the nearest point of the healthy orbit x*(phi).

        It is searched near the previous phase (the orbit passes close to itself at loading response and
        terminal swing).
        """
        n = _TABLE_SIZE
        i0 = int(round(prev * n))
        idx = np.arange(i0 - int(ORBIT_BACK * n), i0 + int(ORBIT_AHEAD * n) + 1) % n
        pts = self._tables[leg][idx, 0:2]
        d = (pts[:, 0] - x[0]) ** 2 + (pts[:, 1] - x[1]) ** 2
        return float(idx[int(np.argmin(d))]) / n

    def _events(self) -> None:
        """Limit cycle: update each leg's phase k from its own events.

        Heel strike (contact after >= MIN_SWING_EVENT s off the belt, or any contact once the orbit phase has
        passed the end of the swing; not a scuff: ``SCUFF_ORBIT``) -> k = 0; in mid or late stance (orbit phase
        ``MID_STANCE``-0.73) the other leg's heel strike or the leg's own toe-off -> k = 1
        (pre-swing); the swing leg passing orbit phase 0.73 (mid-swing) -> k = 2. Fallbacks on the orbit phase
        when an event does not come (a missed touch-down: a swing leg still off the belt at ``MID_STANCE``). At
        each own heel strike the stride frequency is corrected towards the metronome (phase and period correction,
        ``SYNC_CORRECTION``).
        """
        z = self._geom_xpos[self._foot_geoms, 2] - FOOT_RADIUS
        touching = (z < CONTACT_TOLERANCE).reshape(2, 2).any(axis=1)
        now = float(self.data.time)
        strikes, toe_offs = [False, False], [False, False]
        for leg in (0, 1):
            if not touching[leg]:
                if self._off_since[leg] is None:
                    self._off_since[leg] = now
                    toe_offs[leg] = True
                continue
            off = self._off_since[leg]
            self._off_since[leg] = None
            scuff = SCUFF_ORBIT[0] <= self._orb[leg] < SCUFF_ORBIT[1]  # the swing goes on
            k = self._kev[leg]
            # past the end of its swing (the orbit phase wrapped) a leg on the belt has landed, also after a scuff
            # or a short lift: without it, it stayed in terminal swing on the belt, its orbit phase stuck at the start
            wrapped = k == 2 and self._orb[leg] < SCUFF_ORBIT[0]
            if k != 0 and not scuff and (wrapped or off is not None and now - off >= MIN_SWING_EVENT):
                strikes[leg] = True
        for leg in (0, 1):
            orb, k = self._orb[leg], self._kev[leg]
            if strikes[leg] or (k == 2 and MID_STANCE <= orb < 0.5):
                self._kev[leg] = 0
                if strikes[leg]:
                    if orb >= SCUFF_ORBIT[1]:  # an early heel strike resets the orbit to its start (stance)
                        self._orb[leg] = 0.0
                    beat = (self._phi + 0.5 * leg) % 1.0  # the metronome's phase for this leg
                    asynchrony = beat - 1.0 if beat > 0.5 else beat  # > 0: the heel strike came late
                    period = self._period_correction[leg] + PERIOD_CORRECTION * asynchrony
                    period = min(MAX_PERIOD_CORRECTION, max(-MAX_PERIOD_CORRECTION, period))
                    phase_corr = min(MAX_FREQ_CORRECTION, max(-MAX_FREQ_CORRECTION, SYNC_CORRECTION * asynchrony))
                    self._period_correction[leg] = period
                    self._freq_correction[leg] = period + phase_corr
                    self._leg_freq[leg] = self._freq * (1.0 + period + phase_corr)
            elif k == 0 and (MID_STANCE <= orb < 0.73 and (strikes[1 - leg] or toe_offs[leg]) or 0.58 <= orb < 0.73):
                self._kev[leg] = 1
                self._task_start[leg] = (now, max(orb, 0.5))
            elif k == 1 and 0.73 <= orb < 0.95:
                self._kev[leg] = 2

    def _update_intention(self) -> None:
        """Eq. 2 per leg at the planned state: u = A_k^+ b_k + N_k pi(x).

        Elementwise arithmetic on Python floats: the same IEEE operations in the same order as on 2-vectors,
        without numpy's cost per call; the dot products stay numpy's (its ``@`` may round differently from
        ``a0 * b0 + a1 * b1``).
        """
        plan = self._plan
        pos, jac = self.dynamics.feet(plan[:4])
        pos = pos.tolist()
        f = self._freq
        cycle = self.policy == "limit-cycle"
        if cycle:
            now = self.data.time
            self._events()
        p = plan.tolist()
        noise = self._noise_state.tolist()
        u = [0.0] * 6
        a_rows, b, ks, rows, freqs = [], [], [], [], []
        for leg in (0, 1):
            x0, x1 = p[2 * leg], p[2 * leg + 1]
            if cycle:
                # pi(x) = f (dx*/dphi + K~ (x* - x)) at the orbit point nearest x: an autonomous vector field
                # of the leg state (tangent flow along the healthy orbit, attraction to it), scaled by the
                # stride frequency; no clock. The tasks' timing follows the leg's own orbit phase.
                phi = self._orb[leg] = self._project(leg, (x0, x1), self._orb[leg])
                # the legs are coupled in anti-phase through each other's state (orbit phase), not a clock
                rel = (self._orb[1 - leg] + 0.5 - phi) % 1.0
                rel = rel - 1.0 if rel > 0.5 else rel
                f = self._leg_freq[leg] * (1.0 + LEG_COUPLING * math.sin(2.0 * math.pi * rel))
                k = self._kev[leg]
                gain = NULLSPACE_GAIN * f / (NORMATIVE_CADENCE / 120.0)
            else:
                phi = (self._phi + 0.5 * leg) % 1.0
                k = phase_index(phi, PHASE_BOUNDARIES)
                gain = NULLSPACE_GAIN
            r = self._row(phi, leg).tolist()
            rows.append(r)
            u[4 + leg] = r[5] * f + NULLSPACE_GAIN * (r[4] - p[4 + leg])
            pi0 = r[2] * f + gain * (r[0] - x0) + noise[2 * leg]
            pi1 = r[3] * f + gain * (r[1] - x1) + noise[2 * leg + 1]
            if cycle and k > 0 and phi >= 0.5:
                # the swing tasks keep their own time: a lagging leg (a dragging toe) is still asked to go on
                t0, start = self._task_start[leg]
                clock = min(TASK_CLOCK_END, start + self._leg_freq[leg] * (now - t0)) - TASK_CLOCK_SLACK
                if clock > phi:
                    phi = clock
                    r = self._row(phi, leg).tolist()
            if k == 0:
                a = jac[leg, 0]
                bk = -self._belt_speed
            elif k == 1:
                a = jac[leg, 1]
                bk = r[9] * f + TASK_GAIN * (r[7] - pos[leg][1])
            else:
                ramp = (
                    min(1.0, max(0.0, (phi - PHASE_BOUNDARIES[2]) / (1.0 - PHASE_BOUNDARIES[2]))) if phi >= 0.5 else 1.0
                )
                target = r[6] + self._placement_offset * ramp
                dtarget = r[8] * f + self._placement_offset * f / (1.0 - PHASE_BOUNDARIES[2])
                a = jac[leg, 0]
                bk = dtarget + TASK_GAIN * (target - pos[leg][0])
            a_dot_a, a_dot_pi = (a @ a).item(), (a @ np.array((pi0, pi1))).item()
            a0, a1 = a.tolist()
            p0, p1 = a0 / a_dot_a, a1 / a_dot_a  # A^+
            u[2 * leg] = p0 * bk + pi0 - p0 * a_dot_pi
            u[2 * leg + 1] = p1 * bk + pi1 - p1 * a_dot_pi
            a_rows.append((a0, a1))
            b.append(bk)
            ks.append(k)
            freqs.append(f)
        u = np.array(u)
        self._feedforward(u, rows, self._leg_freq if cycle else (self._freq, self._freq))
        self._u = u
        self._u4 = u[:4]
        self._u_dt = u * self.dt
        self._ctrl_offset = self._lead * u + self._ff
        self._A = np.array(a_rows)
        self._b = np.array(b)
        self._k = tuple(ks)
        self._stride_freq = tuple(freqs)
        self._check_warnings()

    def _advance(self, exo_torque: np.ndarray | None) -> None:
        # ufuncs with out= on cached views: np.clip and slice assignment cost a few us each at 1 kHz
        exo = self._ctrl_exo
        if exo_torque is not None:
            tau = np.asarray(exo_torque, dtype=float)
            if tau.shape != (4,):
                raise InputError(f"exo_torque must have 4 values (JOINTS order), got shape {tau.shape}")
            # the sum is finite when every value is (unless it overflows: then look at each value)
            if not _isfinite(_sum(tau)) and not np.isfinite(tau).all():
                raise InputError(f"exo_torque not finite at t={self.data.time:.3f} s: {tau}")
            # clip(x, lo, hi) as max(min(x, hi), lo): the same values for finite x and lo < hi
            np.divide(tau, EXO_GEAR, out=exo)
            np.minimum(exo, self._exo_ctrl_max, out=exo)
            np.maximum(exo, self._exo_ctrl_min, out=exo)
        else:
            exo.fill(0.0)
        np.add(self._plan, self._ctrl_offset, out=self._ctrl_mus)
        self._mj.mj_step(self.model, self.data)
        now = self.data.time
        if not _isfinite(_sum(self._qpos) + _sum(self._qvel)) or now < self._last_time:
            self._fault("state not finite or reset by MuJoCo", self._last_time + self.dt)
        self._last_time = now
        self._plan += self._u_dt
        new_phi = self._phi + self._freq * self.dt
        if new_phi >= 1.0:
            new_phi -= 1.0
            if self.noise > 0 and self._fixed_step_length is None:
                self._jitter = 1.0 + self.noise * STRIDE_JITTER * self._rng.standard_normal()
                self._update_behaviour()
        self._phi = new_phi
        self._steps += 1
        if self._steps % self._ctrl_every == 0:
            if self.noise > 0:
                h = self._ctrl_every * self.dt
                decay = math.exp(-h / MOTOR_NOISE_TAU)
                self._noise_state = decay * self._noise_state + self.noise * MOTOR_NOISE * math.sqrt(
                    1.0 - decay**2
                ) * self._rng.standard_normal(4)
            belt = self._qpos[self._belt_q]
            if belt < -10.0:  # the box is uniform: shifting it back under the feet changes no contact
                self._qpos[self._belt_q] = belt + 10.0
            self._update_intention()

    def _feedforward(self, u: np.ndarray, rows: list[list[float]], freq: tuple[float, float]) -> None:
        """Compute the muscle feedforward from the internal model: tau = ID(x_plan, u, d2x*/dt2).

        d2x*/dt2 is the healthy curves' acceleration (u itself jumps at phase changes); tau is folded into the
        servo set-point (offset tau / kp) so the muscle torque limits still bound the total.
        """
        fl, fr = freq[0] ** 2, freq[1] ** 2
        left, right = rows
        acc = (left[10] * fl, left[11] * fl, right[10] * fr, right[11] * fr, left[12] * fl, right[12] * fr)
        q, v, a = self._id_q, self._id_v, self._id_a  # the other DOFs stay 0
        idx = self._plan_to_model
        q[idx], v[idx], a[idx] = self._plan, u, acc
        tau = self._internal.inverse_dynamics(q, v, a)[idx]
        self._ff = tau / self._kp

    def _check_warnings(self) -> None:
        if not _sum(self._warn_number.take(self._warn_ids)):  # counts >= 0: their sum is 0 unless one is not
            return
        warned = [w for w, i in zip(_WARNINGS, self._warn_ids) if self._warn_number[i] > 0]
        if warned:
            self._fault(f"MuJoCo warnings {', '.join(warned)}")

    def _fault(self, why: str, time: float | None = None) -> None:
        """Build a FaultError naming the time and the state.

        MuJoCo may already have reset a diverged state, so the state shown is the plan's joint angles too.
        """
        d = self.data
        t = d.time if time is None else time
        q = np.array2string(np.asarray(d.qpos), precision=3)
        qd = np.array2string(np.asarray(d.qvel), precision=3)
        plan = np.array2string(self._plan, precision=3)
        raise FaultError(f"unstable simulation at t={t:.4f} s ({why}): qpos={q} qvel={qd} planned joints={plan}")

    def _state(self) -> PatientState:
        # Built from precomputed flat indices and Python scalars: one numpy call per array the state holds (the
        # same IEEE operations as the array expressions they replace, so the same values to the last bit).
        qpos, qvel = self._qpos, self._qvel
        heel_l, toe_l, heel_r, toe_r = self._geom_xpos_flat.take(self._foot_z).tolist()
        heel_l, toe_l, heel_r, toe_r = (
            heel_l - FOOT_RADIUS,
            toe_l - FOOT_RADIUS,
            heel_r - FOOT_RADIUS,
            toe_r - FOOT_RADIUS,
        )
        pelvis = qpos.item(self._pelvis_q)
        force = self._act_force.item(self._bws_act)
        saturated = (
            force <= self._bws_bounds[0]
            or force >= self._bws_bounds[1]
            or pelvis <= self._pelvis_bounds[0]
            or pelvis >= self._pelvis_bounds[1]
        )
        return PatientState(
            time=self._last_time,
            q=qpos.take(self._qadr),
            qd=qvel.take(self._vadr),
            ankle=qpos.take(self._ankle_q),
            contact=np.array(
                [
                    heel_l < CONTACT_TOLERANCE or toe_l < CONTACT_TOLERANCE,
                    heel_r < CONTACT_TOLERANCE or toe_r < CONTACT_TOLERANCE,
                ]
            ),
            foot_pos=self._feet_actual(),
            phase=self._orb[0] if self.policy == "limit-cycle" else self._phi,
            phase_k=self._k,
            A=self._A,
            b=self._b,
            u_intended=self._u4,
            support_force=force,
            support_saturated=saturated,
            belt_speed=self._belt_speed,
            cadence=self._cadence,
            penetration=max(0.0, -min(heel_l, toe_l, heel_r, toe_r)),
            stride_frequency=self._stride_freq,
        )

    def _feet_actual(self) -> np.ndarray:
        """Actual ankle positions (x, z) relative to the hips, (2, 2), from the MuJoCo state."""
        flat = self._xpos_flat
        return np.subtract(flat.take(self._foot_xz), flat.take(self._thigh_xz)).reshape(2, 2)
