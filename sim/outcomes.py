"""What a closed-loop run did to the patient's gait: per-stride measures and a run summary.

The gait measures use only what a gait lab would record: the left leg's hip and knee angles at 100 Hz and
the foot switches, passed through the same pipeline as ``exoctrl learn`` / ``assess`` (``exoctrl.gait``:
6 Hz zero-lag filter, differentiation, cycles between left heel strikes, phases). The ground truth of the
simulation is not used.

APD per stride is Eq. 9 with the patient's calibrated projections N_k (the controller's calibration walk,
Algorithm 2 steps 3-4): since ``N_k u = N_k pi`` for ``u = A_k^+ b_k + N_k pi``, ``N_k u`` is the nullspace
component and ``APD = sum_k sum_i |N_k (u_i - pi_ref(x_i))|^2 / (I sigma^2)``. Step 1 of Algorithm 2 is not
re-run per stride: at one cadence the task policy b barely varies, so Eq. 5 cannot identify u_ns from one
stride (``NullspaceComponent`` says so), which is why the calibration walk sweeps the cadence.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from exoctrl.sim.closed_loop import RunResult, Trace
from exoctrl.sim.metrics import heel_strikes

from exoctrl.control.types import FAULT_LIMIT_GUARD, FAULT_NAMES
from exoctrl.gait import GaitTrial, PreprocessConfig, prepare_trial
from exoctrl.gait.indices import CYCLE_POINTS, cycle_grid, gait_profile_score, gait_variable_scores, resample_cycle
from exoctrl.joints import JOINTS, limit_arrays
from exoctrl.kinematics import nullspace

SAMPLE_RATE = 100.0  # Hz, like the cohort CSVs the reference was learned from
SATURATION = 0.99  # a drive within 1 % of its torque limit is saturated
LEG_COLUMNS = ((0, 1), (2, 3))  # (hip, knee) columns of the left and right leg in JOINTS order


# -- events and cycles of both legs (foot switches and joint angles only) -------------------------------
def foot_events(trace: Trace, leg: int) -> dict[str, np.ndarray]:
    """Find one foot's gait events (0 left, 1 right) as tick indices.

    ``heel_strikes`` (contact after >= 0.25 s off the belt); per cycle between two heel strikes, the stance is its
    longest contact period (a heel strike may bounce off the belt for a few ms), ``toe_offs`` the end of that stance
    (one per heel strike but the first: the toe-off before it), and ``touchdowns`` every contact onset after the toe-off
    and before the next heel strike: the foot touching the belt in swing, a scuff or a trip.
    """
    contact = np.asarray(trace.contact[:, leg], dtype=bool)
    hs = heel_strikes(trace.time, contact)
    onsets = np.flatnonzero(contact[1:] & ~contact[:-1]) + 1
    offsets = np.flatnonzero(~contact[1:] & contact[:-1]) + 1
    toe_offs, touch = [], []
    if hs.size:
        before = offsets[offsets < hs[0]]
        toe_offs.append(int(before[-1]) if before.size else int(hs[0]))
    for a, b in zip(hs[:-1], hs[1:]):
        starts = np.concatenate([[a], onsets[(onsets > a) & (onsets < b)]])
        ends = np.array([next(iter(offsets[offsets > st]), b) for st in starts])
        ends = np.minimum(ends, b)
        main = int(np.argmax(ends - starts))
        toe_offs.append(int(ends[main]))
        touch.extend(int(st) for st in starts[main + 1 :])
    return {"heel_strikes": hs, "toe_offs": np.array(toe_offs, dtype=int), "touchdowns": np.array(touch, dtype=int)}


def cycle_curve(trace: Trace, leg: int, start: int, end: int) -> np.ndarray:
    """One leg's (hip, knee) from tick ``start`` to ``end`` (its heel strikes) on the 101-point grid (rad)."""
    t = trace.time[start:end]
    frac = (t - trace.time[start]) / (trace.time[end] - trace.time[start])
    return resample_cycle(frac, trace.q[start:end][:, list(LEG_COLUMNS[leg])])


def leg_cycles(trace: Trace, leg: int, settle: float = 0.0) -> list[tuple[int, int, np.ndarray]]:
    """(start, end, curve (101, 2)) of each of a leg's complete cycles starting at or after ``settle`` s."""
    hs = foot_events(trace, leg)["heel_strikes"]
    return [(int(a), int(b), cycle_curve(trace, leg, a, b)) for a, b in zip(hs[:-1], hs[1:]) if trace.time[a] >= settle]


def mean_curves(trace: Trace, settle: float = 0.0) -> np.ndarray:
    """Mean curves (101, 4) rad, hip_l, knee_l, hip_r, knee_r, each leg over its own cycles (NaN if none)."""
    out = np.full((CYCLE_POINTS, 4), np.nan)
    for leg in (0, 1):
        cycles = leg_cycles(trace, leg, settle)
        if cycles:
            out[:, list(LEG_COLUMNS[leg])] = np.mean([c[2] for c in cycles], axis=0)
    return out


def normative_mean() -> np.ndarray:
    """Return the normative mean (101, 4), rad, for both sides.

    It is the Fourier fit (``sim.reference``, shipped as coefficients) of gaitutils' normal.gcd hip and knee
    curves.
    """
    from exoctrl.sim.reference import healthy_curves

    curves = healthy_curves()
    grid = cycle_grid()
    one = np.column_stack([curves["hip"](grid), curves["knee"](grid)])
    return np.hstack([one, one])


def gps(curves: np.ndarray, mean: np.ndarray) -> tuple[float, dict[str, float]]:
    """GPS (deg) of hip and knee, both sides, and the GVS per joint, of curves (101, 4) against mean (101, 4)."""
    gvs = gait_variable_scores(curves, mean)
    return gait_profile_score(gvs), {j: float(g) for j, g in zip(JOINTS, gvs)}


def _symmetry(left: float, right: float) -> float:
    """Symmetry index (%): 100 (L - R) / ((L + R) / 2); 0 = symmetric."""
    den = 0.5 * (left + right)
    return float(100.0 * (left - right) / den) if den and math.isfinite(den) else math.nan


def _torque_by_joint(torque: np.ndarray) -> dict[str, float]:
    if not torque.size:
        return {j: 0.0 for j in JOINTS}
    return {j: float(v) for j, v in zip(JOINTS, np.sqrt(np.mean(torque**2, axis=0)))}


def _saturation(torque: np.ndarray) -> float:
    if not torque.size:
        return 0.0
    lim = limit_arrays()["torque_max"]
    return float(np.mean(np.any(np.abs(torque) >= SATURATION * lim, axis=1)))


def _left_leg_series(trace: Trace, boundaries: tuple[float, ...]):
    step = max(1, int(round(1.0 / (SAMPLE_RATE * (trace.time[1] - trace.time[0])))))
    hs = trace.time[heel_strikes(trace.time, trace.contact[:, 0])]
    trial = GaitTrial(
        "patient",
        "run",
        trace.time[::step],
        {"hip_l": trace.q[::step, 0], "knee_l": trace.q[::step, 1]},
        heel_strikes={"left": hs},
        event_source="foot switch",
    )
    prepared = prepare_trial(trial, PreprocessConfig(phase_boundaries=boundaries, sides=("left",)))
    return prepared.legs[0]


def projections_from_rows(rows: np.ndarray) -> np.ndarray:
    """N_k = I - a_k^T a_k for unit constraint rows a_k (K, 2) -> (K, 2, 2)."""
    rows = np.asarray(rows, dtype=float)
    return np.eye(2)[None] - rows[:, :, None] * rows[:, None, :]


def left_leg_rows(constraints: Any) -> Any:
    """Return what :func:`stride_table` takes as the left leg's constraints.

    A state-dependent model (``LegChainConstraints``) as it is, constant rows as their left leg's (K, 2).
    """
    return constraints if getattr(constraints, "chains", None) is not None else constraints.rows_[0]


def stride_table(result: RunResult, reference: Any, rows: Any, own: np.ndarray | None = None) -> list[dict[str, Any]]:
    """Tabulate each complete left stride of a run.

    Per stride: start time (s), cadence (steps/min), step length (m, left heel strike; ``step_length_right`` at the
    right heel strike in the stride), hip and knee range of motion (deg), APD (Eq. 9 with the left leg's calibrated N_k:
    ``rows`` (K, 2) constant rows, or the controller's ``LegChainConstraints``, whose N(x) is taken at every sample),
    exo torque RMS (N m, and per joint), ``torque_saturation``, whether assistance was active (any correction that
    stride), swing times (s), ``swing_touchdowns`` (both feet, in the stride) and ``gps_own`` / ``gps_normative`` (deg:
    the stride's left cycle and the right cycle starting in it against ``own`` (101, 4), the subject's healthy mean
    curves, and against the normative mean; None without a right cycle or ``own``).
    """
    trace = result.trace
    if heel_strikes(trace.time, trace.contact[:, 0]).size < 2:
        return []  # not one complete stride (e.g. a run stopped early)
    leg = _left_leg_series(trace, tuple(reference.phase_boundaries))
    chains = getattr(rows, "chains", None)
    if chains is not None:  # state-dependent rows (LegChainConstraints): the controller's own N(x) per sample
        N = nullspace(chains[0].task_rows(leg.x, leg.phase, rows.axes))
        n_phases = rows.n_phases
    else:
        N = projections_from_rows(rows)[leg.phase]
        n_phases = len(rows)
    hs_idx = heel_strikes(trace.time, trace.contact[:, 0])
    actions = leg.u
    if (getattr(reference, "metadata", None) or {}).get("actions") == "phase":
        # a reference on phase-normalised actions: u x the stride's own duration (rad per cycle)
        stride_time = np.diff(trace.time[hs_idx])
        actions = leg.u * stride_time[leg.cycle][:, None]
    err = actions - reference.predict(leg.x, leg.phase)
    ns = np.einsum("nij,nj->ni", N, err)
    sq = (ns**2).sum(axis=1)
    ev = [foot_events(trace, 0), foot_events(trace, 1)]
    hs_r = ev[1]["heel_strikes"]
    touch = np.concatenate([ev[0]["touchdowns"], ev[1]["touchdowns"]])
    norm = normative_mean()
    out = []
    for c in np.unique(leg.cycle):
        m = leg.cycle == c
        start, end = hs_idx[c], hs_idx[c + 1]
        duration = trace.time[end] - trace.time[start]
        seg = slice(start, end)
        right = np.flatnonzero((hs_r >= start) & (hs_r < end))
        r0 = int(right[0]) if right.size else None
        curves = None
        if r0 is not None and r0 + 1 < hs_r.size:
            curves = np.hstack([cycle_curve(trace, 0, start, end), cycle_curve(trace, 1, hs_r[r0], hs_r[r0 + 1])])
        to_l = ev[0]["toe_offs"][c + 1]
        out.append(
            {
                "start": round(float(trace.time[start]), 4),
                "cadence": 120.0 / duration,
                "step_length": float(trace.foot_x[start, 0] - trace.foot_x[start, 1]),
                "hip_rom": float(np.degrees(np.ptp(leg.x[m, 0]))),
                "knee_rom": float(np.degrees(np.ptp(leg.x[m, 1]))),
                "apd": float(sq[m].mean() / reference.variance),
                "apd_per_phase": [
                    float(sq[m & (leg.phase == k)].mean() / reference.variance)
                    if np.any(m & (leg.phase == k))
                    else None
                    for k in range(n_phases)
                ],
                "torque_rms": float(np.sqrt(np.mean(trace.torque[seg] ** 2))),
                "torque_rms_by_joint": _torque_by_joint(trace.torque[seg]),
                "torque_saturation": _saturation(trace.torque[seg]),
                "assisted": bool(np.any(trace.delta_u[seg] != 0.0)),
                "step_length_right": (
                    float(trace.foot_x[hs_r[r0], 1] - trace.foot_x[hs_r[r0], 0]) if r0 is not None else None
                ),
                "swing_time_left": float(trace.time[end] - trace.time[to_l]),
                "swing_time_right": (
                    float(trace.time[hs_r[r0]] - trace.time[ev[1]["toe_offs"][r0]]) if r0 is not None else None
                ),
                "swing_touchdowns": int(np.sum((touch >= start) & (touch < end))),
                "gps_own": gps(curves, own)[0] if curves is not None and own is not None else None,
                "gps_normative": gps(curves, norm)[0] if curves is not None else None,
            }
        )
    return out


def limit_hits(trace: Trace, damping: float, tol: float = 1e-9) -> dict[str, int]:
    """Count the ticks on which a device limit was reached by what was asked for, *before* any clamp.

    Limits:

    * ``velocity``: the controller's final guard had to clip the set-point into the velocity / range box
      (``FAULT_LIMIT_GUARD``: the correction or the patient's own motion asked for more);
    * ``torque``: the correction's torque ``damping x delta_u`` (``damping`` the configured drive damping D,
      before the controller lowers it at the limit) or a drive's own torque law before its clamp
      (``Trace.torque_demand``) beyond ``torque_max``;
    * ``range``: a joint outside its range of motion (the patient's own motion included).
    Set-points that reach a limit because the QP was bounded by it are not hits (``torque_saturation``
    counts those).
    """
    lim = limit_arrays()
    tmax = lim["torque_max"] + tol
    torque = (np.abs(damping * trace.delta_u) > tmax) | (np.abs(trace.torque_demand) > tmax)
    return {
        "velocity": int(np.sum((trace.faults & FAULT_LIMIT_GUARD) != 0)),
        "torque": int(np.sum(np.any(torque, axis=1))),
        "range": int(
            np.sum(np.any((trace.q < lim["position_min"] - tol) | (trace.q > lim["position_max"] + tol), axis=1))
        ),
    }


def summarise(
    result: RunResult, strides: list[dict[str, Any]], *, settle: float = 3.0, own: np.ndarray | None = None
) -> dict[str, Any]:
    """Summarise a run over the strides that start after ``settle`` s.

    Mean APD, cadence, step length, ranges; exo torque RMS and peak (N m), per joint, saturation; positive mechanical
    work of the exo (J); limit hits, QP failures, watchdog events, rejected frames, real-time factor; and the outcomes
    the controller does not optimise (``gait_outcomes``).
    """
    from exoctrl.control.config import AssistConfig

    trace = result.trace
    use = [s for s in strides if s["start"] >= settle] or strides
    mean = lambda key: float(np.mean([s[key] for s in use])) if use else math.nan  # noqa: E731
    keep = trace.time >= settle
    power = (trace.torque * trace.qd)[keep]
    dt = float(trace.time[1] - trace.time[0]) if trace.n > 1 else 0.0
    gains = {k: v for k, v in result.scenario.gains.items()}
    gains.setdefault("dt", result.scenario.physics_dt)
    hits = limit_hits(trace, AssistConfig.from_mapping(gains).damping)
    host = result.host_status["counters"]
    drives = result.drive_status
    drive_rejected = sum(drives[j]["counters"]["rejected"] for j in JOINTS)
    watchdog_events = sum(drives[j]["counters"]["watchdog_events"] for j in JOINTS)
    wd = result.watchdog
    return {
        "controller": result.controller,
        "strides": len(use),
        "apd": mean("apd"),
        "cadence": mean("cadence"),
        "step_length": mean("step_length"),
        "hip_rom": mean("hip_rom"),
        "knee_rom": mean("knee_rom"),
        "torque_rms": float(np.sqrt(np.mean(trace.torque[keep] ** 2))) if keep.any() else 0.0,
        "torque_peak": float(np.abs(trace.torque).max()) if trace.n else 0.0,
        "energy": float(np.clip(power, 0.0, None).sum() * dt),
        "limit_hits": sum(hits.values()),
        "limit_hits_by_kind": hits,
        "torque_demand_excess_max": float(max(0.0, np.max(np.abs(trace.torque_demand) - limit_arrays()["torque_max"])))
        if trace.n
        else 0.0,
        "qp_failures": int(result.controller_stats.get("qp_failures", 0)),
        "qp_rate_relaxed": int(result.controller_stats.get("qp_rate_relaxed", 0)),
        "qp_max_rate_jump": float(result.controller_stats.get("qp_max_rate_jump", 0.0)),
        "controller_faults": {k: v for k, v in result.controller_stats.items() if k in FAULT_NAMES.values()},
        "watchdog_events": int(watchdog_events),
        "watchdog_latency_ms": wd["max_latency_ms"],
        "watchdog_recoveries": result.watchdog_recoveries,
        "silences_injected": wd["silences"],
        "silences_safe": wd["safe"],
        "frames_rejected": int(host["rejected"] + drive_rejected),
        "realtime_factor": result.realtime_factor,
        "duration": float(trace.time[-1]) if trace.n else 0.0,
        "interrupted": result.interrupted,
        "torque_rms_by_joint": _torque_by_joint(trace.torque[keep]),
        "torque_saturation": _saturation(trace.torque[keep]),
        **gait_outcomes(trace, settle=settle, own=own),
    }


def gait_outcomes(trace: Trace, *, settle: float = 3.0, own: np.ndarray | None = None) -> dict[str, Any]:
    """Measure what the controller does not optimise, over the walk after ``settle`` s.

    ``gps_own`` and ``gvs_own`` (deg; the mean curves of each leg's cycles against ``own``, the subject's healthy mean;
    None without it), ``gps_normative`` / ``gvs_normative`` (against the normative mean), ``swing_touchdowns`` (both
    feet), step lengths and swing times per side and their symmetry indices (%, 100 (L - R) / mean; 0 = symmetric).
    """
    curves = mean_curves(trace, settle)
    ok = bool(np.all(np.isfinite(curves)))
    g_own = gps(curves, own) if ok and own is not None else (None, None)
    g_norm = gps(curves, normative_mean()) if ok else (None, None)
    ev = [foot_events(trace, 0), foot_events(trace, 1)]
    t = trace.time
    steps, swings = [], []
    for leg in (0, 1):
        hs = ev[leg]["heel_strikes"]
        use = t[hs] >= settle if hs.size else np.zeros(0, bool)
        sl = trace.foot_x[hs[use], leg] - trace.foot_x[hs[use], 1 - leg]
        sw = t[hs[use]] - t[ev[leg]["toe_offs"][use]]
        steps.append(float(np.mean(sl)) if sl.size else math.nan)
        swings.append(float(np.mean(sw)) if sw.size else math.nan)
    touch = sum(int(np.sum(t[e["touchdowns"]] >= settle)) for e in ev)
    return {
        "gps_own": g_own[0],
        "gvs_own": g_own[1],
        "gps_normative": g_norm[0],
        "gvs_normative": g_norm[1],
        "swing_touchdowns": touch,
        "step_length_left": steps[0],
        "step_length_right": steps[1],
        "step_length_symmetry": _symmetry(*steps),
        "swing_time_left": swings[0],
        "swing_time_right": swings[1],
        "swing_time_symmetry": _symmetry(*swings),
    }


RELATIVE_CHANGES = ("apd", "cadence", "step_length", "hip_rom", "knee_rom", "gps_own", "gps_normative", "torque_rms")
ABSOLUTE_CHANGES = ("swing_touchdowns", "step_length_symmetry", "swing_time_symmetry", "torque_saturation")


def changes(assisted: dict[str, Any], unassisted: dict[str, Any]) -> dict[str, float]:
    """Compare the assisted run with the unassisted one.

    Relative change (%) of APD, cadence, step length, ranges, ``gps_own``, ``gps_normative`` and torque RMS; the
    difference (assisted - unassisted) of ``swing_touchdowns`` (count), the symmetry indices (percentage points) and
    ``torque_saturation``; ``torque_rms_by_joint``: the difference per joint (N m).
    """
    out: dict[str, Any] = {}
    for key in RELATIVE_CHANGES:
        a, b = assisted.get(key), unassisted.get(key)
        out[key] = float(100.0 * (a - b) / b) if a is not None and b else math.nan
    for key in ABSOLUTE_CHANGES:
        a, b = assisted.get(key), unassisted.get(key)
        out[key] = float(a - b) if a is not None and b is not None else math.nan
    if "torque_rms_by_joint" in assisted and "torque_rms_by_joint" in unassisted:
        out["torque_rms_by_joint"] = {
            j: assisted["torque_rms_by_joint"][j] - unassisted["torque_rms_by_joint"][j] for j in JOINTS
        }
    return out
