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

from exoctrl.gait import GaitTrial, PreprocessConfig, prepare_trial
from exoctrl.joints import JOINTS, limit_arrays
from sim.closed_loop import RunResult, Trace
from sim.metrics import heel_strikes

SAMPLE_RATE = 100.0  # Hz, like the cohort CSVs the reference was learned from


def _left_leg_series(trace: Trace, boundaries: tuple[float, ...]):
    step = max(1, int(round(1.0 / (SAMPLE_RATE * (trace.time[1] - trace.time[0])))))
    hs = trace.time[heel_strikes(trace.time, trace.contact[:, 0])]
    trial = GaitTrial("patient", "run", trace.time[::step],
                      {"hip_l": trace.q[::step, 0], "knee_l": trace.q[::step, 1]},
                      heel_strikes={"left": hs}, event_source="foot switch")
    prepared = prepare_trial(trial, PreprocessConfig(phase_boundaries=boundaries, sides=("left",)))
    return prepared.legs[0]


def projections_from_rows(rows: np.ndarray) -> np.ndarray:
    """N_k = I - a_k^T a_k for unit constraint rows a_k (K, 2) -> (K, 2, 2)."""
    rows = np.asarray(rows, dtype=float)
    return np.eye(2)[None] - rows[:, :, None] * rows[:, None, :]


def stride_table(result: RunResult, reference: Any, rows: np.ndarray) -> list[dict[str, Any]]:
    """One entry per complete left stride: start time (s), cadence (steps/min), step length (m), hip and
    knee range of motion (deg), APD (Eq. 9 with the left leg's calibrated N_k, ``rows`` (K, 2)), exo torque
    RMS (N m) and whether assistance was active (any correction that stride)."""
    trace = result.trace
    if heel_strikes(trace.time, trace.contact[:, 0]).size < 2:
        return []  # not one complete stride (e.g. a run stopped early)
    leg = _left_leg_series(trace, tuple(reference.phase_boundaries))
    N = projections_from_rows(rows)
    err = leg.u - reference.predict(leg.x)
    ns = np.einsum("nij,nj->ni", N[leg.phase], err)
    sq = (ns**2).sum(axis=1)
    hs_idx = heel_strikes(trace.time, trace.contact[:, 0])
    out = []
    for c in np.unique(leg.cycle):
        m = leg.cycle == c
        start, end = hs_idx[c], hs_idx[c + 1]
        duration = trace.time[end] - trace.time[start]
        seg = slice(start, end)
        out.append({
            "start": round(float(trace.time[start]), 4),
            "cadence": 120.0 / duration,
            "step_length": float(trace.foot_x[start, 0] - trace.foot_x[start, 1]),
            "hip_rom": float(np.degrees(np.ptp(leg.x[m, 0]))),
            "knee_rom": float(np.degrees(np.ptp(leg.x[m, 1]))),
            "apd": float(sq[m].mean() / reference.variance),
            "apd_per_phase": [float(sq[m & (leg.phase == k)].mean() / reference.variance)
                              if np.any(m & (leg.phase == k)) else None for k in range(len(rows))],
            "torque_rms": float(np.sqrt(np.mean(trace.torque[seg] ** 2))),
            "assisted": bool(np.any(trace.delta_u[seg] != 0.0)),
        })
    return out


def limit_hits(trace: Trace, tol: float = 1e-9) -> dict[str, int]:
    """Ticks on which a device limit was exceeded: commanded velocity beyond ``velocity_max``, drive
    torque beyond ``torque_max``, a joint outside its range (the patient's own motion included)."""
    lim = limit_arrays()
    return {
        "velocity": int(np.sum(np.any(np.abs(trace.velocity_cmd) > lim["velocity_max"] + tol, axis=1))),
        "torque": int(np.sum(np.any(np.abs(trace.torque) > lim["torque_max"] + tol, axis=1))),
        "range": int(np.sum(np.any((trace.q < lim["position_min"] - tol) | (trace.q > lim["position_max"] + tol),
                                   axis=1))),
    }


def summarise(result: RunResult, strides: list[dict[str, Any]], *, settle: float = 3.0) -> dict[str, Any]:
    """Run summary over the strides that start after ``settle`` s: mean APD, cadence, step length, ranges;
    exo torque RMS and peak (N m), positive mechanical work of the exo (J), limit hits, QP failures,
    watchdog events, rejected frames, real-time factor."""
    trace = result.trace
    use = [s for s in strides if s["start"] >= settle] or strides
    mean = lambda key: float(np.mean([s[key] for s in use])) if use else math.nan  # noqa: E731
    keep = trace.time >= settle
    power = (trace.torque * trace.qd)[keep]
    dt = float(trace.time[1] - trace.time[0]) if trace.n > 1 else 0.0
    hits = limit_hits(trace)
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
        "qp_failures": int(result.controller_stats.get("qp_failures", 0)),
        "controller_faults": {k: v for k, v in result.controller_stats.items()
                              if k in ("nonfinite", "range", "stale", "phase_lost", "qp_failed", "limit_guard")},
        "watchdog_events": int(watchdog_events),
        "watchdog_latency_ms": wd["max_latency_ms"],
        "watchdog_recoveries": result.watchdog_recoveries,
        "silences_injected": wd["silences"],
        "silences_safe": wd["safe"],
        "frames_rejected": int(host["rejected"] + drive_rejected),
        "realtime_factor": result.realtime_factor,
        "duration": float(trace.time[-1]) if trace.n else 0.0,
        "interrupted": result.interrupted,
    }


def changes(assisted: dict[str, Any], unassisted: dict[str, Any]) -> dict[str, float]:
    """Relative change (%) of the assisted run's APD, cadence, step length and ranges against unassisted."""
    out = {}
    for key in ("apd", "cadence", "step_length", "hip_rom", "knee_rom"):
        a, b = assisted[key], unassisted[key]
        out[key] = float(100.0 * (a - b) / b) if b else math.nan
    return out
