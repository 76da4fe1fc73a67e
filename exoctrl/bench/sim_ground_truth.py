"""``exoctrl bench sim-ground-truth``: the learning core on the simulated cohort, against its ground truth.

The simulated patient knows its task constraint A_k at every sample, so the true nullspace component of
the observed motion is ``N_k u`` (``N_k = I - a_k^T a_k``, the saved ``A`` rows, ``u`` the joint
velocities). Per subject and phase (left leg, all cadences pooled, as Algorithm 1 groups them), this fits
Step 1 (``NullspaceComponent``, Eq. 5) on the phase-normalised actions ``u x stride time`` that ``exoctrl
learn`` feeds Algorithm 1 by default, and on the velocities themselves, and reports each fit's error
against ``N_k u`` in the same units. It compares a reference policy with the patient's healthy pi on the
states a held-out healthy subject (S6, not in the shipped reference's cohort) actually visits, inside the
true foot-task nullspace, and, as before, along the ideal healthy path.

It also calibrates the patient's constraints from an unassisted walk in the device that sweeps the cadence
(0.85x, 1x, 1.15x of 106 steps/min, through the CAN loop), three ways (``calibrate_constraints``:
kinematic with the device's nominal leg model, the simulator's own model for comparison, and Algorithm 2),
and reports the angle between each calibrated row and the mean true A_k row; and the nominal model's
sensitivity to its segment-length error.

JSON keys: ``calibration`` ({kinematic, simulator-model, algorithm2} -> angle errors in deg, left
k0..K-1 then right), ``calibration_sensitivity`` (segment-length error -> {max, mean} angle error, deg),
``step1`` (list of {subject, phase, n, nupe, nupe_velocity, identifiable}; nupe = mean |u_ns_hat - N u|^2 /
mean |N u|^2 on phase-normalised actions, nupe_velocity the same fitted on velocities, nupe_intended on the
patient's intended actions of Eq. 2, per cycle), ``step1_intended_median_nupe``,
``step1_median_nupe``, ``step1_velocity_median_nupe``, ``reference`` (the file compared), ``pi_error`` (per
cadence: median over the held-out subject's samples of |N (pi_ref - pi)| / |N pi|, pi the patient's policy
at the visited state: f dx*/dphi + K (x* - x) at its recorded phase), ``pi_error_by_phase`` (the same per
phase k), ``pi_error_motion`` / ``pi_error_motion_by_phase`` (the same for the measured velocities
``qd``), ``pi_error_ideal_path`` (the median along x = x*(phi), where pi = f dx*/dphi), ``per_phase_reference``
(``pi_error``, ``pi_error_by_phase``, ``pi_error_ideal_path`` of the shipped reference with Step 2 per phase,
``exoctrl/data/reference-per-phase.exo``, on the same walks), ``settings``. With ``--style``
the subjects walk with their own styles (``sim.style``) and pi is the held-out subject's own (its x*); the ideal
path stays the normative one. A
reference on phase-normalised actions is scaled by the stride frequency f, as the controller scales it.
"""

from __future__ import annotations

import argparse
import warnings
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from exoctrl.commands import add_patient_policy

HELP = "Step 1 and pi_ref on the simulated cohort against its ground truth (A_k, the patient's pi)"
HELD_OUT = "S6"  # not in the shipped reference's cohort (S1-S5)


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the benchmark's options: ``--quick``, reference, processes, the patient's policy."""
    parser.add_argument("--quick", action="store_true", help="one subject, three cadences, 10 s trials")
    parser.add_argument("--reference", default="default", help="reference policy to compare with the patient's pi")
    parser.add_argument("--processes", type=int, default=2)
    add_patient_policy(parser)
    parser.add_argument(
        "--style",
        type=float,
        default=0.0,
        help="the simulated subjects' own walking style, 0..2 (sim.style; default 0: the normative mean curves); "
        "pi_error is then against the held-out subject's own pi",
    )


def _trial(spec):
    from exoctrl.sim.cohort import simulate_trial

    return spec.subject, simulate_trial(spec)


def _nullspace(rows: np.ndarray) -> np.ndarray:
    a = rows / np.linalg.norm(rows, axis=1, keepdims=True)
    return np.eye(2)[None] - a[:, :, None] * a[:, None, :]


def _per_cycle(reference) -> bool:
    return (getattr(reference, "metadata", None) or {}).get("actions", "velocity") == "phase"


def pi_errors_visited(reference, trials: list[dict]) -> tuple[dict[str, float], dict[str, list[float]]]:
    """Compare pi_ref with the patient's pi on the states held-out healthy walks visit, per cadence and phase k.

    The error is the median over the samples of |N (pi_ref(x) - pi(x))| / |N pi(x)|, N from the true A_k, pi
    the patient's nullspace policy at the state it visits (``sim.patient``: f dx*/dphi + K (x* - x) at the
    recorded phase; f the cue's stride frequency, for the limit-cycle patient the leg's own, ``stride_frequency``,
    with which its K scales). A reference is scaled by the cue's f, as the controller scales it by the cadence
    it measures.
    """
    per_cycle = _per_cycle(reference)
    return _visited_errors(trials, lambda d, x, f: reference.predict(x, d["phase_k"][:, 0]) * (f if per_cycle else 1.0))


def pi_error_motion(trials: list[dict]) -> tuple[dict[str, float], dict[str, list[float]]]:
    """Measure :func:`pi_errors_visited` for the measured joint velocities themselves, per cadence and phase.

    A learner sees only the motion, ``N qd``, not the intention ``N pi``. A reference that reproduced every
    measured velocity would score this; smoothing over samples can remove the random part of the difference
    (motor noise) but not the systematic one, where the body does not carry out the intention (in stance the
    belt and the muscles' finite stiffness push back).
    """
    return _visited_errors(trials, lambda d, x, f: d["qd"][:, :2])


def _visited_errors(trials: list[dict], candidate) -> tuple[dict[str, float], dict[str, list[float]]]:
    from exoctrl.sim.patient import NULLSPACE_GAIN
    from exoctrl.sim.reference import NORMATIVE_CADENCE
    from exoctrl.sim.style import personal_curves

    total, by_phase = {}, {}
    for d in trials:
        curves = personal_curves(d["subject"], d["style"])  # the walker's own x*: its pi, style included
        f = float(d["cadence"]) / 120.0  # the cue's: what a reference is scaled by (the controller measures it)
        phi, x = d["phase"], d["q"][:, :2]
        if d.get("policy") == "limit-cycle":  # its pi runs at the left leg's own stride frequency
            f_pi = d["stride_frequency"][:, :1]
            gain = NULLSPACE_GAIN * f_pi / (NORMATIVE_CADENCE / 120.0)
        else:
            f_pi, gain = f, NULLSPACE_GAIN
        star = np.column_stack([curves["hip"](phi), curves["knee"](phi)])
        pi = np.column_stack([curves["hip"].derivative(phi), curves["knee"].derivative(phi)]) * f_pi + gain * (star - x)
        N = _nullspace(d["A"][:, 0])
        ratio = np.linalg.norm(np.einsum("nij,nj->ni", N, candidate(d, x, f) - pi), axis=1) / np.maximum(
            np.linalg.norm(np.einsum("nij,nj->ni", N, pi), axis=1), 1e-9
        )
        key = f"{float(d['cadence']):g}"
        total[key] = float(np.median(ratio))
        k = d["phase_k"][:, 0]
        by_phase[key] = [float(np.median(ratio[k == phase])) for phase in range(3)]
    return total, by_phase


def pi_errors(reference, cadences) -> dict[str, float]:
    """Compare pi_ref with the patient's healthy pi along its own path, per cadence.

    The error is the median over the healthy cycle of |N (pi_ref - pi)| / |N pi| with N from the foot task
    of each phase, pi the simulated patient's healthy policy on its path (x = x*(phi): pi = f dx*/dphi). A
    reference learned on phase-normalised actions (rad per cycle) is scaled by the stride frequency f, as the
    controller scales it.
    """
    from exoctrl.control.constraints import FOOT_AXES
    from exoctrl.sim.reference import healthy_curves
    from exoctrl.sim.world import subject_dynamics

    curves = healthy_curves()
    dyn = subject_dynamics("S1")
    phi = np.linspace(0.0, 1.0, 200, endpoint=False)
    x = np.column_stack([curves["hip"](phi), curves["knee"](phi)])
    k = np.searchsorted(reference.phase_boundaries, phi, side="right") - 1
    rows = np.array([dyn.feet(np.array([h, kn, h, kn]))[1][0, FOOT_AXES[kk]] for (h, kn), kk in zip(x, k)])
    N = _nullspace(rows)
    per_cycle = _per_cycle(reference)
    out = {}
    for cadence in cadences:
        f = cadence / 120.0  # strides per second
        pi = np.column_stack([curves["hip"].derivative(phi), curves["knee"].derivative(phi)]) * f
        pr = reference.predict(x, k) * (f if per_cycle else 1.0)
        num = np.linalg.norm(np.einsum("nij,nj->ni", N, pr - pi), axis=1)
        den = np.maximum(np.linalg.norm(np.einsum("nij,nj->ni", N, pi), axis=1), 1e-9)
        out[f"{cadence:g}"] = float(np.median(num / den))
    return out


SEGMENT_ERRORS = (0.0, 0.05, 0.1, 0.2, 0.3)


def calibration_errors(seconds: float) -> tuple[dict[str, list[float]], dict[str, dict[str, float]]]:
    """Measure the angle (deg) between calibrated and true constraint rows per leg and phase, each method.

    Also the kinematic method's max / mean error per segment-length error of the nominal leg model.
    """
    import warnings

    from exoctrl.sim.closed_loop import ClosedLoop, calibrate_constraints
    from exoctrl.sim.scenario import scenario_from_dict

    c = 106.0
    third = seconds / 3.0
    scenario = scenario_from_dict(
        {
            "duration": seconds,
            "controller": {"kind": "none"},
            "patient": {"subject": "S1", "pathology": "ankle-mass"},
            "treadmill": {"cadence": 0.85 * c, "schedule": [[third, c], [2 * third, 1.15 * c]]},
        }
    )
    tr = ClosedLoop(scenario).run().trace
    boundaries = (0.0, 0.5, 0.73)

    def errors_of(method: str, segment_length_error: float | None = None) -> list[float]:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            rows = calibrate_constraints(
                tr, boundaries, method=method, subject="S1", segment_length_error=segment_length_error
            ).rows_
        errors = []
        for leg, shift in ((0, 0.0), (1, 0.5)):
            k = np.searchsorted(boundaries, (tr.phase_true + shift) % 1.0, side="right") - 1
            for phase in range(len(boundaries)):
                a = tr.constraint_true[(k == phase) & (tr.time > 2.0), leg]
                a = a / np.linalg.norm(a, axis=1, keepdims=True)
                a *= np.where(a[:, :1] < 0, -1.0, 1.0)
                mean = a.mean(axis=0) / np.linalg.norm(a.mean(axis=0))
                errors.append(float(np.degrees(np.arccos(min(1.0, abs(mean @ rows[leg, phase]))))))
        return errors

    out = {method: errors_of(method) for method in ("kinematic", "simulator-model", "algorithm2")}
    sensitivity = {}
    for e in SEGMENT_ERRORS:
        err = errors_of("kinematic", e)
        sensitivity[f"{e:g}"] = {"max": max(err), "mean": float(np.mean(err))}
    return out, sensitivity


def run(args: argparse.Namespace) -> dict:
    """Run Step 1 against N_k u, pi_ref against pi and the calibrations (module docstring: the JSON keys)."""
    from exoctrl.learning import NullspaceComponent
    from exoctrl.sim.cohort import PAPER_CADENCES, plan_cohort
    from exoctrl.sim.rehab import load_reference
    from exoctrl.sim.style import check_style

    subjects = ["S1"] if args.quick else ["S1", "S3"]
    cadences = (93.0, 119.0, 140.0) if args.quick else PAPER_CADENCES
    duration = 10.0 if args.quick else 20.0
    style = check_style(args.style, "--style")
    specs = plan_cohort(
        subjects + [HELD_OUT], cadences, 1, ["normal"], duration, seed=1, policy=args.policy, style=style
    )
    with ProcessPoolExecutor(max_workers=max(1, args.processes)) as pool:
        trials = list(pool.map(_trial, specs))
    rows = []
    for subject in subjects:
        data = [d for s, d in trials if s == subject]
        x = np.concatenate([d["q"][:, :2] for d in data])
        u = np.concatenate([d["qd"][:, :2] for d in data])
        intended = np.concatenate([d["u_intended"][:, :2] for d in data])
        stride_time = np.concatenate([np.full(len(d["q"]), 120.0 / float(d["cadence"])) for d in data])
        nullspace = _nullspace(np.concatenate([d["A"][:, 0] for d in data]))
        k = np.concatenate([d["phase_k"][:, 0] for d in data])
        for phase in range(3):
            m = k == phase
            nupe, identifiable = {}, {}
            # intended: the patient's own u of Eq. 2 (no motor noise, no body in between), per cycle
            fits = (("phase", u * stride_time[:, None]), ("velocity", u), ("intended", intended * stride_time[:, None]))
            for name, actions in fits:
                uns = np.einsum("nij,nj->ni", nullspace[m], actions[m])
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    comp = NullspaceComponent(random_state=0).fit(x[m], actions[m])
                nupe[name] = float(
                    np.mean(np.sum((comp.predict(x[m]) - uns) ** 2, axis=1)) / np.mean(np.sum(uns**2, axis=1))
                )
                identifiable[name] = bool(comp.identifiable_)
            rows.append(
                {
                    "subject": subject,
                    "phase": phase,
                    "n": int(m.sum()),
                    "nupe": nupe["phase"],
                    "nupe_velocity": nupe["velocity"],
                    "nupe_intended": nupe["intended"],
                    "identifiable": identifiable["phase"],
                }
            )
    reference = load_reference(args.reference)
    held_out = [dict(d, policy=args.policy, subject=s, style=style) for s, d in trials if s == HELD_OUT]
    visited, visited_by_phase = pi_errors_visited(reference, held_out)
    motion, motion_by_phase = pi_error_motion(held_out)
    per_phase = load_reference("per-phase")
    per_phase_visited, per_phase_by_phase = pi_errors_visited(per_phase, held_out)
    calibration, sensitivity = calibration_errors(12.0 if args.quick else 24.0)
    return {
        "calibration": calibration,
        "calibration_sensitivity": sensitivity,
        "step1": rows,
        "step1_median_nupe": float(np.median([r["nupe"] for r in rows])),
        "step1_velocity_median_nupe": float(np.median([r["nupe_velocity"] for r in rows])),
        "step1_intended_median_nupe": float(np.median([r["nupe_intended"] for r in rows])),
        "reference": str(args.reference),
        "pi_error": visited,
        "pi_error_by_phase": visited_by_phase,
        "pi_error_motion": motion,
        "pi_error_motion_by_phase": motion_by_phase,
        "pi_error_ideal_path": pi_errors(reference, cadences),
        "per_phase_reference": {
            "reference": "per-phase",
            "pi_error": per_phase_visited,
            "pi_error_by_phase": per_phase_by_phase,
            "pi_error_ideal_path": pi_errors(per_phase, cadences),
        },
        "settings": {
            "subjects": subjects,
            "cadences": list(cadences),
            "duration": duration,
            "seed": 1,
            "policy": args.policy,
            "style": style,
        },
    }


def format_table(r: dict) -> str:
    """Format :func:`run`'s result as tables of text."""
    lines = [
        "Step 1 (Eq. 5) on the simulated cohort vs the true N_k u (left leg, cadences pooled):",
        "(NUPE on phase-normalised actions, as `exoctrl learn` uses them; velocity: fitted on u; intended: on the "
        "patient's own Eq. 2 actions, per cycle)",
        f"{'subject':>8} {'phase':>5} {'samples':>8} {'NUPE':>8} {'velocity':>8} {'intended':>8} identifiable",
    ]
    for row in r["step1"]:
        lines.append(
            f"{row['subject']:>8} {row['phase']:>5} {row['n']:>8} {row['nupe']:>8.3f} "
            f"{row['nupe_velocity']:>8.3f} {row['nupe_intended']:>8.3f} {row['identifiable']}"
        )
    lines.append(
        f"median NUPE {r['step1_median_nupe']:.3f} on phase-normalised actions, "
        f"{r['step1_velocity_median_nupe']:.3f} on velocities (1.0 = no better than predicting zero)"
    )
    for method, errors in r["calibration"].items():
        lines.append(
            f"calibrated N_k ({method}) vs true A_k, angle error (deg), left then right legs: "
            + " ".join(f"{e:.1f}" for e in errors)
        )
    lines.append(
        "nominal leg model (kinematic) vs segment-length error: "
        + ", ".join(
            f"{e}: max {v['max']:.1f} mean {v['mean']:.1f} deg" for e, v in r["calibration_sensitivity"].items()
        )
    )
    by_phase = r["pi_error_by_phase"]
    lines.append(
        f"reference {r['reference']}: median |N (pi_ref - pi)| / |N pi| on the states {HELD_OUT} visits "
        "(phases 0/1/2): "
        + ", ".join(
            f"{c} steps/min {e:.2f} ({'/'.join(f'{v:.2f}' for v in by_phase[c])})" for c, e in r["pi_error"].items()
        )
    )
    lines.append(
        "  the same for the measured velocities (what a learner sees): "
        + ", ".join(
            f"{c} steps/min {e:.2f} ({'/'.join(f'{v:.2f}' for v in r['pi_error_motion_by_phase'][c])})"
            for c, e in r["pi_error_motion"].items()
        )
    )
    lines.append(
        "  along the ideal healthy path x*(phi): "
        + ", ".join(f"{c} steps/min {e:.2f}" for c, e in r["pi_error_ideal_path"].items())
    )
    pp = r["per_phase_reference"]
    lines.append(
        "  the shipped per-phase reference (Step 2 per phase k): "
        + ", ".join(
            f"{c} steps/min {e:.2f} ({'/'.join(f'{v:.2f}' for v in pp['pi_error_by_phase'][c])})"
            for c, e in pp["pi_error"].items()
        )
    )
    return "\n".join(lines)
