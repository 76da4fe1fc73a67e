"""``exoctrl bench sim``: speed of the patient simulation alone and its steady-walking checks.

JSON keys: ``realtime_factor`` (median over runs of simulated / wall time, 1 kHz physics, one
``PatientSim.step()`` per millisecond incl. building the state), ``realtime_factor_runs``, ``realtime_factor_cpu``
(the same over process CPU time),
``walking`` (one object per subject x cadence: ``cadence_measured``, ``cadence_error_pct``,
``max_penetration_mm``, ``support_saturated_fraction``, ``hs_phase_offset``, hip/knee ``_rom``, ``_min``,
``_max``, ``_in_band``, ``_lag_pct`` (the shift that best aligns the mean curve with the normative mean, %
of the cycle, positive: the simulation leads), ``gps_normative_left`` and ``gps_normative_left_lag_removed`` (deg:
GPS of the left hip and knee mean curves against the normative means, as simulated and after the one shift of
both that minimises it: how much of the deviation from the norm is timing), ...), ``ankle_mass``
(``swing_knee_peak_normal/abnormal``, ``knee_rms_change``,
``hip_rms_change``, ``hip_max_change``, ``cadence_normal/abnormal``), ``heel_strike_geometry`` (per subject,
kinematics only: ``gap_mm_at_0``, the left heel's height above the belt with both legs posed at the healthy
plan of left heel strike and the trailing foot on the belt, and ``static_touchdown_phase``, the first phase
of the plan where that gap closes: what the curves' lead comes from), ``targets`` (pass/fail of the issue's
targets as measured here), ``settings`` (with ``policy``, the patients' healthy policy, ``--policy``).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

from exoctrl.commands import add_patient_policy

HELP = "Patient simulation: realtime factor at 1 kHz and steady-walking checks (cadence, penetration, ROM)"
PAPER_CADENCES = (93.0, 106.0, 119.0, 129.0, 140.0)
COMFORTABLE = 106.0


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the benchmark's options: ``--quick``, seconds per walk, subjects, processes."""
    parser.add_argument("--quick", action="store_true", help="S4 at 106 only, 10 s walks")
    parser.add_argument("--duration", type=float, default=None, help="seconds per walk (default 60, quick 10)")
    parser.add_argument("--subjects", default=None, help="comma-separated (default S1..S7, quick S4)")
    parser.add_argument("--processes", type=int, default=min(2, os.cpu_count() or 1))
    add_patient_policy(parser)


def _speed(seconds: float, repeats: int, policy: str) -> tuple[list[float], list[float]]:
    """Measure the patient simulation's real-time factor: simulated / elapsed seconds per run.

    Over the wall clock, and over this process's CPU time (less sensitive to other jobs on a shared machine).
    The steps run through ``RealTimeLoop`` offline, as in the closed loop.
    """
    from exoctrl.control.loop import RealTimeLoop
    from exoctrl.sim.patient import PatientSim

    wall, cpu = [], []
    for r in range(repeats):
        sim = PatientSim("S4", cadence=COMFORTABLE, seed=r, policy=policy)
        step = sim.step
        loop = RealTimeLoop(sim.dt, offline=True)
        start, start_cpu = time.perf_counter(), time.process_time()
        loop.run(lambda t: step(), duration=seconds)
        wall.append(seconds / (time.perf_counter() - start))
        cpu.append(seconds / (time.process_time() - start_cpu))
    return wall, cpu


def _walk_job(job):
    from exoctrl.sim.evaluate import as_dict, check_walk, record_walk
    from exoctrl.sim.reference import default_normative_path

    subject, pathology, cadence, duration, policy = job
    walk = record_walk(subject, pathology, cadence, duration, policy=policy)
    return as_dict(check_walk(walk, default_normative_path())), walk


def heel_strike_geometry(subject: str) -> dict:
    """Return the healthy plan's heel clearance at left heel strike and the phase where it closes (module docstring)."""
    from exoctrl.sim.patient import PatientSim

    patient = PatientSim(subject, noise=0.0)
    phases = [i / 1000 for i in range(201)]
    touchdown = next((p for p in phases if patient.heel_strike_gap(p) <= 0.0), None)
    return {"gap_mm_at_0": 1000.0 * patient.heel_strike_gap(0.0), "static_touchdown_phase": touchdown}


def run(args: argparse.Namespace) -> dict:
    """Run the real-time factor, the steady-walking checks per subject and cadence, and the ankle-mass effect."""
    import multiprocessing

    from exoctrl.sim.evaluate import pathology_effect

    quick = args.quick
    duration = args.duration or (10.0 if quick else 60.0)
    subjects = args.subjects.split(",") if args.subjects else (["S4"] if quick else [f"S{i}" for i in range(1, 8)])
    cadences = (COMFORTABLE,) if quick else PAPER_CADENCES
    rtf, rtf_cpu = _speed(5.0 if quick else 20.0, 3, args.policy)
    jobs = [(s, None, c, duration, args.policy) for s in subjects for c in cadences]
    jobs.append(("S4", "ankle-mass", COMFORTABLE, duration, args.policy))
    if args.processes > 1:
        with multiprocessing.get_context("spawn").Pool(args.processes) as pool:
            results = pool.map(_walk_job, jobs)
    else:
        results = [_walk_job(j) for j in jobs]
    walking = [r[0] for r in results[:-1]]
    normal = next(w for (r, w), j in zip(results, jobs) if j[0] == "S4" and j[2] == COMFORTABLE and j[1] is None)
    effect = pathology_effect(normal, results[-1][1])
    comfortable = [w for w in walking if w["cadence"] == COMFORTABLE]
    targets = {
        "realtime_factor_ge_25": statistics.median(rtf) >= 25.0,  # issue 12 (goal 50)
        "cadence_within_3pct": all(abs(w["cadence_error_pct"]) <= 3.0 for w in walking),
        "penetration_le_5mm": all(w["max_penetration_mm"] <= 5.0 for w in walking),
        "support_never_saturated": all(w["support_saturated_fraction"] == 0.0 for w in walking),
        "rom_in_band_at_comfortable_cadence": all(w["hip_in_band"] and w["knee_in_band"] for w in comfortable),
        "ankle_mass_cadence_kept_3pct": abs(effect["cadence_abnormal"] - effect["cadence_normal"])
        <= 0.03 * effect["cadence_normal"],
        "curves_aligned_with_norms_2pct": all(
            abs(w["hip_lag_pct"]) <= 2.0 and abs(w["knee_lag_pct"]) <= 2.0 for w in walking
        ),  # issue 11
    }
    return {
        "realtime_factor": statistics.median(rtf),
        "realtime_factor_runs": rtf,
        "realtime_factor_cpu": statistics.median(rtf_cpu),
        "walking": walking,
        "ankle_mass": effect,
        "heel_strike_geometry": {s: heel_strike_geometry(s) for s in subjects},
        "targets": targets,
        "settings": {
            "physics_dt": 1e-3,
            "duration_s": duration,
            "subjects": subjects,
            "cadences": list(cadences),
            "comfortable_cadence": COMFORTABLE,
            "quick": quick,
            "policy": args.policy,
            "note": "timings on a shared 2-core machine; other jobs may load it",
        },
    }


def format_table(result: dict) -> str:
    """Format :func:`run`'s result as lines of text."""
    lines = [
        f"realtime factor (patient alone, 1 kHz): {result['realtime_factor']:.1f}x "
        f"(runs: {', '.join(f'{r:.1f}' for r in result['realtime_factor_runs'])}; "
        f"over CPU time {result['realtime_factor_cpu']:.1f}x)",
        f"the patients' healthy policy: {result['settings']['policy']}",
        "",
        "subject cadence  measured  err%  pen_mm  sat%   hip_rom [min, max] band   knee_rom [min, max] band  HS_phase"
        "  lag% hip/knee  GPS_norm (lag removed)",
    ]
    for w in result["walking"]:
        lines.append(
            f"{w['subject']:>7} {w['cadence']:7.0f} {w['cadence_measured']:9.1f} {w['cadence_error_pct']:5.2f} "
            f"{w['max_penetration_mm']:7.2f} {100 * w['support_saturated_fraction']:5.1f}   "
            f"{w['hip_rom']:5.1f} [{w['hip_min']:5.1f}, {w['hip_max']:5.1f}] {'in ' if w['hip_in_band'] else 'OUT'}   "
            f"{w['knee_rom']:5.1f} [{w['knee_min']:5.1f}, {w['knee_max']:5.1f}] "
            f"{'in ' if w['knee_in_band'] else 'OUT'}  "
            f"{w['hs_phase_offset']:+.3f}   {w['hip_lag_pct']:+.0f}/{w['knee_lag_pct']:+.0f}   "
            f"{w['gps_normative_left']:5.2f} ({w['gps_normative_left_lag_removed']:.2f})"
        )
    e = result["ankle_mass"]
    lines += [
        "",
        f"ankle mass (S4, {COMFORTABLE:g}/min): swing knee peak {e['swing_knee_peak_normal']:.1f} -> "
        f"{e['swing_knee_peak_abnormal']:.1f} deg (at {e['swing_knee_peak_timing_normal_pct']:.0f} -> "
        f"{e['swing_knee_peak_timing_abnormal_pct']:.0f} %), knee RMS change {e['knee_rms_change']:.2f} deg, "
        f"hip RMS change {e['hip_rms_change']:.2f} deg (max {e['hip_max_change']:.2f}), cadence "
        f"{e['cadence_normal']:.1f} -> {e['cadence_abnormal']:.1f}",
        "heel strike posture (healthy plan, kinematics only): left heel above the belt by "
        + ", ".join(
            f"{s} {g['gap_mm_at_0']:.1f} mm (touches at phase {g['static_touchdown_phase']})"
            for s, g in result["heel_strike_geometry"].items()
        ),
        "",
        "targets: " + ", ".join(f"{k}={'met' if v else 'NOT met'}" for k, v in result["targets"].items()),
    ]
    return "\n".join(lines)
